r"""SHOT descriptors (Tombari, Salti, Di Stefano, "Unique Signatures of
Histograms for Local Surface Description", ECCV 2010) in plain numpy/scipy.

Shapes: ``pos [N, 3]`` float, ``normals [N, 3]`` (unit, or zero where
unknown), ``face [F, 3]`` int. Everything is vectorised over the flat list of
directed (point, neighbour) pairs within the support radius ``R``; a point is
never its own neighbour.

**Local reference frame** (:func:`shot_lrf`). For the neighbours ``q_j`` with
``d_j = |q_j - p| <= R``, the covariance
:math:`M = \sum_j (R - d_j)(q_j - p)(q_j - p)^\top / \sum_j (R - d_j)`;
its eigenvectors by decreasing eigenvalue give ``x`` (largest) and ``z``
(smallest). The sign of ``x`` (and of ``z``) is the one that most neighbour
vectors ``q_j - p`` project positively on: ``+`` when the positive
projections are at least as many as the negative ones. Projections with
``|.| <= VOTE_TOL * R`` (zero up to rounding) do not vote, so exactly
symmetric configurations do not depend on rounding. On a tie, ``z`` is turned
towards the point's own normal (``n . z >= 0``), and ``x`` towards the sum of
the projections (the neighbours' centroid); where that is zero too
(``|sum| <= VOTE_TOL * R``), ``x`` keeps the sign LAPACK gave: such
configurations, like repeated eigenvalues, have no unique frame. Then
``y = z x x``, a right-handed frame.

**Descriptor** (:func:`shot_descriptors`). The sphere of radius ``R`` in the
frame is split into 32 volumes: 8 azimuth sectors (sector ``k`` covers
azimuths ``[k, k + 1) * 45 deg`` from ``x`` towards ``y``), 2 elevation
halves (below / above the ``xy`` plane) and 2 radial shells (split at
``R / 2``). Each volume holds an 11-bin histogram of
:math:`\cos\theta_j = n_j \cdot z` over ``[-1, 1]`` (equal bins on the
cosine). Every neighbour's count is spread by quadrilinear interpolation: in
each of the four coordinates (cosine, azimuth, elevation angle, distance) it
goes to the two nearest bin centres with linear ("hat") weights; azimuth
wraps around, the other three are clamped (beyond the first or last centre
the whole count stays in the outermost bin), so every neighbour adds exactly
1 in total. Flat index of entry ``(sector a, half e, shell s, bin b)``:
``((a * 2 + e) * 2 + s) * 11 + b``; the 352 values are divided by their
Euclidean norm. The descriptor is invariant to rigid motions and vertex
order wherever the frame is unique (distinct eigenvalues, untied votes).

**Fallback.** A point with fewer than ``min_neighbors`` neighbours, or whose
neighbours all coincide with it (zero covariance), gets the zero descriptor
(no frame is defined there); nothing is ever NaN.
"""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
from scipy.spatial import cKDTree

from .mesh import cross3, face_areas, vertex_normals

__all__ = ["SHOT_DIM", "VOTE_TOL", "shot_neighbor_pairs", "shot_lrf", "shot_descriptors",
           "mesh_shot", "default_shot_radius"]

#: Azimuth sectors, elevation halves, radial shells, cosine bins.
NUM_AZIMUTH, NUM_ELEVATION, NUM_RADIAL, NUM_BINS = 8, 2, 2, 11
#: Length of a SHOT descriptor: 32 volumes x 11 bins.
SHOT_DIM = NUM_AZIMUTH * NUM_ELEVATION * NUM_RADIAL * NUM_BINS
#: Projections within ``VOTE_TOL * R`` of zero do not vote on an axis's sign.
VOTE_TOL = 1e-9
#: Default support radius as a fraction of ``sqrt(surface area)`` (about 6.7 cm
#: on a FAUST body of 1.77 m^2, some 160 neighbours per vertex).
DEFAULT_RELATIVE_RADIUS = 0.05


def default_shot_radius(pos: np.ndarray, face: np.ndarray,
                        relative: float = DEFAULT_RELATIVE_RADIUS) -> float:
    """``relative * sqrt(total surface area)`` of the mesh ``(pos [N, 3], face [F, 3])``."""
    return float(relative * np.sqrt(face_areas(pos, face).sum()))


