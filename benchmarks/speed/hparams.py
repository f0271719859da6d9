"""What alpha, H (num_angles) and K cost on a FAUST mesh.

    python -m benchmarks speed hparams [--mesh 0] [--threads 1] [--channels 64]
                                         [--json cost.json] [--markdown]

Measures, on one FAUST registration (6890 vertices):

* ``ALBOTransform`` wall time for H in ``--angles`` (alpha = 10) and for
  alpha = 0 (isotropic: no curvature, the same operator for every angle),
  plus the size of ``albo_weight``;
* one ``ACSChebConv(C, C)`` layer's forward and forward+backward time for H in
  ``--angles`` at K = 16 and for K in ``--orders`` at H = 8, with its
  parameter count ``(1 + (K-1) H) C^2 + C``.

Times are the best of ``--repeats`` runs after one warm-up, on
``--threads`` CPU threads (default 1, for torch and for NumPy/SciPy's BLAS,
so that the numbers depend less on what else the machine runs).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

if "--threads" in sys.argv[:-1]:  # before NumPy loads its BLAS: SciPy/NumPy threads too
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(_var, sys.argv[sys.argv.index("--threads") + 1])
else:
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

import torch  # noqa: E402


from torch_geometric.data import Data  # noqa: E402

from torch_acs import ACSChebConv, ALBOTransform  # noqa: E402


def _best_time(fn, repeats):
    """Fastest of ``repeats`` runs after a warm-up: on a shared machine other
    jobs only ever add time, so the minimum is the least disturbed estimate."""
    fn()  # warm-up (operator caches, allocator)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def load_mesh(index, root=None):
    from torch_acs.datasets.faust import FAUSTSource, default_faust_root

    with FAUSTSource(default_faust_root() if root is None else root).open() as read:
        pos, face = read(index)
    return Data(pos=torch.from_numpy(pos).float(), face=torch.from_numpy(face.T.copy()))


def transform_costs(mesh, angles, repeats):
    rows = []
    for alpha in (10.0, 0.0):
        for H in angles if alpha else [max(angles)]:
            tr = ALBOTransform(alpha=alpha, num_angles=H)
            t = _best_time(lambda: tr(mesh.clone()), repeats)
            out = tr(mesh.clone())
            rows.append(dict(alpha=alpha, H=H, seconds=t, nnz=int(out.albo_index.size(1)),
                             weight_mb=out.albo_weight.numel() * 4 / 2**20))
    return rows


def layer_costs(mesh, grid, channels, repeats, seed=0):
    rows = []
    gen = torch.Generator().manual_seed(seed)
    max_h = max(h for h, _ in grid)
    data = ALBOTransform(alpha=10.0, num_angles=max_h)(mesh.clone())
    x = torch.randn(data.num_nodes, channels, generator=gen)
    for H, K in grid:
        torch.manual_seed(seed)
        conv = ACSChebConv(channels, channels, K=K, num_angles=H)
        index = data.albo_index
        weight = data.albo_weight[:, :: max_h // H][:, :H].contiguous() if H < max_h \
            else data.albo_weight
        with torch.no_grad():
            fwd = _best_time(lambda: conv(x, index, weight), repeats)
        xg = x.clone().requires_grad_(True)

        def step():
            conv.zero_grad(set_to_none=True)
            conv(xg, index, weight).square().mean().backward()

        both = _best_time(step, repeats)
        params = sum(p.numel() for p in conv.parameters())
        rows.append(dict(H=H, K=K, channels=channels, forward_ms=1e3 * fwd,
                         forward_backward_ms=1e3 * both, parameters=params))
    return rows


def markdown(result):
    lines = [f"ALBOTransform on FAUST tr_reg_{result['mesh']:03d} "
             f"({result['num_nodes']} vertices), {result['threads']} thread(s):", "",
             "| alpha | H | time (s) | albo_weight (MB) |", "| --- | --- | --- | --- |"]
    for r in result["transform"]:
        lines.append(f"| {r['alpha']:g} | {r['H']} | {r['seconds']:.2f} | {r['weight_mb']:.2f} |")
    c = result["layer"][0]["channels"]
    lines += ["", f"ACSChebConv({c}, {c}) on the same mesh, {result['threads']} thread(s):", "",
              "| H | K | parameters | forward (ms) | forward + backward (ms) |",
              "| --- | --- | --- | --- | --- |"]
    for r in result["layer"]:
        lines.append(f"| {r['H']} | {r['K']} | {r['parameters']:,} | {r['forward_ms']:.1f} | "
                     f"{r['forward_backward_ms']:.1f} |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mesh", type=int, default=0)
    p.add_argument("--faust", default=None)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--channels", type=int, default=64)
    p.add_argument("--angles", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    p.add_argument("--orders", type=int, nargs="+", default=[2, 4, 8, 16, 32])
    p.add_argument("--fixed-K", type=int, default=16)
    p.add_argument("--fixed-H", type=int, default=8)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--transform-repeats", type=int, default=2)
    p.add_argument("--json", default=None, help="write the measurements here")
    p.add_argument("--markdown", action="store_true", help="print markdown tables")
    args = p.parse_args(argv)
    if max(args.angles) % args.fixed_H or any(max(args.angles) % h for h in args.angles):
        p.error("every H must divide the largest one (angles are taken as a subset)")

    torch.set_num_threads(args.threads)
    mesh = load_mesh(args.mesh, args.faust)
    grid = [(H, args.fixed_K) for H in args.angles]
    grid += [(args.fixed_H, K) for K in args.orders if (args.fixed_H, K) not in grid]
    result = dict(mesh=args.mesh, num_nodes=int(mesh.num_nodes), threads=args.threads,
                  torch=torch.__version__, machine=platform.machine(),
                  transform=transform_costs(mesh, args.angles, args.transform_repeats),
                  layer=layer_costs(mesh, grid, args.channels, args.repeats))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    print(markdown(result) if args.markdown else json.dumps(result, indent=1))
    return result
