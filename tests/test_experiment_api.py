"""torch_acs.experiment: configuration, resume policy, registries (unit level;
whole runs are in test_experiment_runs.py)."""
import dataclasses

import pytest
import torch

from torch_acs.experiment import (DATASETS, DatasetSpec, ResumeError, RunConfig, merge_resume,
                                  register_dataset, train)
from torch_acs.experiment.cli import command_line, config_argv
from torch_acs.experiment.config import fields_with_policy, resume_policy
from torch_acs.models import MODELS, ModelSpec, build_model, register_model
from torch_acs.models import baselines


def test_config_round_trips_and_rejects_unknown_keys():
    cfg = RunConfig(model="cheb", K=5, epochs=3, out="x", threads=1).resolved()
    assert RunConfig.from_dict(cfg.to_dict()) == cfg
    assert RunConfig.from_dict({**cfg.to_dict(), "resume": True, "overwrite": False}) == cfg
    with pytest.raises(ValueError, match="bogus"):
        RunConfig.from_dict({**cfg.to_dict(), "bogus": 1})


def test_resolved_fills_defaults_from_the_model_registry():
    cfg = RunConfig(model="spline", epochs=100).resolved()
    assert cfg.lr == MODELS["spline"].lr == 0.01 and cfg.kernel_size == 5
    assert cfg.lr_decay_epoch == 61  # PyG's example: 0.001 from epoch 61 of 100
    assert RunConfig(model="gmm").resolved().kernel_size == 10
    assert RunConfig(model="gcn").resolved().lr == 1e-3
    with pytest.raises(ValueError, match="unknown model"):
        RunConfig(model="resnet").resolved()


def test_every_field_states_its_resume_policy():
    policies = {f.name: resume_policy(f.name) for f in dataclasses.fields(RunConfig)}
    assert set(policies.values()) == {"fixed", "free", "grow", "decay"}
    assert policies["epochs"] == "grow" and policies["lr_decay_epoch"] == "decay"
    assert {"threads", "device", "out", "time_budget"} <= set(fields_with_policy("free"))
    assert {"model", "hidden", "seed", "alpha", "input"} <= set(fields_with_policy("fixed"))


def test_merge_resume_rules():
    stored = RunConfig(model="gcn", epochs=4, lr_decay_epoch=3, out="o", threads=1).resolved()
    same, moved = merge_resume(RunConfig(model="gcn", epochs=9, out="o", threads=2),
                               stored.to_dict(), epochs_done=1)
    assert same.epochs == 9 and same.threads == 2 and same.lr_decay_epoch == 3 and moved is None
    _, moved = merge_resume(RunConfig(model="gcn", epochs=4, lr_decay_epoch=5, out="o"),
                            stored.to_dict(), epochs_done=1)
    assert moved == (3, 5)
    with pytest.raises(ResumeError, match="lr_decay_epoch cannot move"):
        merge_resume(RunConfig(model="gcn", epochs=4, lr_decay_epoch=5, out="o"),
                     stored.to_dict(), epochs_done=2)
    with pytest.raises(ResumeError, match="hidden: 64 -> 32"):
        merge_resume(RunConfig(model="gcn", epochs=4, hidden=32, out="o"), stored.to_dict(), 1)


def test_command_line_lists_the_fields_that_differ_from_the_defaults():
    cfg = RunConfig(model="gcn", K=3, progress=False, train_limit=2)
    assert config_argv(cfg) == ["--model", "gcn", "--train-limit", "2", "--K", "3",
                                "--no-progress"]
    assert command_line(cfg).startswith("python -m benchmarks train --model gcn")


