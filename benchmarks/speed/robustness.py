"""Large defective meshes through the ALBO pipeline: time per stage and scaling.

    python -m benchmarks speed robustness [--levels 5 6 7]

Each level is a noisy icosphere (level 7: 163,842 vertices, 327,680 faces)
with defects added: 1% of the faces reversed, zero-area faces, isolated
vertices, a non-manifold fin and repeated faces. The time ratio between
consecutive levels (4x the vertices) should stay near 4: nothing quadratic.
"""
from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from torch_acs.geometry import albo_operators, primitives, principal_directions
from torch_acs.geometry.validation import MeshWarning, check_mesh, clean_mesh


def defective_sphere(level: int, seed: int = 0):
    pos, face = primitives.icosphere(level)
    rng = np.random.default_rng(seed)
    pos = pos * (1 + 0.1 * np.sin(3 * pos[:, :1]) + 0.002 * rng.normal(size=(len(pos), 1)))
    n = len(pos)
    flip = rng.random(len(face)) < 0.01
    face = face.copy()
    face[flip] = face[flip][:, [0, 2, 1]]
    # zero-area faces through copies of existing vertices
    picks = rng.choice(len(face), 100, replace=False)
    copies = face[picks, 0]
    degenerate = np.stack([face[picks, 0], n + np.arange(100), face[picks, 1]], 1)
    isolated = rng.normal(size=(50, 3)) * 3
    fin_vertex = 2 * (pos[face[0, 0]] + pos[face[0, 1]])
    pos = np.concatenate([pos, pos[copies], isolated, [fin_vertex]])
    fin = [[face[0, 0], face[0, 1], len(pos) - 1]]
    face = np.concatenate([face, degenerate, fin, face[:20, [1, 2, 0]]])
    return pos, face


def timed(fn, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels", type=int, nargs="+", default=[5, 6, 7])
    args = parser.parse_args()
    warnings.simplefilter("ignore", MeshWarning)
    previous = None
    print(f"{'level':>5} {'vertices':>9} {'faces':>9} {'check':>7} {'clean':>7} "
          f"{'dirs':>7} {'albo':>7}  ratio")
    for level in args.levels:
        pos, face = defective_sphere(level)
        (p, f), t_check = timed(check_mesh, pos, face)
        clean, t_clean = timed(clean_mesh, p, f)
        _, t_dirs = timed(principal_directions, pos, face)
        op, t_albo = timed(albo_operators, pos, face)
        assert np.isfinite(op.weight).all()
        ratio = f"{t_albo / previous:.2f}" if previous else "-"
        previous = t_albo
        print(f"{level:>5} {len(pos):>9} {len(face):>9} {t_check:>7.3f} {t_clean:>7.3f} "
              f"{t_dirs:>7.3f} {t_albo:>7.3f}  {ratio}"
              f"   (flipped {int(clean.flipped.sum())}, kept {len(clean.face)} faces)")
