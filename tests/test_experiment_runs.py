"""The correspondence benchmark harness: model factory, shared pre-transform,
checkpoint/resume equivalence, result files, tables/plots and the main job."""
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch_geometric.data import Batch

from benchmarks import train as harness
from conftest import write_off
from benchmarks.results.curves import load_results, plot_curves
from benchmarks.results.table import results_table
from torch_acs.experiment.training import flush_denormal_enabled
from torch_acs.models import build_model, model_names
from torch_acs.transforms import shared_pre_transform

REPO = Path(__file__).resolve().parents[1]
MODEL_NAMES = model_names()

TINY_DATA = ["--dataset", "synthetic", "--synthetic-vertices", "240", "--synthetic-train", "3",
             "--synthetic-test", "2"]
TINY_MODEL = ["--hidden", "8", "--layers", "2", "--head-hidden", "16", "--K", "3",
              "--num-angles", "2", "--threads", "1", "--no-progress"]
SMALL = dict(hidden=8, num_layers=2, head_hidden=16)
OPTIONS = {"acscnn": dict(K=3, num_angles=2), "cheb": dict(K=3), "feast": dict(heads=2),
           "gmm": dict(kernel_size=3), "spline": dict(kernel_size=3)}


@pytest.fixture(autouse=True)
def _keep_threads():
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def meshes():
    from torch_acs.datasets.synthetic import SyntheticCorrespondence
    ds = SyntheticCorrespondence(split="train", num_train=2, num_vertices=150,
                                 pre_transform=shared_pre_transform(num_angles=2))
    return [ds[0], ds[1]]


def test_shared_pre_transform_feeds_every_model(meshes):
    d = meshes[0]
    n = d.num_nodes
    assert d.x.shape == (n, 1) and bool((d.x == 1).all())
    assert d.face.shape[0] == 3  # kept for ALBOTransform
    assert d.albo_weight.shape == (d.albo_index.size(1), 2)
    assert d.edge_attr.shape == (d.edge_index.size(1), 3)
    assert float(d.edge_attr.min()) >= 0 and float(d.edge_attr.max()) <= 1
    # ALBO pattern = mesh edges + one self-loop per vertex
    assert d.albo_index.size(1) == d.edge_index.size(1) + n


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_factory_forward_backward_on_a_batch(name, meshes):
    torch.manual_seed(0)
    n = meshes[0].num_nodes
    model = build_model(name, num_classes=n, in_channels=1, **SMALL, **OPTIONS.get(name, {}))
    batch = Batch.from_data_list(meshes)
    out = model(batch)
    assert out.shape == (2 * n, n) and torch.isfinite(out).all()
    F.cross_entropy(out, batch.y).backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0
    # graphs in a batch do not see each other
    model.eval()
    with torch.no_grad():
        together = model(batch)
        alone = torch.cat([model(Batch.from_data_list([m])) for m in meshes])
    torch.testing.assert_close(together, alone, rtol=1e-4, atol=1e-4)


def test_feastnet_gives_every_vertex_one_output_for_the_constant_input(meshes):
    # FeaSt attention is a softmax of u.(x_j - x_i) + c: uniform when x is constant, and
    # the mean of equal messages is equal again, layer after layer. So with the paper's
    # constant input FeaStNet predicts one class for every vertex of a shape, whatever
    # its weights: at most one exact hit per shape (the README's converged table uses
    # this as FeaStNet's plateau). GCN's degree weights, or another input, break it.
    def spread(out):  # largest difference between two vertices' outputs, relative
        return float((out - out[:1]).abs().max() / out.abs().max())

    torch.manual_seed(0)
    d = meshes[0]
    other = d.clone()
    other.x = d.pos[:, :1].clone()
    with torch.no_grad():
        for layers in (6, 1):  # the full architecture, and a single FeaSt layer
            feast = build_model("feast", num_classes=20, num_layers=layers).eval()
            assert spread(feast(d)) < 1e-6
        assert spread(feast(other)) > 0.1
        assert spread(build_model("gcn", num_classes=20).eval()(d)) > 0.01


def test_factory_rejects_bad_arguments():
    with pytest.raises(ValueError, match="unknown model"):
        build_model("resnet", 10)
    with pytest.raises(TypeError, match="takes no option"):
        build_model("gcn", 10, K=3)
    spline = build_model("spline", 10, hidden=8, num_layers=3)
    assert [c.out_channels for c in spline.convs] == [4, 8, 8]  # PyG example: 32, then 64
    assert spline.convs[0].aggr == "add" and spline.convs[0].kernel_size.tolist() == [5, 5, 5]


