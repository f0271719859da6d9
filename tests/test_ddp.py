"""DistributedDataParallel on 2 CPU processes (gloo, 127.0.0.1 only).

* the gradient DDP averages over 2 processes (one shape each) equals the
  single-process gradient of the same 2-shape batch, and training keeps the
  replicas identical;
* ``python -m benchmarks ddp`` runs under ``torchrun`` and trains.
"""
import json
import os
import socket
import subprocess
import sys

import pytest
import torch
import torch.multiprocessing as mp
import torch.nn.functional as F
from torch_geometric.data import Batch

from conftest import REPO
from torch_acs import ACSChebConv, ALBOTransform

pytestmark = pytest.mark.skipif(not torch.distributed.is_available() or
                                not torch.distributed.is_gloo_available(),
                                reason="torch.distributed with gloo is needed")

NUM_VERTICES = 300


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SmallNet(torch.nn.Module):
    """Two ACSChebConv layers and a linear head; no batch statistics, no dropout."""

    def __init__(self, num_classes: int, H: int = 2, K: int = 4):
        super().__init__()
        self.conv1 = ACSChebConv(1, 16, K=K, num_angles=H)
        self.conv2 = ACSChebConv(16, 16, K=K, num_angles=H)
        self.lin = torch.nn.Linear(16, num_classes)

    def forward(self, data):
        x = F.elu(self.conv1(data.x, data.albo_index, data.albo_weight))
        x = F.elu(self.conv2(x, data.albo_index, data.albo_weight))
        return self.lin(x)


def _make_data(path):
    """Two articulated creatures of the same template (same N, so per-shape means add up)."""
    from torch_acs.datasets.synthetic import SyntheticCorrespondence

    ds = SyntheticCorrespondence(split="train", num_train=2, num_test=1,
                                 num_vertices=NUM_VERTICES,
                                 pre_transform=ALBOTransform(num_angles=2, curvature_smoothing=2))
    shapes = []
    for i in range(2):
        d = ds[i]
        d.x = torch.ones(d.num_nodes, 1)
        shapes.append(d)
    torch.save(shapes, path)
    return shapes


def _loss(model, data):
    return F.cross_entropy(model(data), data.y)


def _worker(rank, world_size, port, data_path, out_dir):
    torch.set_num_threads(1)
    from torch_acs.distributed import (all_reduce_sum, cleanup, distributed_loader,
                                       init_distributed, wrap_model)

    ctx = init_distributed(backend="gloo", device="cpu", init_method=f"tcp://127.0.0.1:{port}",
                           rank=rank, world_size=world_size)
    shapes = torch.load(data_path, weights_only=False)
    torch.manual_seed(1000 + rank)  # different seeds: DDP must broadcast rank 0's weights
    model = wrap_model(SmallNet(NUM_VERTICES), ctx)
    loader, sampler = distributed_loader(shapes, ctx, batch_size=1, shuffle=False)
    (data,) = list(loader)  # one shape per process
    _loss(model, data).backward()
    grads = {k: p.grad.detach().clone() for k, p in model.module.named_parameters()}
    start = {k: p.detach().clone() for k, p in model.module.named_parameters()}
    names = [str(n) for n in data.name]

    opt = torch.optim.Adam(model.parameters(), lr=0.01)
    losses = []
    for epoch in range(15):
        sampler.set_epoch(epoch)
        for batch in loader:
            opt.zero_grad(set_to_none=True)
            loss = _loss(model, batch)
            loss.backward()
            opt.step()
        # the mean over both processes' shapes
        losses.append(float(all_reduce_sum([float(loss)], ctx)[0]) / world_size)
    final = {k: p.detach().clone() for k, p in model.module.named_parameters()}
    torch.save(dict(grads=grads, start=start, final=final, losses=losses, names=names),
               os.path.join(out_dir, f"rank{rank}.pt"))
    del model, opt
    cleanup(ctx)


@pytest.fixture(scope="module")
def ddp_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ddp")
    shapes = _make_data(tmp / "shapes.pt")
    os.environ.setdefault("GLOO_SOCKET_IFNAME", "lo")  # 127.0.0.1 only
    mp.spawn(_worker, args=(2, _free_port(), str(tmp / "shapes.pt"), str(tmp)), nprocs=2,
             join=True)
    ranks = [torch.load(tmp / f"rank{r}.pt", weights_only=False) for r in range(2)]
    return shapes, ranks


def test_ddp_gradient_equals_single_process_batch(ddp_run):
    shapes, ranks = ddp_run
    # each process had its own shape
    assert ranks[0]["names"] != ranks[1]["names"]
    # the single-process reference: the same 2-shape batch in one forward
    model = SmallNet(NUM_VERTICES)
    model.load_state_dict(ranks[0]["start"])
    for k, v in ranks[1]["start"].items():  # DDP broadcast rank 0's initial weights
        torch.testing.assert_close(v, ranks[0]["start"][k], rtol=0, atol=0)
    _loss(model, Batch.from_data_list(shapes)).backward()
    for name, p in model.named_parameters():
        for r in range(2):
            torch.testing.assert_close(ranks[r]["grads"][name], p.grad, rtol=0, atol=1e-5,
                                       msg=lambda m: f"{name}, rank {r}: {m}")
    # not vacuous: the two shapes' own gradients differ from their average
    one = SmallNet(NUM_VERTICES)
    one.load_state_dict(ranks[0]["start"])
    _loss(one, shapes[0]).backward()
    gap = max(float((q.grad - p.grad).abs().max())
              for q, p in zip(one.parameters(), model.parameters()))
    assert gap > 1e-3


def test_ddp_trains_and_keeps_replicas_equal(ddp_run):
    _, ranks = ddp_run
    losses = ranks[0]["losses"]
    assert losses == ranks[1]["losses"]
    assert losses[-1] < losses[0] - 0.5, losses  # ln(300) = 5.7: it learns
    for k, v in ranks[0]["final"].items():
        torch.testing.assert_close(ranks[1]["final"][k], v, rtol=0, atol=1e-6)
        assert not torch.equal(v, ranks[0]["start"][k])  # it moved


def test_torchrun_cli(tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ, GLOO_SOCKET_IFNAME="lo", OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc_per_node",
           "2", "--master_addr", "127.0.0.1", "--master_port", str(_free_port()),
           "-m", "benchmarks", "ddp", "--dataset", "synthetic",
           "--synthetic-train", "4", "--synthetic-test", "2", "--synthetic-vertices", "300",
           "--epochs", "4", "--hidden", "16", "--layers", "2", "--K", "4",
           "--num-angles", "2", "--head-hidden", "32", "--dropout", "0", "--lr", "0.01",
           "--threads", "1", "--no-progress", "--out", str(out)]
    subprocess.run(cmd, check=True, env=env, cwd=REPO, timeout=600, capture_output=True)
    res = json.loads((out / "result.json").read_text())
    assert res["world_size"] == 2 and res["backend"] == "gloo" and res["complete"]
    loss = [h["loss"] for h in res["history"]]
    assert loss[-1] < loss[0]
    import numpy as np

    with np.load(out / "predictions.npz") as z:
        assert z["pred"].shape == z["target"].shape == (2, 300)
        assert len(z["names"]) == 2
