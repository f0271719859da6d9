import pytest

from conftest import write_off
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


def test_spline_speed_benchmark_compares_equal_layers(tmp_path):
    """``benchmarks speed spline`` on a small mesh: the plain-torch SplineConv and
    torch-spline-conv's kernels give the same output and gradient."""
    pytest.importorskip("torch_spline_conv")
    from benchmarks.speed import spline
    from torch_acs.geometry.primitives import icosphere

    pos, face = icosphere(2)
    path = tmp_path / "sphere.off"
    write_off(path, pos, face)
    res = spline.main(["--mesh", str(path), "--channels", "8", "--reps", "1",
                       "--out", str(tmp_path / "s.json")])
    assert res["num_nodes"] == len(pos)
    assert res["agreement"]["output_rel"] < 1e-5 and res["agreement"]["grad_rel"] < 1e-5
    assert set(res["median_s"]) == {"torch", "compiled", "torch_basis", "compiled_basis"}
    assert (tmp_path / "s.json").exists()


def test_shot_speed_benchmark_rows(tmp_path):
    """``benchmarks speed shot`` on a small mesh file: one row per mesh, its pair
    count that of a brute-force radius search, timings from every repetition."""
    import numpy as np

    from benchmarks.speed import shot
    from torch_acs.geometry.primitives import icosphere
    from torch_acs.geometry.shot import default_shot_radius

    pos, face = icosphere(3)
    path = tmp_path / "sphere.off"
    write_off(path, pos, face)
    res = shot.main(["--meshes", str(path), str(tmp_path / "missing.off"), "--reps", "2",
                     "--out", str(tmp_path / "s.json")])
    (row,) = res["rows"]
    assert row["vertices"] == len(pos) and len(row["cpu_s_all"]) == 2
    radius = default_shot_radius(pos, face)
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    assert row["pairs"] == int((d <= radius).sum() - len(pos))
    assert (tmp_path / "s.json").exists()


def test_remesh_cache_benchmark_times_a_miss_and_a_hit(tmp_path, monkeypatch):
    """``benchmarks speed remesh_cache`` on a small mesh: a cold and a warm time per
    repetition, and the warm calls never run the remesher."""
    from benchmarks.speed import remesh_cache
    from torch_acs.geometry import remesh as rm
    from torch_acs.geometry.primitives import torus

    pos, face = torus(40, 20)
    path = tmp_path / "torus.off"
    write_off(path, pos, face)
    calls = []
    real = rm._remesh_without_jitter
    monkeypatch.setattr(rm, "_remesh_without_jitter",
                        lambda *a: calls.append(1) or real(*a))
    res = remesh_cache.main(["--meshes", str(path), str(tmp_path / "missing.off"),
                             "--vertices", "400", "--reps", "2",
                             "--out", str(tmp_path / "r.json")])
    (row,) = res["rows"]
    assert len(calls) == 2  # one cold call per repetition
    assert row["vertices"] == len(pos) and abs(row["remesh_vertices"] / 400 - 1) < 0.2
    assert len(row["cold_s_all"]) == len(row["warm_s_all"]) == 2
    assert (tmp_path / "r.json").exists()


def test_albo_thread_children_get_every_option_but_threads_and_out(monkeypatch):
    """``benchmarks speed albo --threads ...`` re-runs itself once per setting: the
    child options, rebuilt from the parsed arguments, parse back to the same values."""
    import os

    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.setenv(var, os.environ.get(var, "0"))  # restored after the test
        monkeypatch.delenv(var)
    from benchmarks.speed import albo

    argv = ["--meshes", "faust", "torus", "--threads", "1", "default", "--out", "x.json",
            "--sizes", "7k", "--repeats", "2", "--skip", "released", "--previous", "HEAD",
            "--pin"]
    args = albo.build_parser().parse_args(argv)
    child = albo.child_options(args)
    assert "--threads" not in " ".join(child) and "--out" not in child
    again = albo.build_parser().parse_args(child)
    for key, value in vars(args).items():
        if key not in ("threads", "out"):
            assert getattr(again, key) == value, key
    plain = albo.child_options(albo.build_parser().parse_args([]))
    assert "--repeats" not in plain and "--skip" not in plain and "--pin" not in plain


