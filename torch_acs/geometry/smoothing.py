"""Taubin's λ|μ smoothing: a scanner's noise taken out of the positions, the shape kept."""
from __future__ import annotations

import numbers

import numpy as np
import scipy.sparse as sp

from .mesh import vertex_adjacency
from .spikes import _edges

#: Taubin's positive step: the fraction of the way to the neighbours' mean.
TAUBIN_LAMBDA = 0.5
#: Taubin's negative step; ``mu < -lambda`` keeps low frequencies (the shape)
#: from shrinking. ``1/lambda + 1/mu = 0.11``: on a regular triangulation the
#: pass band ends at waves of about 9 edge lengths.
TAUBIN_MU = -0.53


def whole_steps(value, name: str) -> int:
    """``value`` as an ``int`` if it is a whole number ``>= 0`` (not a bool), else a
    :class:`ValueError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ValueError(f"{name} must be a whole number of steps >= 0, got {value!r}")
    return int(value)


def taubin_smoothed(pos: np.ndarray, face: np.ndarray, iterations: int,
                    lam: float = TAUBIN_LAMBDA, mu: float = TAUBIN_MU) -> np.ndarray:
    r"""``[N, 3]``: ``pos`` after ``iterations`` steps of Taubin's smoothing
    (Taubin, SIGGRAPH 1995), each a shrinking step ``lam`` and an inflating
    step ``mu`` of the umbrella operator:

    .. math::
        p \leftarrow p + \lambda\,U p, \qquad p \leftarrow p + \mu\,U p, \qquad
        (U p)_v = \frac{1}{|N(v)|} \sum_{j \in N(v)} (p_j - p_v),

    with :math:`N(v)` the vertices that share an edge with :math:`v`. Each
    step damps variation over a few edge lengths (noise, folds) and keeps
    longer waves; being a graph filter it is measured in edge hops, not
    metres, and does not depend on the mesh's scale or position. Vertices in no
    face do not move.

    Args:
        pos (numpy.ndarray): ``[N, 3]`` vertex positions.
        face (numpy.ndarray): ``[F, 3]`` triangles.
        iterations (int): Number of λ|μ steps; ``0`` returns a copy of ``pos``.
        lam (float): ``0 < lam < 1``. (default: :data:`TAUBIN_LAMBDA`)
        mu (float): ``mu < -lam``. (default: :data:`TAUBIN_MU`)
    """
    iterations = whole_steps(iterations, "iterations")
    if not 0 < lam < 1:
        raise ValueError(f"lam must lie in (0, 1), got {lam!r}")
    if not mu < -lam:
        raise ValueError(f"mu must be below -lam = {-lam!r} (else the shape shrinks), "
                         f"got {mu!r}")
    pos = np.array(pos, dtype=np.float64)
    if iterations == 0 or len(face) == 0:
        return pos
    n = len(pos)
    edges = _edges(np.asarray(face, dtype=np.int64), n)[0]
    adjacency = vertex_adjacency(edges, n)
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    has_ring = degree > 0
    mean_of = sp.diags(np.where(has_ring, 1.0 / np.maximum(degree, 1), 0.0)) @ adjacency
    for _ in range(iterations):
        for step in (lam, mu):
            pos[has_ring] += step * (mean_of @ pos - pos)[has_ring]
    return pos
