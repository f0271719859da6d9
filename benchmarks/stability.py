r"""How much do a first layer's features depend on the triangulation?

    python -m benchmarks stability --shapes 80-99 --out results/remesh/stability.json

For each FAUST test shape, the same surface exists twice: the registration
(MPI-FAUST, the training triangulation) and its independent remesh (FAUST_r).
For each setting this computes, on both meshes, the signals an ACSChebConv
layer combines, ``T_k(L~_theta) x`` for ``k < K`` and every angle (``K = 8``,
``H = 4``: the reduced ACSCNN), and compares them at corresponding points:
FAUST_r vertex ``v`` with label ``t`` against registration vertex ``t``.  The
discrepancy of one channel is ``|f_r(v) - f_reg(t)|`` over the spread (standard
deviation) of ``f_reg`` across the registration's vertices, averaged over the
labelled vertices and the channels of one order ``k``: 0 means the layer sees
the same input on both triangulations; two independent Gaussian signals of the
same spread give 2/sqrt(pi) = 1.13.

Settings: the input ``x`` (``const``: the paper's constant 1; ``hks+nxyz``:
heat kernel signatures and area-normalised coordinates) crossed with the
operators computed on the meshes as they are, or on both meshes remeshed
isotropically to about ``--remesh`` vertices (the features then carried back
to the original vertices barycentrically, as the experiments do).  Writes a
JSON report with the per-order discrepancies and a markdown table.
"""
from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path
from typing import Dict, List

import numpy as np
import torch
from torch_geometric.data import Data

from benchmarks.report import script_command
from torch_acs.utils.files import write_json

SETTINGS = [("const", False), ("const", True), ("hks+nxyz", False), ("hks+nxyz", True)]


def chebyshev_signals(data: Data, x: torch.Tensor, K: int) -> torch.Tensor:
    """``[N, K, H, C]``: ``T_k(L~_h) x`` for ``k < K`` from ``albo_index`` / ``albo_weight``."""
    index, weight = data.albo_index, data.albo_weight.double()
    n, h = data.num_nodes, weight.size(1)
    out = []
    for a in range(h):
        L = torch.sparse_coo_tensor(index.flip(0), weight[:, a], (n, n),
                                    check_invariants=False).coalesce()
        t_prev, t_curr = x, torch.sparse.mm(L, x)
        terms = [x, t_curr]
        for _ in range(2, K):
            t_prev, t_curr = t_curr, 2 * torch.sparse.mm(L, t_curr) - t_prev
            terms.append(t_curr)
        out.append(torch.stack(terms[:K], dim=1))
    return torch.stack(out, dim=2)  # [N, K, H, C]


def layer_signals(mesh: Data, kind: str, remesh: int, K: int, H: int) -> torch.Tensor:
    """The signals of one mesh in one setting, on the mesh's own vertices."""
    from torch_acs.transforms import ALBOTransform, RemeshTransform, SpectralFeatures
    from torch_acs.transforms.remesh import to_original_vertices

    data = Data(pos=mesh.pos.clone(), face=mesh.face.clone())
    if remesh:
        data = RemeshTransform(num_vertices=remesh)(data)
    data = ALBOTransform(num_angles=H)(data)
    if kind == "const":
        x = torch.ones(data.num_nodes, 1, dtype=torch.float64)
    else:
        x = SpectralFeatures(features=("hks", "xyz"))(data).x.double()
    signals = chebyshev_signals(data, x, K)
    if remesh:
        n = signals.shape[0]
        flat = to_original_vertices(signals.reshape(n, -1), data.orig_index, data.orig_bary)
        signals = flat.reshape(-1, *signals.shape[1:])
    return signals


def discrepancy(reg: torch.Tensor, rem: torch.Tensor, labels: torch.Tensor) -> np.ndarray:
    """Per order ``k``: mean over labelled vertices and channels of
    ``|rem(v) - reg(label v)| / std(reg)``."""
    keep = labels >= 0
    a, b = rem[keep], reg[labels[keep]]
    spread = reg.std(dim=0)
    rel = ((a - b).abs() / spread.clamp_min(1e-300)).mean(dim=0)  # [K, H, C]
    constant = spread <= 1e-6 * reg.abs().amax(dim=0).clamp_min(1e-300)  # float32 maps
    rel = torch.where(constant, torch.nan, rel)  # a constant channel (T_0 of the constant input)
    with warnings.catch_warnings():  # an order made of constant channels only
        warnings.simplefilter("ignore", RuntimeWarning)
        per_order = np.nanmean(rel.reshape(rel.shape[0], -1).numpy(), axis=1)
    return np.nan_to_num(per_order, nan=0.0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks stability",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--shapes", default="80-99", help="FAUST shape numbers, e.g. 80-99 or 80,85")
    p.add_argument("--remesh", type=int, default=4000)
    p.add_argument("--K", type=int, default=8)
    p.add_argument("--num-angles", type=int, default=4)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="JSON report (and a .md table beside it)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    from torch_acs.datasets import FAUSTRemeshed
    from torch_acs.datasets.faust import load_faust_mesh

    lo, _, hi = args.shapes.partition("-")
    shapes = (list(range(int(lo), int(hi) + 1)) if hi else
              [int(s) for s in args.shapes.split(",")])
    remeshed = FAUSTRemeshed(split="all", log=False)
    by_name = {n: i for i, n in enumerate(remeshed.names)}
    per_setting: Dict[str, List[np.ndarray]] = {f"{k}{' + remesh' if r else ''}": []
                                                for k, r in SETTINGS}
    started = time.perf_counter()
    for s in shapes:
        reg = load_faust_mesh(s)
        rem = remeshed[by_name[f"tr_reg_{s:03d}"]]
        for (kind, remesh), name in zip(SETTINGS, per_setting):
            r = args.remesh if remesh else 0
            f_reg = layer_signals(reg, kind, r, args.K, args.num_angles)
            f_rem = layer_signals(rem, kind, r, args.K, args.num_angles)
            per_setting[name].append(discrepancy(f_reg, f_rem, rem.y))
        print(f"shape {s}: " + ", ".join(f"{n} {v[-1].mean():.3f}"
                                          for n, v in per_setting.items()), flush=True)
    table = ["| setting | " + " | ".join(f"k={k}" for k in range(args.K)) + " | mean |",
             "| --- |" + " --- |" * (args.K + 1)]
    report = {"command": script_command(argv, "stability"), "shapes": shapes, "K": args.K,
              "num_angles": args.num_angles, "remesh": args.remesh,
              "seconds": time.perf_counter() - started, "settings": {}}
    for name, rows in per_setting.items():
        mean = np.mean(rows, axis=0)
        report["settings"][name] = {"per_order": mean.tolist(), "mean": float(mean.mean()),
                                    "per_shape_mean": [float(r.mean()) for r in rows]}
        table.append(f"| {name} | " + " | ".join(f"{v:.3f}" for v in mean)
                     + f" | {mean.mean():.3f} |")
    text = "\n".join(table) + "\n"
    print(text)
    if args.out:
        write_json(args.out, report)
        Path(args.out).with_suffix(".md").write_text(text)
    return 0
