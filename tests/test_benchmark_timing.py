from benchmarks.timing import cpu_model, rotated, timed


def test_rotated_orders_cover_every_position():
    names = ["a", "b", "c"]
    rounds = [rotated(names, i) for i in range(3)]
    assert rounds == [["a", "b", "c"], ["b", "c", "a"], ["c", "a", "b"]]
    assert rotated(names, 4) == rotated(names, 1)
    assert rotated([], 2) == []
    for position in range(3):  # each implementation is timed first once per cycle
        assert sorted(r[position] for r in rounds) == names


def test_timed_returns_the_result_and_a_duration():
    seconds, value = timed(lambda: sum(range(1000)))
    assert value == 499500
    assert seconds >= 0.0


def test_cpu_model_names_something():
    assert isinstance(cpu_model(), str) and cpu_model()