def test_resolution_benchmark_helpers():
    """benchmarks resolution: shape lists, and remeshed copies whose carried
    labels name the nearest original vertex."""
    import numpy as np
    from benchmarks.resolution import parse_shapes, remeshed_shape
    from torch_acs.geometry.primitives import icosphere

    assert parse_shapes("80-82,90") == [80, 81, 82, 90]
    pos, face = icosphere(3)
    mesh, labels = remeshed_shape(pos, face, 300, seed=0)
    assert 200 < mesh.num_nodes < 400 and labels.shape == (mesh.num_nodes,)
    new = mesh.pos.double().numpy()
    nearest = np.argmin(((new[:, None] - pos[None]) ** 2).sum(-1), axis=1)
    # the carried label is a corner of the closest face: at most one edge from the nearest
    dist = np.linalg.norm(pos[labels.numpy()] - pos[nearest], axis=1)
    edge = np.linalg.norm(pos[face[:, 0]] - pos[face[:, 1]], axis=1).max()
    assert dist.max() <= edge + 1e-9


def test_lambda_bound_benchmark_counts_products_and_compares_with_exact(tmp_path):
    """``benchmarks speed lambda_bound`` on the smallest torus: the exact row
    reproduces ``albo_operators``; each bound variant counts its products per
    angle, and a bound below the exact ``lambda*`` is flagged."""
    import numpy as np

    from benchmarks.speed import lambda_bound
    from benchmarks.speed.albo import jittered_torus
    from torch_acs.geometry import albo_operators

    res = lambda_bound.main(["--meshes", "torus", "--sizes", "7k", "--repeats", "1",
                             "--slack", "1e-2", "--out", str(tmp_path / "b.json")])
    row = res["rows"]["torus-7k"]
    assert row["num_vertices"] == 7200 and (tmp_path / "b.json").exists()
    assert set(row["variants"]) == {"exact", "warm_0.01", "cold_0.01"}
    exact = row["variants"]["exact"]
    assert exact["products_per_angle"] is None and exact["lambda_over_exact"] == [0.0] * 8
    lam = albo_operators(*jittered_torus(0)).lambda_max
    for name in ("warm_0.01", "cold_0.01"):
        v = row["variants"][name]
        assert len(v["products_per_angle"]) == 8 and min(v["products_per_angle"]) >= 1
        over = np.asarray(v["lambda_over_exact"])
        assert np.abs(over).max() < 0.05 and np.abs(over).max() > 0  # a bound, not the value
        assert v["bound_failed"] == bool((over < 0).any())
    # the exact path is untouched by the variants' patching
    np.testing.assert_array_equal(albo_operators(*jittered_torus(0)).lambda_max, lam)


def test_script_command_names_the_subcommand_and_its_options(monkeypatch):
    from benchmarks.report import script_command

    monkeypatch.setattr("sys.argv", ["benchmarks/__main__.py", "speed", "shot"])
    # from the dispatcher: no options must not repeat the subcommand
    assert script_command([], "speed shot") == "python -m benchmarks speed shot"
    assert (script_command(["--reps", "5"], "speed layer")
            == "python -m benchmarks speed layer --reps 5")
    # no argv: this process's command line
    assert script_command() == "python -m benchmarks speed shot"


def test_save_result_writes_json_only_when_a_path_is_given(tmp_path, capsys):
    import json

    import numpy as np

    from benchmarks.report import save_result

    save_result(None, {"a": 1})
    save_result("", {"a": 1})
    assert capsys.readouterr().out == "" and not list(tmp_path.iterdir())
    out = tmp_path / "sub" / "r.json"
    out.parent.mkdir()
    save_result(out, {"mean_error": np.float32(0.5), "n": np.arange(2)})
    assert json.loads(out.read_text()) == {"mean_error": 0.5, "n": [0, 1]}
    assert capsys.readouterr().out == f"wrote {out}\n"
