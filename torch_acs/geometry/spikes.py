"""Spikes: single vertices that stand out of the surface (a scanner's outliers kept in the mesh)."""
from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np

from .mesh import mesh_edges, vertex_adjacency

#: A vertex is a spike when its distance from the centre of its neighbours exceeds
#: this many times their spread about that centre (:func:`spike_scores`) and
#: :data:`SPIKE_HEIGHT` median edge lengths of the mesh. A vertex of a regular
#: valence-6 ring lifted by two edge lengths scores 2, by four 4. On
#: clean bodies the scores reach 1.0-1.2 on FAUST's registrations, 1.3-3.1 on
#: their remeshes to 3000 vertices and 2.1 on SCAPE's poses: the highest are
#: valence-3 finger and toe tips, a narrow ring with the tip one edge beyond it,
#: which the height bound keeps.
SPIKE_SCORE = 1.5
#: The other bound of a spike: its distance from its neighbours' centre over the
#: median edge length of the mesh. On clean bodies: up to 1.3 (finger tips) on
#: FAUST's registrations and their remeshes to 1000 and 3000 vertices and on
#: FAUST_r; on SCAPE's 70 poses above it at one vertex of mesh065 (a finger tip
#: drawn out to 1.65 edges, 1.8 without its suspect neighbour) and one of mesh042
#: (3.7 edges off its four neighbours; 0.2 in the other poses: a defect).
SPIKE_HEIGHT = 1.75


def _edges(face: np.ndarray, num_nodes: int) -> np.ndarray:
    """:func:`~torch_acs.geometry.mesh.mesh_edges` without the self-edges of faces
    that repeat a vertex; also their count of faces."""
    edges, _, count = mesh_edges(face, num_nodes)
    proper = edges[:, 0] != edges[:, 1]
    return edges[proper], count[proper]


def ring_offsets(pos: np.ndarray, face: np.ndarray, ignore: Optional[np.ndarray] = None):
    """``(offset [N], spread [N])``: for every vertex ``v`` with neighbours ``j``
    (the vertices it shares an edge with), ``|p_v - c_v|`` with ``c_v`` the mean
    of the ``p_j``, and the root-mean-square distance of the ``p_j`` from ``c_v``;
    both 0 for vertices in no face.

    ``ignore [N]`` (bool): vertices left out of every ring they are in (of a
    ring that would keep fewer than 3 neighbours, none).
    """
    pos = np.asarray(pos, dtype=np.float64)
    return _Rings(pos, _edges(face, len(pos))[0]).offsets(ignore)


class _Rings:
    """The vertex rings of ``pos [N, 3]`` on the edges ``[E, 2]`` (of
    :func:`_edges`): the edge differences and the whole rings' sums are computed
    once, for :meth:`offsets` with any ``ignore``."""

    def __init__(self, pos: np.ndarray, edges: np.ndarray):
        self.n, self.edges = len(pos), edges
        self.d = pos[edges[:, 1]] - pos[edges[:, 0]]  # differences, exact far from the origin too
        self.length2 = (self.d * self.d).sum(axis=1)
        self.whole = self._sums(np.ones(self.n))

    def _sums(self, weight_of_other: np.ndarray):
        """Per vertex: neighbour count, sum of (p_j - p_v), sum of |p_j - p_v|^2."""
        e, d, n = self.edges, self.d, self.n
        w0, w1 = weight_of_other[e[:, 1]], weight_of_other[e[:, 0]]
        count = np.bincount(e[:, 0], w0, n) + np.bincount(e[:, 1], w1, n)
        to = np.stack([np.bincount(e[:, 0], w0 * d[:, k], n)
                       - np.bincount(e[:, 1], w1 * d[:, k], n) for k in range(3)], axis=1)
        sq = (np.bincount(e[:, 0], w0 * self.length2, n)
              + np.bincount(e[:, 1], w1 * self.length2, n))
        return count, to, sq

    def offsets(self, ignore: Optional[np.ndarray] = None):
        """:func:`ring_offsets`' ``(offset [N], spread [N])``."""
        count, to_centre, sum_length2 = self.whole
        if ignore is not None:
            kept = self._sums((~np.asarray(ignore, dtype=bool)).astype(float))
            use = kept[0] >= 3
            count = np.where(use, kept[0], count)
            to_centre = np.where(use[:, None], kept[1], to_centre)
            sum_length2 = np.where(use, kept[2], sum_length2)
        offset, spread = np.zeros(self.n), np.zeros(self.n)
        has = count > 0
        to_centre = to_centre[has] / count[has, None]
        mean_length2 = sum_length2[has] / count[has]
        offset2 = (to_centre * to_centre).sum(axis=1)
        spread2 = mean_length2 - offset2  # |p_j - c|^2 averaged = |p_j - p|^2 averaged - |c - p|^2
        offset[has] = np.sqrt(offset2)
        spread[has] = np.sqrt(np.maximum(spread2, 0.0)) * (spread2 > 1e-12 * mean_length2)
        return offset, spread


