import json

import numpy as np
import torch
from torch_geometric.data import Data

from benchmarks import evaluate, train as harness
from torch_acs.geometry import primitives

TINY = ["--dataset", "synthetic", "--synthetic-vertices", "240", "--synthetic-train", "3",
        "--synthetic-test", "2", "--hidden", "8", "--layers", "2", "--head-hidden", "16",
        "--K", "3", "--num-angles", "2", "--threads", "1", "--no-progress"]


def test_cut_with_plane_keeps_a_valid_submesh():
    pos, face = primitives.icosphere(3)
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T),
                y=torch.arange(len(pos)) * 7, name="sphere")
    cut = evaluate.cut_with_plane(data, 0.3, np.random.default_rng(0))
    n = cut.num_nodes
    assert 0.55 * len(pos) < n < 0.75 * len(pos)
    assert cut.face.min() >= 0 and cut.face.max() == n - 1
    # every kept vertex maps back to an original one with its own target
    original = (cut.y // 7).numpy()
    np.testing.assert_allclose(cut.pos.numpy(), pos[original].astype(np.float32))
    # a boundary appeared: some edges now have one face only
    from torch_acs.geometry import mesh_edges
    _, _, count = mesh_edges(cut.face.numpy().T)
    assert (count == 1).any()


def test_evaluate_reproduces_the_run_and_scores_partial_shapes(tmp_path):
    out = tmp_path / "run"
    res = harness.run(["--model", "acscnn", "--epochs", "1", "--seed", "1", "--out", str(out),
                       "--geodesic-cache", str(tmp_path / "geo"), *TINY])
    assert evaluate.main([str(out), "--threads", "1"]) == 0
    whole = json.loads((out / "eval_epoch1.json").read_text())
    assert whole["acc_0"] == res["acc_0"] and whole["acc_0.01"] == res["acc_0.01"]
    saved_whole = np.load(out / "eval_epoch1.npz")
    assert np.array_equal(saved_whole["pred"], np.load(out / "predictions.npz")["pred"])
    assert evaluate.main([str(out), "--partial", "0.25", "--threads", "1"]) == 0
    part = json.loads((out / "eval_epoch1_partial0.25.json").read_text())
    assert part["num_scored_vertices"] < whole["num_scored_vertices"]
    saved = np.load(out / "eval_epoch1_partial0.25.npz")
    if len(set(saved["sizes"].tolist())) > 1:
        assert saved["pred"].shape == saved["target"].shape == (part["num_scored_vertices"],)
    assert saved["pred"].size == part["num_scored_vertices"]
    assert np.isclose((saved["pred"] == saved["target"]).mean(), part["acc_0"])
