"""Would a cheaper ``lambda*`` do?  The exact iteration against a residual bound.

    python -m benchmarks speed lambda_bound --out results/lambda_bound.json
    python -m benchmarks speed lambda_bound --meshes torus --sizes 110k --slack 1e-3

``albo_operators`` computes each angle's ``lambda*`` (the largest eigenvalue of
``D^-1/2 S D^-1/2``) to a residual of ``1e-8 lambda*`` and lets ARPACK certify
it; on large meshes with a clustered top spectrum that is most of its cost.
The alternative measured here stops Lanczos once the residual ``r`` of its top
Ritz pair ``(theta, x)`` is at most ``slack * theta`` and takes ``theta + r``
(at most the Gershgorin bound) as ``lambda*``.  That is an upper bound only
if no eigenvalue lies above ``theta + r``: there is an eigenvalue within ``r``
of ``theta``, but nothing says it is the largest.  Two starts:

* ``warm``: as the exact path does, from the previous angle's eigenvector
  (plus a fixed pseudo-random part);
* ``cold``: every angle from the fixed pseudo-random start.

For every mesh (FAUST ``tr_reg_000`` and its subdivisions, the jittered torus;
see ``benchmarks speed albo``) the JSON records, per variant, the median CPU
time of the whole ``albo_operators`` call (one BLAS thread, ``--repeats``),
the Lanczos products per angle, and ``lambda / lambda_exact - 1`` per angle:
a negative value is a bound that failed (the operator's spectrum then leaves
``[-1, 1]``).  The variants run in this process, interleaved with the exact one.
"""
from __future__ import annotations

import argparse
import time
from contextlib import nullcontext
from unittest import mock

import numpy as np

from benchmarks.report import save_result, script_command
from benchmarks.speed import albo as albo_bench
from benchmarks.timing import cpu_model
from torch_acs.geometry import albo as albo_module
from torch_acs.io.ply import read_ply


def bound_eigenpair(slack: float, start: str, products: list):
    """A stand-in for :func:`torch_acs.geometry.albo._top_eigenpair` that returns
    the residual bound ``theta + r`` (see the module docstring), counting its
    matrix products into ``products`` (one entry per call)."""

    def top(matrix, v0, tol, maxiter, stacklevel=3, bound=None, workspace=None):
        counted = _Counting(matrix)
        products.append(0)
        if start == "cold":
            v0 = albo_module._lanczos_start(matrix.shape[0])
        theta, x, _ = albo_module._lanczos(counted, v0, slack, basis=workspace)
        products[-1] = counted.count
        residual = float(np.linalg.norm(matrix @ x - theta * x))
        return min(theta + residual, bound), x

    return top


class _Counting:
    """A matrix that counts its products with vectors."""

    def __init__(self, matrix):
        self.matrix, self.shape, self.count = matrix, matrix.shape, 0

    def __matmul__(self, vector):
        self.count += 1
        return self.matrix @ vector


def run_variant(pos, face, variant):
    """``(ALBO, cpu_s, products per angle)`` for ``variant``: ``'exact'`` or
    ``(start, slack)``."""
    exact = variant == "exact"
    products = None if exact else []
    patch = nullcontext() if exact else mock.patch.object(
        albo_module, "_top_eigenpair", bound_eigenpair(variant[1], variant[0], products))
    with patch:
        t0 = time.process_time()
        out = albo_module.albo_operators(pos, face)
        cpu = time.process_time() - t0
    return out, cpu, products


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--mesh", default=str(albo_bench.FAUST_MESH))
    p.add_argument("--meshes", nargs="+", default=list(albo_bench.MESHES),
                   choices=albo_bench.MESHES)
    p.add_argument("--sizes", nargs="+", default=list(albo_bench.SIZES),
                   choices=list(albo_bench.SIZES))
    p.add_argument("--slack", type=float, nargs="+", default=[1e-3, 1e-4])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=None, help="JSON report")
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    faust = read_ply(args.mesh) if "faust" in args.meshes else None
    variants = ["exact"] + [(start, s) for s in args.slack for start in ("warm", "cold")]
    names = ["exact"] + [f"{start}_{s:g}" for start, s in variants[1:]]
    rows = {}
    with albo_module.single_threaded_blas():
        for mesh in args.meshes:
            for size in args.sizes:
                pos, face = albo_bench.benchmark_mesh(mesh, size, faust)
                samples = {name: [] for name in names}
                outputs = {}
                for name, variant in zip(names, variants):  # warm-up, and the outputs
                    outputs[name] = run_variant(pos, face, variant)
                for _ in range(args.repeats):
                    for name, variant in zip(names, variants):
                        samples[name].append(run_variant(pos, face, variant)[1])
                exact = outputs["exact"][0].lambda_max
                row = {"mesh": mesh, "num_vertices": int(len(pos)), "variants": {}}
                for name in names:
                    out, _, products = outputs[name]
                    over = out.lambda_max / exact - 1.0
                    row["variants"][name] = {
                        "cpu_s": float(np.median(samples[name])), "cpu_samples_s": samples[name],
                        "products_per_angle": products,
                        "lambda_over_exact": [float(v) for v in over],
                        "bound_failed": bool((over < 0).any()) if products else False}
                key = f"{mesh}-{size}"
                rows[key] = row
                cells = "  ".join(
                    f"{name} {v['cpu_s']:.2f}s"
                    + ("" if v["products_per_angle"] is None else
                       f" [{sum(v['products_per_angle'])} products, over "
                       f"{min(v['lambda_over_exact']):+.1e}..{max(v['lambda_over_exact']):+.1e}]")
                    for name, v in row["variants"].items())
                print(f"{key:11s} N={len(pos):7d}  {cells}", flush=True)
    result = {"command": script_command(argv, "speed lambda_bound"),
              "machine": {"cpu_model": cpu_model()}, "blas_threads": 1, "rows": rows}
    save_result(args.out, result)
    return result