# --------------------------------------------------------------------------- harness runs
def _run(tmp_path, name, *extra, model="acscnn", epochs=2):
    argv = ["--model", model, "--epochs", str(epochs), "--seed", "3", "--out",
            str(tmp_path / name), "--geodesic-cache", str(tmp_path / "geo"),
            *TINY_DATA, *TINY_MODEL, *extra]
    return harness.run(argv)


def _checkpoint(path):
    return torch.load(Path(path) / "checkpoint.pt", map_location="cpu", weights_only=True)


def _assert_same_run(a_dir, b_dir):
    a, b = _checkpoint(a_dir), _checkpoint(b_dir)
    assert a["epoch"] == b["epoch"]
    assert a["model"].keys() == b["model"].keys()
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    strip = lambda h: [{k: v for k, v in e.items() if k not in ("time_s", "eval_s")} for e in h]  # noqa: E731
    assert strip(a["history"]) == strip(b["history"])
    pa, pb = np.load(Path(a_dir) / "predictions.npz"), np.load(Path(b_dir) / "predictions.npz")
    assert np.array_equal(pa["pred"], pb["pred"])


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ref")
    threads = torch.get_num_threads()
    try:
        res = _run(tmp, "full")
    finally:
        torch.set_num_threads(threads)
    return tmp / "full", res


def test_result_json_and_predictions(reference_run):
    out, res = reference_run
    on_disk = json.loads((out / "result.json").read_text())
    assert on_disk["complete"] is True and on_disk["epochs"] == 2 == len(on_disk["history"])
    for key in ("command", "commands", "config", "wall_time_s", "train_time_s", "time_per_epoch_s",
                "num_parameters", "machine", "data", "princeton", "acc_0", "acc_0.01"):
        assert key in on_disk, key
    assert on_disk["command"].startswith("python -m benchmarks train --model acscnn")
    assert on_disk["config"]["num_angles"] == 2 and on_disk["config"]["lr"] == 1e-3
    machine = on_disk["machine"]
    for key in ("platform", "cpu_model", "cores_available", "torch", "torch_geometric"):
        assert machine[key], key
    assert machine["torch"] == torch.__version__
    curve = on_disk["princeton"]
    t, c = np.array(curve["thresholds"]), np.array(curve["curve"])
    assert len(t) == 101 and t[0] == 0 and abs(t[-1] - 0.1) < 1e-12
    assert np.all(np.diff(c) >= 0) and 0 <= c[0] <= c[-1] <= 1
    assert on_disk["acc_0"] == pytest.approx(c[0]) and on_disk["acc_0.01"] == pytest.approx(c[10])
    for entry in on_disk["history"]:
        assert {"epoch", "loss", "train_acc", "test_acc_0", "lr", "time_s"} <= set(entry)
        assert np.isfinite(entry["loss"])
    assert on_disk["history"][-1]["test_acc_0"] == pytest.approx(on_disk["acc_0"])
    pred = np.load(out / "predictions.npz")
    assert pred["pred"].shape == pred["target"].shape == (2, 240)
    assert np.array_equal(pred["target"], np.tile(np.arange(240), (2, 1)))
    assert list(pred["names"]) == ["test_0000", "test_0001"]
    assert float((pred["pred"] == pred["target"]).mean()) == pytest.approx(on_disk["acc_0"])
    assert res["acc_0"] == on_disk["acc_0"]
    assert (out / "train.log").read_text().count("epoch ") >= 2


def test_stop_and_resume_equals_uninterrupted(reference_run, tmp_path):
    full, _ = reference_run
    stopped = _run(tmp_path, "run", "--stop-after", "1")
    assert stopped["complete"] is False and stopped["epochs"] == 1
    assert not (tmp_path / "run" / "predictions.npz").exists()
    resumed = _run(tmp_path, "run", "--resume")
    assert resumed["complete"] and resumed["epochs"] == 2
    assert len(resumed["commands"]) == 2 and "--resume" in resumed["commands"][1]
    _assert_same_run(full, tmp_path / "run")


def test_time_budget_stops_resumably(reference_run, tmp_path):
    full, _ = reference_run
    # a budget shorter than any epoch: one epoch runs, then the run stops resumably
    stopped = _run(tmp_path, "run", "--time-budget", "1e-6")
    assert stopped["complete"] is False and stopped["epochs"] == 1
    assert "--time-budget" in (tmp_path / "run" / "train.log").read_text()
    resumed = _run(tmp_path, "run", "--resume", "--time-budget", "1e6")
    assert resumed["complete"] and resumed["epochs"] == 2
    _assert_same_run(full, tmp_path / "run")


