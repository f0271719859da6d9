"""Check the layer, the transform and a training step on an accelerator against the CPU.

    python -m benchmarks device-check --device cuda --out device_check.json

Runs, on FAUST tr_reg_000 (or ``--synthetic`` shapes when FAUST is absent):
``ALBOTransform`` with ``pos`` on the device (operators must come back on the
device, equal to the CPU's), ``ACSChebConv`` forward and backward (outputs and
gradients against the same layer on the CPU), and one optimiser step of the
reduced ACSCNN network (loss equal to the CPU's before the step, finite after),
then writes every difference and timing to ``--out``.  Exits non-zero when a
check fails.  With ``--device cpu`` it checks the CPU against itself (what the
tests run).
"""
from __future__ import annotations

import argparse
import json
import time

import torch
import torch.nn.functional as F

from torch_acs.utils.files import write_json


def _mesh(synthetic: bool):
    from torch_geometric.data import Data

    if not synthetic:
        try:
            from torch_acs.datasets.faust import load_faust_mesh
            return load_faust_mesh(0), "FAUST tr_reg_000"
        except FileNotFoundError:
            pass
    from torch_acs.datasets.synthetic import make_template
    pos, face = make_template(600)
    return Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T)), \
        "synthetic template (600 vertices)"


def _sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks device-check",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cuda")
    p.add_argument("--synthetic", action="store_true", help="a generated mesh instead of FAUST")
    p.add_argument("--rtol", type=float, default=1e-4)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    from torch_acs import ACSChebConv, ALBOTransform
    from torch_acs.models import build_model
    from torch_acs.transforms import shared_pre_transform

    device = torch.device(args.device)
    mesh, name = _mesh(args.synthetic)
    report = {"device": str(device), "mesh": name, "torch": torch.__version__, "checks": {}}
    if device.type == "cuda":
        report["gpu"] = torch.cuda.get_device_name(device)

    def check(key, ok, **values):
        report["checks"][key] = {"ok": bool(ok), **values}

    cpu = ALBOTransform(num_angles=4)(mesh.clone())
    t0 = time.perf_counter()
    dev = ALBOTransform(num_angles=4)(mesh.clone().to(device))
    _sync(device)
    diff = float((dev.albo_weight.cpu() - cpu.albo_weight).abs().max())
    check("transform", dev.albo_weight.device.type == device.type and diff < 1e-5,
          max_abs_diff=diff, seconds=time.perf_counter() - t0)

    torch.manual_seed(0)
    conv = ACSChebConv(16, 32, K=8, num_angles=4)
    x = torch.randn(mesh.num_nodes, 16)
    out_cpu = conv(x, cpu.albo_index, cpu.albo_weight)
    out_cpu.square().mean().backward()
    grad_cpu = torch.cat([q.grad.flatten() for q in conv.parameters()])
    conv_dev = conv.to(device)
    conv_dev.zero_grad()
    t0 = time.perf_counter()
    out_dev = conv_dev(x.to(device), dev.albo_index, dev.albo_weight.to(torch.float32))
    out_dev.square().mean().backward()
    _sync(device)
    grad_dev = torch.cat([q.grad.flatten() for q in conv_dev.parameters()])
    rel_out = float((out_dev.cpu() - out_cpu).norm() / out_cpu.norm())
    rel_grad = float((grad_dev.cpu() - grad_cpu).norm() / grad_cpu.norm().clamp_min(1e-30))
    check("layer", rel_out < args.rtol and rel_grad < args.rtol, rel_output=rel_out,
          rel_gradient=rel_grad, seconds=time.perf_counter() - t0)

    data = shared_pre_transform(num_angles=4)(mesh.clone())
    data.y = torch.arange(mesh.num_nodes)
    torch.manual_seed(0)
    net = build_model("acscnn", mesh.num_nodes, hidden=32, num_layers=4, head_hidden=64, K=8,
                      num_angles=4, dropout=0.0)
    loss_cpu = float(F.cross_entropy(net(data), data.y))
    net = net.to(device)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    t0 = time.perf_counter()
    loss = F.cross_entropy(net(data.to(device)), data.y.to(device))
    loss.backward()
    opt.step()
    _sync(device)
    after = float(F.cross_entropy(net(data), data.y))
    check("training_step", abs(float(loss) - loss_cpu) < args.rtol * max(1.0, abs(loss_cpu))
          and after == after, loss_cpu=loss_cpu, loss_device=float(loss), loss_after=after,
          seconds=time.perf_counter() - t0)

    report["ok"] = all(c["ok"] for c in report["checks"].values())
    print(json.dumps(report, indent=1))
    if args.out:
        write_json(args.out, report)
    return 0 if report["ok"] else 1
