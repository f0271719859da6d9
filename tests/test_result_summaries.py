"""Result tables: run descriptions and the per-seed summary (benchmarks/)."""
from benchmarks.results.curves import describe
from benchmarks.results.table import results_table
from benchmarks.results.seeds import group_runs, summary_table


def _result(seed, accs, directions="robust", alpha=10.0, model="acscnn", complete=True):
    cfg = {"seed": seed, "num_angles": 4, "K": 8, "layers": 4, "hidden": 32,
           "directions": directions, "alpha": alpha, "input": "const"}
    return {"model": model, "dataset": "faust", "config": cfg, "complete": complete,
            "acc_0": accs[-1], "acc_0.01": accs[-1] + 0.01, "epochs": len(accs),
            "history": [{"epoch": i + 1, "test_acc_0": a} for i, a in enumerate(accs)],
            "command": f"python -m benchmarks.faust --seed {seed}"}


def test_describe_tells_variants_apart():
    assert describe(_result(0, [0.5])) == "acscnn H=4 K=8 4x32 robust"
    assert describe(_result(0, [0.5], directions="released")) == "acscnn H=4 K=8 4x32 released"
    assert describe(_result(0, [0.5], alpha=0.0)) == "acscnn H=4 K=8 4x32 alpha=0"
    assert describe(_result(0, [0.5], model="gcn")) == "gcn 4x32"
    assert describe({"model": "gcn"}) == "gcn"


def test_seed_summary_groups_and_averages():
    runs = [_result(1, [0.2, 0.6]), _result(0, [0.4, 0.8]), _result(0, [0.1, 0.3], alpha=0.0)]
    groups = group_runs(runs)
    assert sorted(len(v) for v in groups.values()) == [1, 2]
    robust = groups[("acscnn H=4 K=8 4x32 robust", "faust")]
    assert [r["config"]["seed"] for r in robust] == [0, 1]
    table = summary_table(runs)
    line = next(l for l in table.splitlines() if "robust" in l)
    assert "30.0 (40.0/20.0), 70.0 (80.0/60.0)" in line
    assert "70.00 % (60.00–80.00)" in line and "71.00 % (61.00–81.00)" in line
    assert "| 0, 1 | 2 |" in line


def test_results_table_marks_incomplete_runs():
    table = results_table([_result(0, [0.9]), _result(1, [0.5], complete=False)])
    lines = table.strip().splitlines()
    assert "(incomplete)" in lines[3] and "(incomplete)" not in lines[2]
    assert "90.00 %" in lines[2]


def test_results_table_lists_every_resume():
    run = _result(0, [0.9])
    run["commands"] = ["python -m benchmarks.faust --epochs 50 --lr-decay-epoch 43",
                       "python -m benchmarks.faust --epochs 60 --lr-decay-epoch 52 --resume"]
    line = results_table([run]).strip().splitlines()[2]
    assert line.endswith("`python -m benchmarks.faust --epochs 50 --lr-decay-epoch 43`; resumed as "
                         "`python -m benchmarks.faust --epochs 60 --lr-decay-epoch 52 --resume` |")
    assert "resumed" not in results_table([_result(0, [0.9])])


def test_refinement_report_plots_as_its_own_curve(tmp_path):
    import json

    from benchmarks.results.curves import load_results, plot_curves

    run = _result(0, [0.8])
    report = {"method": "pmf", "command": "python -m benchmarks.refine p.npz --method pmf",
              "predictions": str(tmp_path / "elsewhere" / "predictions.npz"),
              "source": {k: run[k] for k in ("model", "dataset", "epochs", "config")},
              "after": {"acc_0": 0.95, "acc_0.01": 0.97, "thresholds": [0.0, 0.05, 0.1],
                        "curve": [0.95, 0.99, 1.0]}}
    path = tmp_path / "pmf.json"
    path.write_text(json.dumps(report))
    (res,) = load_results([str(path)])
    assert describe(res) == "acscnn H=4 K=8 4x32 robust + pmf"
    assert res["acc_0"] == 0.95 and res["princeton"]["curve"] == [0.95, 0.99, 1.0]
    assert plot_curves([res], str(tmp_path / "c.png")) == 1


def test_every_committed_result_loads_in_the_table_and_as_a_config():
    """The committed training results keep loading after the experiment API:
    one table row each, and each configuration is a valid RunConfig."""
    import glob
    import json
    from pathlib import Path

    from benchmarks.results.curves import load_results
    from torch_acs.experiment import RunConfig

    repo = Path(__file__).resolve().parents[1]
    paths = sorted(glob.glob(str(repo / "results/faust/*_training.json"))
                   + glob.glob(str(repo / "results/faust/runs/*.json")))
    assert len(paths) >= 10
    table = results_table(load_results(paths))
    assert len(table.strip().splitlines()) == 2 + len(paths)
    for path in paths:
        record = json.loads(Path(path).read_text())
        cfg = RunConfig.from_dict(record["config"])
        assert cfg.model == record["model"] and cfg.resolved().lr == record["config"]["lr"]