def test_decay_epoch_moves_on_resume_only_before_any_decay(tmp_path):
    # moved before any decay: the same run as one started with the new schedule
    planned = _run(tmp_path, "planned", "--lr-decay-epoch", "3", epochs=3)
    assert [h["lr"] for h in planned["history"]] == pytest.approx([1e-3, 1e-3, 1e-4])
    _run(tmp_path, "moved", "--lr-decay-epoch", "0", "--stop-after", "1", epochs=3)
    moved = _run(tmp_path, "moved", "--resume", "--lr-decay-epoch", "3", epochs=3)
    assert moved["config"]["lr_decay_epoch"] == 3
    assert "lr decay moved from epoch never to 3" in (tmp_path / "moved" / "train.log").read_text()
    _assert_same_run(tmp_path / "planned", tmp_path / "moved")
    # once an epoch done (or the next one) is decayed under either value, it is fixed
    _run(tmp_path, "late", "--lr-decay-epoch", "2", "--stop-after", "1", epochs=3)
    with pytest.raises(SystemExit, match="lr_decay_epoch"):
        _run(tmp_path, "late", "--resume", "--lr-decay-epoch", "3", epochs=3)
    with pytest.raises(SystemExit, match="lr_decay_epoch"):
        _run(tmp_path, "moved", "--resume", "--lr-decay-epoch", "2", epochs=4)


def test_checkpoint_of_the_earlier_harness_resumes_bit_for_bit(reference_run, tmp_path):
    """Checkpoints written before the experiment API stored the invocation flags
    ``resume``/``overwrite`` in their configuration: they resume unchanged."""
    full, _ = reference_run
    _run(tmp_path, "run", "--stop-after", "1")
    path = tmp_path / "run" / "checkpoint.pt"
    ckpt = _checkpoint(tmp_path / "run")
    ckpt["config"].update(resume=False, overwrite=False)
    torch.save(ckpt, path)
    _run(tmp_path, "run", "--resume")
    _assert_same_run(full, tmp_path / "run")
    ckpt = _checkpoint(tmp_path / "run")
    ckpt["config"]["no_such_option"] = 1
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match="no_such_option"):
        _run(tmp_path, "run", "--resume")


def test_crash_mid_epoch_then_resume(reference_run, tmp_path, monkeypatch):
    full, _ = reference_run
    calls = {"n": 0}
    step = torch.optim.Adam.step

    def crashing_step(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 5:  # epoch 2 of 3 shapes per epoch, after one update
            raise KeyboardInterrupt("simulated kill")
        return step(self, *a, **k)

    monkeypatch.setattr(torch.optim.Adam, "step", crashing_step)
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path, "run")
    monkeypatch.setattr(torch.optim.Adam, "step", step)
    assert _checkpoint(tmp_path / "run")["epoch"] == 1
    _run(tmp_path, "run", "--resume")
    _assert_same_run(full, tmp_path / "run")


def test_resume_guards(reference_run, tmp_path):
    _run(tmp_path, "run", model="gcn", epochs=1)
    with pytest.raises(SystemExit, match="--resume"):
        _run(tmp_path, "run", model="gcn", epochs=1)
    with pytest.raises(SystemExit, match="different configuration"):
        _run(tmp_path, "run", "--resume", "--hidden", "4", model="gcn", epochs=1)
    # a finished run resumed again re-evaluates and rewrites the same result
    again = _run(tmp_path, "run", "--resume", model="gcn", epochs=1)
    assert again["complete"] and again["epochs"] == 1


def test_init_weights_starts_from_exported_weights(reference_run, tmp_path):
    """export a finished run, then --init-weights: zero epochs from those weights
    predict what the run predicted; a run of another architecture is refused."""
    from benchmarks import export

    full, _ = reference_run
    weights = tmp_path / "w.pt"
    assert export.main([str(full), "--out", str(weights)]) == 0
    scored = _run(tmp_path, "scored", "--init-weights", str(weights), "--seed", "7", epochs=0)
    assert scored["complete"]
    a, b = np.load(full / "predictions.npz"), np.load(tmp_path / "scored" / "predictions.npz")
    assert np.array_equal(a["pred"], b["pred"])
    assert "network weights from" in (tmp_path / "scored" / "train.log").read_text()
    # fine-tuning one epoch moves away from the exported weights
    tuned = _run(tmp_path, "tuned", "--init-weights", str(weights), epochs=1)
    stored = torch.load(weights, weights_only=True)["state_dict"]
    moved = _checkpoint(tmp_path / "tuned")["model"]
    assert any(not torch.equal(stored[k], moved[k]) for k in stored) and tuned["complete"]
    with pytest.raises(SystemExit, match="hidden: 8 in the file, 4 here"):
        _run(tmp_path, "other", "--init-weights", str(weights), "--hidden", "4", epochs=0)
    with pytest.raises(SystemExit, match="not a torch_acs-pretrained"):
        _run(tmp_path, "bad", "--init-weights", str(full / "checkpoint.pt"), epochs=0)