def spike_scores(pos: np.ndarray, face: np.ndarray,
                 ignore: Optional[np.ndarray] = None) -> np.ndarray:
    """``[N]``: for every vertex, its distance from the centre of its neighbours
    over their spread about that centre (:func:`ring_offsets`, whose ``ignore``
    this passes on).

    On a smooth surface sampled finely the score is about ``kappa s / 2`` (the
    umbrella vector of the curvature ``kappa`` over the spread ``s``), well below
    1; a vertex lifted by ``h`` off its neighbours scores about ``h / s``. The
    score is unchanged by rotations, translations and scaling of the mesh.
    Vertices in no face, and vertices whose neighbours all coincide, score 0.
    """
    offset, spread = ring_offsets(pos, face, ignore)
    scores = np.zeros(len(offset))
    ok = spread > 0
    scores[ok] = offset[ok] / spread[ok]
    return scores


class Despiked(NamedTuple):
    """What :func:`despiked` returns.

    Attributes:
        pos (numpy.ndarray): ``[N, 3]`` positions, the spikes moved.
        moved (numpy.ndarray): ``[M]`` sorted indices of the vertices moved.
    """
    pos: np.ndarray
    moved: np.ndarray


def despiked(pos: np.ndarray, face: np.ndarray, max_score: float = SPIKE_SCORE,
             min_height: float = SPIKE_HEIGHT, passes: int = 3) -> Despiked:
    """The mesh with every spike (:func:`spike_scores` above ``max_score`` and the
    distance from its neighbours' centre above ``min_height`` times the median
    edge length of the mesh) moved
    to the mean of its neighbours that are not spikes. A spike whose neighbours
    are all spikes goes to the mean of those already moved, once some are (a
    cluster is filled in from its edge); one that never gets such a neighbour
    stays where it is and is not in ``moved``. Only interior vertices are
    candidates: a vertex on a boundary edge (one face) has its neighbours on
    one side, and a thin triangle jutting out of a rim would fold flat.

    Neighbouring spikes raise each other's centre and spread: a vertex counts as
    a spike where it passes both bounds either with its whole ring or with the
    ring left without the suspects, the vertices scoring over half of
    ``max_score`` (:func:`ring_offsets` with ``ignore``). The scores are computed
    again after each move, ``passes`` times at most; a vertex found once is not
    tested again, and the rings without suspects leave it out. The
    triangulation is unchanged.
    """
    if not max_score > 0:
        raise ValueError(f"max_score must be positive, got {max_score!r}")
    pos = np.array(pos, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    edges, count = _edges(face, len(pos))
    if not len(edges):
        return Despiked(pos, np.zeros(0, dtype=np.int64))
    ring = vertex_adjacency(edges, len(pos))
    height = min_height * np.median(np.linalg.norm(pos[edges[:, 1]] - pos[edges[:, 0]], axis=1))
    rim = np.zeros(len(pos), dtype=bool)
    rim[edges[count == 1].ravel()] = True
    spike = np.zeros(len(pos), dtype=bool)
    moved = spike
    for _ in range(passes):
        new = np.zeros(len(pos), dtype=bool)
        suspect, rings = None, _Rings(pos, edges)
        for _ in range(2):  # the whole rings, then the rings without the suspects
            offset, spread = rings.offsets(suspect)
            passing = (spread > 0) & (offset > np.maximum(max_score * spread, height))
            new |= passing
            suspect = spike | (offset > max_score / 2 * spread)
        new &= ~spike & ~rim
        if not new.any():
            break
        spike |= new
        placed = ~spike
        todo = spike.copy()
        while todo.any():  # from the clean vertices inwards
            weight = placed.astype(np.float64)
            count_placed = ring @ weight
            ready = todo & (count_placed > 0)
            if not ready.any():
                break
            pos[ready] = (ring @ (pos * weight[:, None]))[ready] / count_placed[ready, None]
            placed |= ready
            todo &= ~ready
        moved = spike & placed
    return Despiked(pos, np.flatnonzero(moved))
