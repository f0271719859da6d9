"""SplineConv forward + backward: this package's plain-torch layer vs torch-spline-conv's kernels.

    python -m benchmarks speed spline --threads 1 --reps 3 --out results/spline_speed.json

The graph is FAUST ``tr_reg_000`` (``--mesh``; its edges both ways, Cartesian
pseudo-coordinates in [0, 1]^3 as ``shared_pre_transform`` makes them), the
layer ``SplineConv(C, C, dim=3, kernel_size=5, degree=1, aggr='add')`` of
PyG's FAUST example, ``C = --channels`` (64).  Variants, all with the same
weights, timed interleaved in this one process (medians):

* ``torch``: :class:`torch_acs.nn.spline_conv.SplineConv` (basis in torch,
  aggregate-then-weight: one ``index_add`` into ``[N, K, C]`` and one GEMM);
* ``compiled``: torch-spline-conv's compiled ``spline_basis`` and
  ``spline_weighting`` (the kernels older PyG SplineConv used) per edge, summed
  with ``index_add``, plus the same root weight and bias;
* ``compiled_basis``: only the basis from torch-spline-conv (``spline_basis``
  timed alone, against the torch one, ``torch_basis``).

Outputs and input gradients of ``torch`` and ``compiled`` are compared.  Needs
``torch-spline-conv`` (``.ci/run`` builds it); exits with a message otherwise.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics

import torch

from benchmarks.report import save_result, script_command
from benchmarks.speed.layer import FAUST_DEFAULT
from benchmarks.timing import cpu_model, rotated, timed


def faust_graph(path):
    """``(edge_index [2, E], pseudo [E, 3], N)`` of a mesh file."""
    import torch_geometric.transforms as T

    from torch_acs.io import read_mesh

    data = T.Cartesian(cat=False)(T.FaceToEdge()(read_mesh(path)))
    return data.edge_index, data.edge_attr, data.num_nodes


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--mesh", default=str(FAUST_DEFAULT))
    p.add_argument("--channels", type=int, default=64)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", default=None, help="JSON report")
    args = p.parse_args(argv)
    try:
        import torch_spline_conv as tsc
    except ImportError:
        raise SystemExit("torch-spline-conv is not installed (pip install --no-build-isolation "
                         "torch-spline-conv; .ci/run does)") from None
    from torch_acs.nn.spline_conv import SplineConv, spline_basis

    if args.threads:
        torch.set_num_threads(args.threads)
    edge_index, pseudo, n = faust_graph(args.mesh)
    src, dst = edge_index
    torch.manual_seed(0)
    c = args.channels
    conv = SplineConv(c, c, dim=3, kernel_size=5, degree=1, aggr="add")
    x = torch.randn(n, c, requires_grad=True)
    ks = conv.kernel_size.clone()
    is_open = conv.is_open_spline.clone()

    def run_torch():
        x.grad = None
        out = conv(x, edge_index, pseudo)
        out.square().sum().backward()
        return out.detach(), x.grad.clone()

    def run_compiled():
        x.grad = None
        basis, index = tsc.spline_basis(pseudo, ks, is_open, 1)
        msg = tsc.spline_weighting(x[src], conv.weight, basis, index)
        out = x.new_zeros(n, c).index_add(0, dst, msg) + conv.lin(x) + conv.bias
        out.square().sum().backward()
        return out.detach(), x.grad.clone()

    def torch_basis():
        return spline_basis(pseudo, conv._ks, conv._open, 1)

    def compiled_basis():
        return tsc.spline_basis(pseudo, ks, is_open, 1)

    a_out, a_grad = run_torch()
    b_out, b_grad = run_compiled()
    agreement = {"output_rel": float((a_out - b_out).abs().max() / a_out.abs().max()),
                 "grad_rel": float((a_grad - b_grad).abs().max() / a_grad.abs().max())}
    print(f"N={n}, E={edge_index.size(1)}, C={c}, threads={torch.get_num_threads()}; "
          f"torch vs compiled: output {agreement['output_rel']:.1e}, "
          f"grad {agreement['grad_rel']:.1e} (max abs diff / max abs)")
    variants = {"torch": run_torch, "compiled": run_compiled, "torch_basis": torch_basis,
                "compiled_basis": compiled_basis}
    samples = {k: [] for k in variants}
    load_before = os.getloadavg()
    for i in range(args.reps):
        for name in rotated(list(variants), i):
            samples[name].append(timed(variants[name])[0])
            print(f"  rep {i} {name}: {samples[name][-1]:.3f} s", flush=True)
    load_after = os.getloadavg()
    med = {k: statistics.median(v) for k, v in samples.items()}
    ratios = {"compiled / torch": med["compiled"] / med["torch"],
              "compiled_basis / torch_basis": med["compiled_basis"] / med["torch_basis"],
              "torch_basis / torch": med["torch_basis"] / med["torch"]}
    for k, v in med.items():
        print(f"{k:<15} {v:8.3f} s")
    for k, v in ratios.items():
        print(f"{k:<30} {v:8.3f}")
    result = {"command": script_command(argv, "speed spline"), "mesh": args.mesh, "num_nodes": n,
              "num_edges": int(edge_index.size(1)), "channels": c,
              "threads": torch.get_num_threads(), "torch": torch.__version__,
              "torch_spline_conv": getattr(tsc, "__version__", "?"),
              "python": platform.python_version(), "cpu": cpu_model(),
              "load_average_before": load_before, "load_average_after": load_after,
              "agreement": agreement, "samples_s": samples, "median_s": med, "ratios": ratios}
    save_result(args.out, result)
    return result
