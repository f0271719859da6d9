"""Timing benchmarks, one module each: ``python -m benchmarks speed <name> ...``.

* ``layer`` -- ACSChebConv against the released algorithm and PyG ChebConv;
* ``epoch`` -- a training step of the full ACSCNN network, fast vs released layer;
* ``albo`` -- ALBOTransform against a released-style pre-computation, by mesh size;
* ``hparams`` -- layer cost against H, K and width;
* ``robustness`` -- ALBO pre-processing of large and damaged meshes;
* ``spline`` -- SplineConv: the plain-torch layer against torch-spline-conv's kernels;
* ``shot`` -- SHOT descriptors per mesh, against the 0.5 s target;
* ``lambda_bound`` -- the exact ``lambda*`` iteration against a residual bound;
* ``remesh_cache`` -- a run's remesh with an empty remesh cache against a hit.

Every competitor is timed in the same process and run; medians (machines here are noisy).
"""
from __future__ import annotations

import importlib
import sys
from typing import Optional, Sequence

BENCHMARKS = ("layer", "epoch", "albo", "hparams", "robustness", "spline", "shot",
              "lambda_bound", "remesh_cache")


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(argv or [])
    if not argv or argv[0] not in BENCHMARKS:
        print(f"usage: python -m benchmarks speed {{{','.join(BENCHMARKS)}}} [options]\n\n"
              + __doc__.split("\n\n")[1], file=sys.stderr)
        return 0 if argv[:1] in (["-h"], ["--help"]) else 2
    rc = importlib.import_module(f"benchmarks.speed.{argv[0]}").main(argv[1:])
    return rc if isinstance(rc, int) else 0