def shot_neighbor_pairs(pos: np.ndarray, radius: float,
                        tree: Optional[cKDTree] = None) -> Tuple[np.ndarray, np.ndarray]:
    """All directed pairs ``(i, j)``, ``i != j``, with ``|pos[j] - pos[i]| <= radius``
    (``cKDTree``'s convention; a neighbour at exactly ``R`` has LRF weight 0).

    Returns ``i [P]`` (ascending), ``j [P]`` int64.
    """
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
    n = len(pos)
    if n < 2 or not radius > 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    tree = cKDTree(pos) if tree is None else tree
    pairs = tree.query_pairs(radius, output_type="ndarray")
    i = pairs.T.ravel()  # a's then b's
    j = pairs[:, ::-1].T.ravel()
    # a stable sort on 16-bit keys is a radix sort, several times faster
    order = np.argsort(i.astype(np.uint16) if n <= 1 << 16 else i, kind="stable")
    count = np.bincount(i, minlength=n)
    return np.repeat(np.arange(n, dtype=np.int64), count), j[order].astype(np.int64, copy=False)


#: Pairs processed at once (the per-pair temporaries then stay in cache).
_CHUNK = 1 << 14
_STRIDE_A = NUM_ELEVATION * NUM_RADIAL * NUM_BINS  # flat-index steps of sector, half, shell
_STRIDE_E = NUM_RADIAL * NUM_BINS
#: Index offsets of the (half, shell, cosine) corners: both halves and both shells
#: always take part (two bins each), the cosine's upper corner is ``lo + 1``.
_OFFSETS = (np.arange(2)[:, None, None] * _STRIDE_E + np.arange(2)[None, :, None] * NUM_BINS
            + np.arange(2)[None, None, :])[..., None]  # [2, 2, 2, 1]
assert NUM_AZIMUTH & (NUM_AZIMUTH - 1) == 0  # sector indices wrap with a bit mask


class _Pairs:
    """Neighbour pairs grouped by point, walked in blocks of about ``_CHUNK`` pairs."""

    def __init__(self, pos: np.ndarray, radius: float, tree: Optional[cKDTree]):
        self.n = len(pos)
        self.i, self.j = shot_neighbor_pairs(pos, radius, tree)
        self.count = np.bincount(self.i, minlength=self.n).astype(np.int64)
        self.ptr = np.zeros(self.n + 1, dtype=np.int64)
        np.cumsum(self.count, out=self.ptr[1:])
        cuts = np.searchsorted(self.ptr, np.arange(0, len(self.i), _CHUNK), side="right") - 1
        self.cuts = np.unique(np.concatenate([[0, self.n], cuts]))

    def blocks(self):
        for p0, p1 in zip(self.cuts[:-1], self.cuts[1:]):
            if p1 > p0:
                yield int(p0), int(p1)


def _block_frames(pos_t, normals_t, radius, pairs, p0, p1):
    """LRFs of points ``p0:p1`` from their pairs.

    Returns the pair vectors ``vx, vy, vz, d [P]``, the local point of each pair
    ``il [P]``, ``lrf [p1 - p0, 3, 3]`` (rows ``x, y, z``, zero where undefined) and
    ``valid [p1 - p0]``; ``pos_t``, ``normals_t`` (or ``None``) are ``[3, N]``."""
    m = p1 - p0
    cnt = pairs.count[p0:p1]
    jj = pairs.j[pairs.ptr[p0]:pairs.ptr[p1]]
    il = np.repeat(np.arange(m, dtype=np.int64), cnt)
    vx, vy, vz = (c[jj] - np.repeat(c[p0:p1], cnt) for c in pos_t)
    d = np.sqrt(vx * vx + vy * vy + vz * vz)
    w = radius - d
    wsum = np.bincount(il, weights=w, minlength=m)
    cov = np.empty((m, 3, 3))
    comp = (vx, vy, vz)
    for a in range(3):
        wa = w * comp[a]
        for b in range(a, 3):
            cab = np.bincount(il, weights=wa * comp[b], minlength=m)
            cov[:, a, b] = cab
            cov[:, b, a] = cab
    cov /= np.where(wsum > 0, wsum, 1.0)[:, None, None]
    valid = (cnt >= 1) & (cov[:, 0, 0] + cov[:, 1, 1] + cov[:, 2, 2] > 0)
    _, vec = np.linalg.eigh(cov)  # ascending eigenvalues, eigenvectors in columns
    tol = VOTE_TOL * radius
    axes = []
    for col in (2, 0):  # x: largest eigenvalue, z: smallest
        axis = vec[:, :, col]
        proj = (vx * np.repeat(axis[:, 0], cnt) + vy * np.repeat(axis[:, 1], cnt)
                + vz * np.repeat(axis[:, 2], cnt))
        vote = np.bincount(il, weights=(proj > tol).astype(np.float64) - (proj < -tol),
                           minlength=m)
        if col == 0 and normals_t is not None:  # a tied z turns towards the normal
            tie = (normals_t[0, p0:p1] * axis[:, 0] + normals_t[1, p0:p1] * axis[:, 1]
                   + normals_t[2, p0:p1] * axis[:, 2])
        else:  # a tied x towards the neighbours' mean: sign of the sum of projections
            tie = np.bincount(il, weights=proj, minlength=m)
            tie[np.abs(tie) <= tol] = 0.0
        vote = np.where(vote == 0, np.where(tie < 0, -1.0, 1.0), vote)
        axes.append(axis * np.where(vote < 0, -1.0, 1.0)[:, None])
    x, z = axes
    lrf = np.stack([x, cross3(z, x), z], axis=1)
    lrf[~valid] = 0.0
    return vx, vy, vz, d, il, lrf, valid