def test_export_fixed_connectivity_refuses_other_meshes(reference_run, tmp_path):
    """--fixed-connectivity MESH: predict accepts that triangulation in any vertex
    order and refuses a mesh of other connectivity with a clear error."""
    from benchmarks import export
    from torch_acs.datasets.synthetic import SyntheticCorrespondence
    from torch_acs.pretrained import connectivity_signature, load_weights

    full, _ = reference_run
    shape = SyntheticCorrespondence(split="test", num_train=3, num_test=2, num_vertices=240)[0]
    path = tmp_path / "reference.off"
    write_off(path, shape.pos, shape.face.T)
    weights = tmp_path / "w.pt"
    assert export.main([str(full), "--out", str(weights), "--fixed-connectivity", str(path)]) == 0
    model = load_weights(weights)
    assert model.info["connectivity"] == connectivity_signature(shape.face, shape.num_nodes)
    assert model.info["connectivity"]["vertices"] == 240
    pred = model.predict(shape)
    perm = torch.randperm(shape.num_nodes, generator=torch.Generator().manual_seed(0))
    inverse = torch.argsort(perm)
    shuffled = type(shape)(pos=shape.pos[perm], face=inverse[shape.face])
    assert connectivity_signature(shuffled.face, 240) == model.info["connectivity"]
    assert (model.predict(shuffled) == pred[perm]).float().mean() > 0.99
    flipped = type(shape)(pos=shape.pos, face=shape.face.clone())
    _flip_one_edge(flipped.face)
    with pytest.raises(ValueError, match="trained on one triangulation"):
        model.predict(flipped)


def _flip_one_edge(face):
    """Flip the edge shared by the first two faces that share one (in place):
    same vertices and face count, two valences change."""
    tri = face.T.tolist()
    seen = {}
    for i, t in enumerate(tri):
        for k in range(3):
            e = tuple(sorted((t[k], t[(k + 1) % 3])))
            if e in seen:
                j = seen[e]
                a, b = e
                c = next(v for v in tri[i] if v not in e)
                d = next(v for v in tri[j] if v not in e)
                face[:, i] = torch.tensor([a, d, c])
                face[:, j] = torch.tensor([b, c, d])
                return
            seen[e] = i
    raise AssertionError("no interior edge")


