"""Taubin's λ|μ smoothing: a scanner's noise taken out of the positions, the shape kept."""
from __future__ import annotations

import numbers

import numpy as np
import scipy.sparse as sp

from .mesh import vertex_adjacency, vertex_normals
from .spikes import _edges

#: Taubin's positive step: the fraction of the way to the neighbours' mean.
TAUBIN_LAMBDA = 0.5
#: Taubin's negative step; ``mu < -lambda`` keeps low frequencies (the shape)
#: from shrinking. ``1/lambda + 1/mu = 0.11``: on a regular triangulation the
#: pass band ends at waves of about 9 edge lengths.
TAUBIN_MU = -0.53
#: :func:`adaptive_smoothed` takes another step while it lowers the mesh's
#: :func:`roughness` by at least this fraction. On clean bodies one step lowers
#: it by 6.6 % at most (``python -m benchmarks roughness``: FAUST's
#: registrations, FAUST_r, SCAPE, remeshes to 500-12,000 vertices, with holes,
#: debris or a fin; partial scans of them up to 9.4 %); with normal noise of
#: 1 / 3 / 10 mm by about 3 / 16 / 29 % at 3000 vertices and 21 / 31 / 27 % at
#: 12,000.
AUTO_MIN_DROP = 0.1
#: At most this many steps of :func:`adaptive_smoothed`.
AUTO_MAX_STEPS = 10


def whole_steps(value, name: str) -> int:
    """``value`` as an ``int`` if it is a whole number ``>= 0`` (not a bool), else a
    :class:`ValueError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ValueError(f"{name} must be a whole number of steps >= 0, got {value!r}")
    return int(value)


def roughness(pos: np.ndarray, face: np.ndarray) -> float:
    r"""How far the vertices stand off the surface their neighbours span, in
    edge lengths: the median over interior vertices :math:`v` of
    :math:`|n_v \cdot (U p)_v|` (:math:`U` the umbrella operator of
    :func:`taubin_smoothed`, :math:`n_v` the area-weighted normal) over the
    median edge length. Scale-free; ``0`` for a plane. On a clean mesh it is
    about curvature times edge length (0.04-0.12 on the bodies of 3000-12,500
    vertices measured, 0.2 at 500), noise adds about its amplitude over the
    edge length. Vertices
    on a boundary edge are left out (their rings are one-sided); ``nan`` when
    no vertex is left.
    """
    pos = np.asarray(pos, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64)
    return _roughness(pos, face, *_umbrella(face, len(pos)))


def _roughness(pos, face, mean_of, has_ring, edges, interior) -> float:
    """:func:`roughness` given the mesh's :func:`_umbrella`."""
    if not interior.any():
        return float("nan")
    offset = (mean_of @ pos - pos)[interior]
    normal = vertex_normals(pos, face)[interior]
    d = pos[edges[:, 1]] - pos[edges[:, 0]]
    edge = float(np.median(np.sqrt((d * d).sum(axis=1))))
    if not edge > 0:
        return float("nan")
    return float(np.median(np.abs((offset * normal).sum(axis=1)))) / edge


def _umbrella(face: np.ndarray, n: int):
    """``(mean_of [N, N] CSR, has_ring [N], edges [E, 2], interior [N])``:
    ``mean_of @ p`` is every vertex's mean of its neighbours (0 for vertices in
    no face); the edges without the self-edges of faces that repeat a vertex;
    the vertices with a ring and on no boundary edge (of one face)."""
    edges, count = _edges(face, n)
    adjacency = vertex_adjacency(edges, n)
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    has_ring = degree > 0
    mean_of = sp.diags(np.where(has_ring, 1.0 / np.maximum(degree, 1), 0.0)) @ adjacency
    interior = has_ring.copy()
    interior[edges[count == 1].ravel()] = False
    return mean_of.tocsr(), has_ring, edges, interior


def _check_steps(lam: float, mu: float) -> None:
    if not 0 < lam < 1:
        raise ValueError(f"lam must lie in (0, 1), got {lam!r}")
    if not mu < -lam:
        raise ValueError(f"mu must be below -lam = {-lam!r} (else the shape shrinks), "
                         f"got {mu!r}")


def _taubin_step(pos: np.ndarray, mean_of, has_ring: np.ndarray, lam: float,
                 mu: float) -> None:
    """One λ|μ step of :func:`taubin_smoothed`, in place."""
    for step in (lam, mu):
        pos[has_ring] += step * (mean_of @ pos - pos)[has_ring]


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
    _check_steps(lam, mu)
    pos = np.array(pos, dtype=np.float64)
    if iterations == 0 or len(face) == 0:
        return pos
    mean_of, has_ring, _, _ = _umbrella(np.asarray(face, dtype=np.int64), len(pos))
    for _ in range(iterations):
        _taubin_step(pos, mean_of, has_ring, lam, mu)
    return pos


def adaptive_smoothed(pos: np.ndarray, face: np.ndarray, min_drop: float = AUTO_MIN_DROP,
                      max_steps: int = AUTO_MAX_STEPS, lam: float = TAUBIN_LAMBDA,
                      mu: float = TAUBIN_MU):
    """``(pos [N, 3], steps)``: :func:`taubin_smoothed` for as many steps as
    each lowers the mesh's :func:`roughness` by at least ``min_drop`` of its
    value before the step (at most ``max_steps``); the step that falls short is
    not kept.

    A step hardly changes the roughness of a clean mesh, which comes from its
    curvature, but takes a large part of a scanner's noise out: so a clean mesh
    is returned as given (0 steps), a noisy one is smoothed until what is left
    is mostly shape, however fine the mesh and strong the noise (README, "On a
    finer mesh, and smoothed").

    Args:
        pos (numpy.ndarray): ``[N, 3]`` vertex positions.
        face (numpy.ndarray): ``[F, 3]`` triangles.
        min_drop (float): ``0 < min_drop < 1``. (default: :data:`AUTO_MIN_DROP`)
        max_steps (int): At most this many steps. (default: :data:`AUTO_MAX_STEPS`)
        lam, mu (float): As in :func:`taubin_smoothed`.
    """
    pos, steps, _, _ = _adaptive_smoothed(pos, face, min_drop, max_steps, lam, mu)
    return pos, steps


def _adaptive_smoothed(pos, face, min_drop=AUTO_MIN_DROP, max_steps=AUTO_MAX_STEPS,
                       lam=TAUBIN_LAMBDA, mu=TAUBIN_MU):
    """:func:`adaptive_smoothed` and the :func:`roughness` before the first and
    after the last step kept: ``(pos, steps, first, last)`` (``nan`` for a mesh
    without faces)."""
    max_steps = whole_steps(max_steps, "max_steps")
    if not 0 < min_drop < 1:
        raise ValueError(f"min_drop must lie in (0, 1), got {min_drop!r}")
    _check_steps(lam, mu)
    pos = np.array(pos, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64)
    if len(face) == 0:
        return pos, 0, float("nan"), float("nan")
    umbrella = _umbrella(face, len(pos))
    first = before = _roughness(pos, face, *umbrella)
    steps = 0
    while steps < max_steps and before > 0:
        trial = pos.copy()
        _taubin_step(trial, umbrella[0], umbrella[1], lam, mu)
        after = _roughness(trial, face, *umbrella)
        if not after <= (1.0 - min_drop) * before:
            break
        pos, before, steps = trial, after, steps + 1
    return pos, steps, first, before