def shot_lrf(pos: np.ndarray, radius: float, normals: Optional[np.ndarray] = None,
             tree: Optional[cKDTree] = None):
    """The SHOT local reference frame of every point (see the module docstring).

    Args:
        pos: ``[N, 3]``.
        radius: Support radius ``R`` (absolute).
        normals: ``[N, 3]``, only to orient ``z`` where its vote ties (optional;
            without, a tied ``z`` keeps LAPACK's sign).
        tree: A ``cKDTree`` of ``pos`` to reuse (optional).

    Returns:
        ``lrf [N, 3, 3]`` float64 with rows ``x, y, z`` (zero where undefined),
        ``count [N]`` int64 neighbours, ``valid [N]`` bool (a frame exists).
    """
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
    normals_t = None if normals is None else \
        np.ascontiguousarray(np.asarray(normals, dtype=np.float64).reshape(-1, 3).T)
    pairs = _Pairs(pos, radius, tree)
    pos_t = np.ascontiguousarray(pos.T)
    lrf = np.zeros((pairs.n, 3, 3))
    valid = np.zeros(pairs.n, dtype=bool)
    for p0, p1 in pairs.blocks():
        lrf[p0:p1], valid[p0:p1] = _block_frames(pos_t, normals_t, radius, pairs, p0, p1)[5:]
    return lrf, pairs.count, valid


def _block_histograms(normals_t, radius, jj, vecs, il, cnt, lrf):
    """Un-normalised descriptors ``[M, 352]`` of ``M`` points with frames ``lrf [M, 3, 3]``
    from their pairs (neighbour ``jj [P]``, local point ``il [P]``, ``cnt [M]`` pairs per
    point, ``vecs``)."""
    m = len(lrf)
    vx, vy, vz, dist = vecs
    f = np.repeat(lrf.reshape(m, 9).T, cnt, axis=1)  # [9, P]: each pair's point's frame
    lx = vx * f[0] + vy * f[1] + vz * f[2]
    ly = vx * f[3] + vy * f[4] + vz * f[5]
    lz = vx * f[6] + vy * f[7] + vz * f[8]
    cos = normals_t[0][jj] * f[6] + normals_t[1][jj] * f[7] + normals_t[2][jj] * f[8]

    # azimuth: sector k covers [k, k + 1) * 2 pi / 8 (mod 2 pi); wraps around
    u = np.arctan2(ly, lx) * (NUM_AZIMUTH / (2 * np.pi)) - 0.5
    a_lo = np.floor(u)
    a_w = u - a_lo
    a_lo = a_lo.astype(np.int64) & (NUM_AZIMUTH - 1)
    a_hi = (a_lo + 1) & (NUM_AZIMUTH - 1)
    # elevation angle in [-pi/2, pi/2]: half centres at -pi/4, pi/4, clamped beyond
    e_w = np.clip(np.arctan2(lz, np.sqrt(lx * lx + ly * ly)) * (2 / np.pi) + 0.5, 0.0, 1.0)
    # distance: shell centres at R/4 and 3R/4, clamped beyond
    r_w = np.clip(dist * (NUM_RADIAL / radius) - 0.5, 0.0, 1.0)
    # cosine: 11 equal bins over [-1, 1], centres at -1 + (2k + 1) / 11, clamped beyond
    u = np.clip((cos + 1.0) * (NUM_BINS / 2.0) - 0.5, 0.0, NUM_BINS - 1.0)
    b_lo = np.minimum(np.floor(u), NUM_BINS - 2.0)
    b_w = u - b_lo

    # the 16 corners of each pair's cell as [2 (sector), 2 (half), 2 (shell), 2 (cos), P]
    # arrays: one bincount over all of them is several times faster than 16 calls
    base = il * SHOT_DIM + b_lo.astype(np.int64)
    a_idx = np.stack([base + a_lo * _STRIDE_A, base + a_hi * _STRIDE_A])
    idx = a_idx[:, None, None, None] + _OFFSETS[None]
    ab = np.stack([1.0 - a_w, a_w])[:, None] * np.stack([1.0 - b_w, b_w])[None]  # [2, 2, P]
    er = np.stack([1.0 - e_w, e_w])[:, None] * np.stack([1.0 - r_w, r_w])[None]  # [2, 2, P]
    wt = ab[:, None, None, :] * er[None, :, :, None]
    hist = np.bincount(idx.ravel(), weights=wt.ravel(), minlength=m * SHOT_DIM)
    return hist.reshape(m, SHOT_DIM)