def test_a_new_dataset_and_model_plug_in_with_one_entry_each(tmp_path):
    from torch_acs.experiment.data import _load_synthetic

    def halves(cfg, split, pre, root):  # the synthetic set, test shapes also in train
        shapes, ref, info = _load_synthetic(cfg, "test", pre, root)
        if split == "train":
            shapes = _load_synthetic(cfg, "train", pre, root)[0] + shapes
        return shapes, ref, {**info, "note": "plugged in"}

    class Linear(torch.nn.Module):
        def __init__(self, in_channels, num_classes, *_, **__):
            super().__init__()
            self.lin = torch.nn.Linear(in_channels, num_classes)

        def forward(self, data):
            return self.lin(data.x)

    register_dataset(DatasetSpec("halves", halves), replace=True)
    register_model(ModelSpec("linear", lambda i, c, *a, **k: Linear(i, c)), replace=True)
    try:
        with pytest.raises(ValueError, match="registered already"):
            register_model(ModelSpec("gcn", baselines.gcn_net))
        res = train(RunConfig(model="linear", dataset="halves", input="xyz", epochs=1,
                              synthetic_vertices=120, synthetic_train=2, synthetic_test=1,
                              out=str(tmp_path / "run"), threads=1, progress=False,
                              geodesic_cache=str(tmp_path / "geo")))
        assert res["complete"] and res["data"]["note"] == "plugged in"
        assert res["data"]["num_train"] == 3 and res["num_parameters"] == 3 * 120 + 120
        assert isinstance(build_model("linear", 7, in_channels=3), Linear)
    finally:
        DATASETS.pop("halves")
        MODELS.pop("linear")


def test_remeshed_run_scores_the_original_vertices(tmp_path):
    """With ``remesh``, shapes are remeshed before the operators, trained on
    carried labels, and predictions come back to the original vertices."""
    import numpy as np

    from torch_acs.experiment import load_data

    cfg = RunConfig(model="acscnn", dataset="synthetic", input="hks+nxyz", remesh=250,
                    remesh_variants=2, epochs=1, synthetic_vertices=300, synthetic_train=2,
                    synthetic_test=1, hidden=8, layers=2, head_hidden=16, K=3, num_angles=2,
                    out=str(tmp_path / "run"), threads=1, progress=False,
                    cache=str(tmp_path / "cache"), geodesic_cache=str(tmp_path / "geo"))
    data = load_data(cfg)
    assert len(data.train) == 4  # two remesh variants of each training shape
    a, b = data.train[0], data.train[2]  # the same shape, deterministic and jittered remesh
    assert a.name == b.name and (a.num_nodes != b.num_nodes or not torch.equal(a.pos, b.pos))
    test = data.test[0]
    assert abs(test.num_nodes - 250) < 40 and test.x.shape[1] == 16 + 3
    assert test.orig_y.shape == (300,) and torch.equal(test.orig_y, torch.arange(300))
    assert test.orig_bary.shape == (300, 3) and test.orig_index.shape == (3, 300)
    res = train(cfg)
    pred = np.load(tmp_path / "run" / "predictions.npz")
    assert pred["pred"].shape == pred["target"].shape == (1, 300)
    assert res["princeton"]["curve"][-1] >= res["acc_0"]


def test_input_values_and_their_channels():
    from torch_acs.datasets.synthetic import SyntheticCorrespondence
    from torch_acs.experiment.data import input_channels, spectral_features

    assert [input_channels(k) for k in ("const", "xyz", "nxyz", "hks+nxyz", "shot+nxyz")] == \
        [1, 3, 3, 19, 355]
    for bad in ("hks+hks", "const+hks", "rgb"):
        with pytest.raises(ValueError, match="input must be"):
            input_channels(bad)
    ds = SyntheticCorrespondence(split="test", num_train=1, num_test=1, num_vertices=200)
    x = spectral_features("nxyz+shot")(ds[0]).x
    assert x.shape == (200, 355) and torch.isfinite(x).all()
    norms = x[:, 3:].norm(dim=1)  # SHOT rows are unit vectors (or zero where too few neighbours)
    assert bool(((norms - 1).abs() < 1e-5).logical_or(norms == 0).all())