def test_sigkill_then_resume(tmp_path):
    """A real `kill -9` of the CLI at an arbitrary point, then --resume."""
    common = ["--model", "gcn", "--seed", "5", "--lr-decay-epoch", "0",
              "--geodesic-cache", str(tmp_path / "geo"), *TINY_DATA, *TINY_MODEL]
    proc = subprocess.Popen([sys.executable, "-m", "benchmarks", "train", *common, "--epochs",
                             "10000", "--out", str(tmp_path / "killed")], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = tmp_path / "killed" / "checkpoint.pt"
    try:
        deadline = time.time() + 300
        while not ckpt.exists() and time.time() < deadline and proc.poll() is None:
            time.sleep(0.05)
        time.sleep(0.3)  # somewhere in a later epoch, or while writing a checkpoint
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert ckpt.exists(), "the run never wrote a checkpoint"
    done = _checkpoint(tmp_path / "killed")["epoch"]
    assert done >= 1
    target = str(done + 1)
    harness.run([*common, "--epochs", target, "--out", str(tmp_path / "killed"), "--resume"])
    harness.run([*common, "--epochs", target, "--out", str(tmp_path / "straight")])
    _assert_same_run(tmp_path / "straight", tmp_path / "killed")


def test_table_and_plot(reference_run, tmp_path):
    out, _ = reference_run
    results = load_results([str(out), str(out / "result.json")])
    table = results_table(results)
    lines = table.strip().splitlines()
    assert len(lines) == 4 and lines[0].startswith("| model |")
    assert "`python -m benchmarks train --model acscnn" in lines[2]
    assert "Xeon" in table or results[0]["machine"]["cpu_model"] in table
    png = tmp_path / "curves.png"
    assert plot_curves(results, str(png)) == 2
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_main_job_end_to_end(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "benchmarks", "main", "--quick", "--out",
                           str(tmp_path / "main"), "--no-progress", "--threads", "1"],
                          cwd=REPO, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [line for line in proc.stdout.splitlines() if line.startswith("| ")]
    assert [r.split("|")[1].strip() for r in rows[2:]] == ["acscnn", "gcn"]
    assert all("%" in r for r in rows[2:])
    for model in ("acscnn", "gcn"):
        res = json.loads((tmp_path / "main" / model / "result.json").read_text())
        assert res["complete"] and res["dataset"] == "synthetic" and res["epochs"] == 2
        assert res["config"]["hidden"] == 8 and res["config"]["lr_decay_epoch"] == 0
    assert (tmp_path / "main" / "summary.md").exists() and (tmp_path / "main" / "curves.png").exists()


def test_flush_denormal_is_recorded_restored_and_kept_on_resume(tmp_path):
    torch.set_flush_denormal(False)
    assert not flush_denormal_enabled()
    res = _run(tmp_path, "run", "--stop-after", "1", model="gcn", epochs=2)
    assert res["config"]["flush_denormal"] == "on"
    assert not flush_denormal_enabled()  # the caller's state is back
    # a checkpoint from before the option existed resumes with denormals kept
    path = tmp_path / "run" / "checkpoint.pt"
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    del ckpt["config"]["flush_denormal"]
    torch.save(ckpt, path)
    with pytest.raises(SystemExit, match="flush_denormal"):
        _run(tmp_path, "run", "--resume", "--flush-denormal", "on", model="gcn", epochs=2)
    resumed = _run(tmp_path, "run", "--resume", model="gcn", epochs=2)
    assert resumed["complete"] and resumed["config"]["flush_denormal"] == "off"


def test_flush_denormal_probe():
    try:
        if not torch.set_flush_denormal(True):
            pytest.skip("this CPU has no flush-denormal mode")
        assert flush_denormal_enabled()
        torch.set_flush_denormal(False)
        assert not flush_denormal_enabled()
    finally:
        torch.set_flush_denormal(False)


def test_readme_main_job_script_runs_the_experiment(tmp_path):
    """`bash scripts/main.sh` (the README's main job) reaches the experiment: a
    script that only sets up the environment and exits 0 must fail here."""
    venv = Path(sys.prefix)
    if not (venv / ".torch_acs_setup_done").exists():
        pytest.skip("not the set-up script's environment (scripts/setup_env.sh)")
    proc = subprocess.run(["bash", "scripts/main.sh", "--quick", "--out", str(tmp_path / "m"),
                           "--no-progress", "--threads", "1"], cwd=REPO, capture_output=True,
                          text=True, timeout=900,
                          env={**__import__("os").environ, "TORCH_ACS_VENV": str(venv)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "| acscnn |" in proc.stdout and "| gcn |" in proc.stdout


def test_bf16_precision_runs_the_network_in_bfloat16(meshes):
    """precision='bf16': the head's products run in bfloat16 under autocast, the
    loss stays float32 and close to the fp32 one; evaluation returns labels."""
    from torch_acs.experiment.training import autocast, predict, train_epoch

    torch.manual_seed(0)
    model = build_model("acscnn", meshes[0].num_nodes, **SMALL, **OPTIONS["acscnn"])
    twin = build_model("acscnn", meshes[0].num_nodes, **SMALL, **OPTIONS["acscnn"])
    twin.load_state_dict(model.state_dict())
    seen = []
    handle = model.net.lin2.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    losses = {}
    for precision, net in (("bf16", model), ("fp32", twin)):
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
        losses[precision] = train_epoch(net, opt, meshes, 1, 0, False, precision)[0]
    handle.remove()
    assert len(seen) == len(meshes) and set(seen) == {torch.bfloat16}
    assert np.isfinite(losses["bf16"])
    assert losses["bf16"] == pytest.approx(losses["fp32"], rel=0.05)
    assert all(p.dtype == torch.float32 for p in model.parameters())
    preds = predict(model, meshes, "cpu", precision="bf16")
    assert [p.dtype for p in preds] == [torch.long] * 2
    with pytest.raises(ValueError, match="precision"):
        autocast("fp16", "cpu")