def shot_descriptors(pos: np.ndarray, normals: np.ndarray, radius: float,
                     min_neighbors: int = 5, tree: Optional[cKDTree] = None,
                     return_lrf: bool = False):
    """SHOT descriptor of every point (see the module docstring).

    Args:
        pos: ``[N, 3]`` float.
        normals: ``[N, 3]`` unit normals (zero rows count as ``cos = 0``).
        radius: Support radius ``R``, absolute (same units as ``pos``).
        min_neighbors: Points with fewer neighbours (at least 1 is always
            needed) get the zero descriptor.
        tree: A ``cKDTree`` of ``pos`` to reuse (optional).
        return_lrf: Also return ``(lrf [N, 3, 3], count [N], valid [N])`` as
            :func:`shot_lrf` gives them, ``valid`` then meaning "has a non-zero
            descriptor".

    Returns:
        ``desc [N, 352]`` float64, rows of unit Euclidean norm or zero.
    """
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if normals.shape != pos.shape:
        raise ValueError(f"normals must be {pos.shape} like pos (got {normals.shape})")
    if not np.isfinite(radius) or radius <= 0:
        raise ValueError(f"radius must be a positive number (got {radius})")
    pairs = _Pairs(pos, radius, tree)
    n = pairs.n
    pos_t = np.ascontiguousarray(pos.T)
    normals_t = np.ascontiguousarray(normals.T)
    desc = np.zeros((n, SHOT_DIM))
    lrf = np.zeros((n, 3, 3))
    valid = np.zeros(n, dtype=bool)
    for p0, p1 in pairs.blocks():
        vx, vy, vz, d, il, frames, ok = _block_frames(pos_t, normals_t, radius, pairs, p0, p1)
        lrf[p0:p1], valid[p0:p1] = frames, ok
        jj = pairs.j[pairs.ptr[p0]:pairs.ptr[p1]]
        desc[p0:p1] = _block_histograms(normals_t, radius, jj, (vx, vy, vz, d), il,
                                        pairs.count[p0:p1], frames)
    valid &= pairs.count >= max(int(min_neighbors), 1)
    desc[~valid] = 0.0
    norm = np.sqrt(np.einsum("nk,nk->n", desc, desc))
    desc /= np.where(norm > 0, norm, 1.0)[:, None]
    if return_lrf:
        return desc, (lrf, pairs.count, valid)
    return desc


def mesh_shot(pos: np.ndarray, face: np.ndarray, radius: Optional[float] = None,
              relative: bool = True, min_neighbors: int = 5) -> np.ndarray:
    """SHOT of every vertex of a triangle mesh, ``[N, 352]`` float64.

    Normals are area-weighted vertex normals. ``radius`` is a fraction of
    ``sqrt(surface area)`` when ``relative`` (default
    :data:`DEFAULT_RELATIVE_RADIUS`), else absolute.
    """
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    if radius is None:
        radius, relative = DEFAULT_RELATIVE_RADIUS, True
    r = default_shot_radius(pos, face, radius) if relative else float(radius)
    return shot_descriptors(pos, vertex_normals(pos, face), r, min_neighbors=min_neighbors)
