r"""Product manifold filter (Vestner et al., CVPR 2017): one-to-one map refinement.

A map :math:`\pi` from a shape :math:`S` to the reference :math:`R` is a set of
matched pairs :math:`(x_l, \pi(x_l))` in the product :math:`S \times R`.  The
filter scores every candidate pair :math:`(i, j)` by a kernel density estimate
of those matches,

.. math::  W_{ij} = \sum_l m_l \, k^S(i, x_l) \, k^R(j, \pi(x_l)),
           \qquad W = K^S M_S \, \Pi \, K^{R\top},

(:math:`m_l` the vertex areas of :math:`S`, :math:`\Pi_{l, \pi(l)} = 1`), and
takes the *bijection* maximising :math:`\sum_i W_{i \pi(i)}` (a linear
assignment).  Repeating with a shrinking kernel moves from a wide,
outlier-rejecting density to a sharp one.  Two kernels are provided:

* :func:`product_manifold_filter` — the original Gaussian kernels of geodesic
  distance, :math:`k_\sigma(x, y) = \exp(-d(x, y)^2 / 2\sigma^2)`, cut at
  :math:`3\sigma`, so :math:`K^S`, :math:`K^R` and :math:`W` are sparse and every
  nonzero of :math:`W` is a candidate.  Needs the all-pairs geodesic distances
  of both meshes (:math:`N^2` memory) and can place vertices exactly.
* :func:`spectral_product_manifold_filter` — heat kernels
  :math:`k_t(x, y) = \sum_n e^{-t \lambda_n} \phi_n(x) \phi_n(y)` in truncated
  Laplace–Beltrami bases, where :math:`W = \Phi_S e^{-t\Lambda_S} C e^{-t\Lambda_R}
  \Phi_R^\top` needs only the ``k × k`` functional map
  :math:`C = \Phi_S^\top M_S \Phi_R[\pi]`.  No geodesics, memory
  :math:`O(N \cdot \text{candidates})`; but a truncated basis cannot express a
  kernel narrower than its shortest wavelength, so it repairs gross errors
  rather than placing vertices exactly.

The assignment is SciPy's minimum-weight full bipartite matching on the sparse
candidate graph.  Unlike a nearest-neighbour read-out of a functional map
(ZoomOut), the result is one-to-one, which is what lets it keep and add exact
hits.
"""
from __future__ import annotations

from typing import List, Optional, Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import min_weight_full_bipartite_matching

from torch_acs.refine.zoomout import SpectralBasis, functional_map
from torch_acs.utils.arrays import as_numpy


# --------------------------------------------------------------------------- assignment
def _match(cost: sp.csr_matrix) -> Optional[np.ndarray]:
    """Row -> column of a minimum-cost matching covering every row, or None."""
    try:
        rows, cols = min_weight_full_bipartite_matching(cost)
    except ValueError:  # Hall's condition fails inside the candidate graph
        return None
    pred = np.empty(cost.shape[0], dtype=np.int64)
    pred[rows] = cols
    return pred


def _costs(rows: np.ndarray, cols: np.ndarray, score: np.ndarray, shape) -> sp.csr_matrix:
    """Scores as positive costs ``row max - score + tiny`` (a stored zero would
    read as "no edge")."""
    row_max = np.full(shape[0], -np.inf)
    np.maximum.at(row_max, rows, score)
    return sp.csr_matrix((row_max[rows] - score + 1e-9, (rows, cols)), shape=shape)


def _sparse_top(score: sp.csr_matrix, candidates: int) -> sp.csr_matrix:
    """Cost graph of the ``candidates`` largest stored entries of each row."""
    score = score.tocsr()
    score.sum_duplicates()
    counts = np.diff(score.indptr)
    rows = np.repeat(np.arange(score.shape[0]), counts)
    order = np.lexsort((-score.data, rows))  # by row, then score descending
    rank = np.arange(len(order)) - np.repeat(score.indptr[:-1], counts)
    keep = order[rank < candidates]
    return _costs(rows[keep], score.indices[keep], score.data[keep], score.shape)


def _dense_top(left: np.ndarray, right_t: np.ndarray, candidates: int,
               block: int) -> sp.csr_matrix:
    """Cost graph of the ``candidates`` largest entries of each row of
    ``left @ right_t``, formed ``block`` rows at a time."""
    n_s, n_r = left.shape[0], right_t.shape[1]
    c = min(candidates, n_r)
    cols = np.empty((n_s, c), dtype=np.int64)
    vals = np.empty((n_s, c), dtype=np.float64)
    for start in range(0, n_s, block):
        score = left[start:start + block] @ right_t
        top = (np.argpartition(-score, c - 1, axis=1)[:, :c] if c < n_r
               else np.broadcast_to(np.arange(n_r), score.shape))
        cols[start:start + block] = top
        vals[start:start + block] = np.take_along_axis(score, top, axis=1)
    return _costs(np.repeat(np.arange(n_s), c), cols.ravel(), vals.ravel(), (n_s, n_r))


def _check_map(pred, n_s: int, n_r: int) -> np.ndarray:
    pred = as_numpy(pred, np.int64).ravel()
    if len(pred) != n_s:
        raise ValueError(f'pred has {len(pred)} entries for a shape of {n_s} vertices')
    if pred.size and (pred.min() < 0 or pred.max() >= n_r):
        raise ValueError(f'pred indexes outside the reference (0..{n_r - 1})')
    if n_s > n_r:
        raise ValueError(f'a one-to-one map needs N_S <= N_R, got {n_s} > {n_r}; '
                         f'refine the map in the other direction')
    return pred


# --------------------------------------------------------------------------- geodesic PMF
def nearest_spacing(distances: np.ndarray, block: int = 1024) -> float:
    """Median over vertices of the distance to the nearest other vertex
    (about the mean edge length of a regular mesh)."""
    n = distances.shape[0]
    nearest = np.full(n, np.inf)
    for start in range(0, n, block):
        d = np.array(distances[start:start + block], dtype=np.float64)
        d[~(d > 0)] = np.inf
        nearest[start:start + block] = d.min(axis=1)
    finite = nearest[np.isfinite(nearest)]
    if finite.size == 0:
        raise ValueError('no two distinct vertices at a positive distance')
    return float(np.median(finite))


def gaussian_kernel(distances: np.ndarray, sigma: float, cutoff: float = 3.0,
                    block: int = 1024) -> sp.csr_matrix:
    r"""Sparse :math:`\exp(-d^2 / 2\sigma^2)` of a dense ``[N, M]`` distance
    matrix, zero where :math:`d \ge` ``cutoff`` :math:`\sigma`."""
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValueError(f'sigma must be positive and finite, got {sigma}')
    pieces = []
    for start in range(0, distances.shape[0], block):
        d = np.asarray(distances[start:start + block], dtype=np.float64)
        r, c = np.nonzero(d < cutoff * sigma)
        pieces.append((r + start, c, np.exp(-0.5 * (d[r, c] / sigma) ** 2)))
    rows, cols, vals = (np.concatenate(x) for x in zip(*pieces))
    return sp.csr_matrix((vals, (rows, cols)), shape=distances.shape)


def product_manifold_filter(pred, shape_distances: np.ndarray, ref_distances: np.ndarray,
                            shape_mass: Optional[np.ndarray] = None,
                            sigmas: Optional[Sequence[float]] = None, candidates: int = 128,
                            block: int = 1024, return_history: bool = False,
                            ref_kernels: Optional[Sequence[sp.spmatrix]] = None):
    r"""Refine a shape-to-reference vertex map with the product manifold
    filter, Gaussian kernels of geodesic distance.

    Args:
        pred (array or LongTensor): ``[N_S]`` reference vertex per shape vertex
            (need not be one-to-one).
        shape_distances (numpy.ndarray): ``[N_S, N_S]`` geodesic distances on
            the shape (e.g. :func:`~torch_acs.metrics.heat_geodesic_matrix`).
        ref_distances (numpy.ndarray): ``[N_R, N_R]`` on the reference, same units.
        shape_mass (numpy.ndarray, optional): ``[N_S]`` vertex areas of the shape
            (:func:`~torch_acs.geometry.mesh.vertex_masses`); uniform if omitted.
        sigmas (sequence of float, optional): kernel widths, one filter step
            each, wide to narrow, in the distances' units (default: 3, 2 and 1
            times the reference's median nearest-vertex spacing,
            :func:`nearest_spacing`).
        candidates (int, optional): largest scores kept per shape vertex for the
            assignment. (default: :obj:`128`)
        block (int, optional): rows processed at once. (default: :obj:`1024`)
        return_history (bool, optional): also return the map after every step.
        ref_kernels (sequence of sparse matrices, optional): the reference's
            kernels ``gaussian_kernel(ref_distances, sigma)``, one per width of
            ``sigmas`` (which must then be given), computed once and reused when
            many shapes are matched to one reference. (default: built here)

    Returns:
        ``[N_S]`` int64 map (and the list of maps after each step).  Every step
        that finds a full assignment makes it one-to-one; a step whose sparse
        candidate graph admits none (a kernel too narrow for a poor map) keeps
        the previous map — check ``len(np.unique(out))`` if it matters.

    Raises:
        ValueError: mismatched sizes, indices out of range, ``N_S > N_R``,
            non-positive widths, ``ref_kernels`` without ``sigmas`` or not
            one ``[N_R, N_R]`` kernel per width.
    """
    n_s, n_r = shape_distances.shape[0], ref_distances.shape[0]
    if shape_distances.shape != (n_s, n_s) or ref_distances.shape != (n_r, n_r):
        raise ValueError(f'distances must be square, got {list(shape_distances.shape)} and '
                         f'{list(ref_distances.shape)}')
    pred = _check_map(pred, n_s, n_r)
    if candidates < 1 or block < 1:
        raise ValueError(f'candidates and block must be >= 1, got {candidates}, {block}')
    mass = np.ones(n_s) if shape_mass is None else np.asarray(shape_mass, np.float64).ravel()
    if mass.shape != (n_s,) or np.any(~np.isfinite(mass)) or np.any(mass < 0):
        raise ValueError(f'shape_mass must be [{n_s}] finite and non-negative')
    if ref_kernels is not None and sigmas is None:
        raise ValueError('ref_kernels needs the sigmas they were built with')
    if sigmas is None:
        h = nearest_spacing(ref_distances, block)
        sigmas = (3.0 * h, 2.0 * h, 1.0 * h)
    sigmas = np.asarray(sigmas, dtype=np.float64).ravel()
    if np.any(~np.isfinite(sigmas)) or np.any(sigmas <= 0):
        raise ValueError(f'sigmas must be positive and finite, got {sigmas.tolist()}')
    if ref_kernels is not None:
        ref_kernels = list(ref_kernels)
        if len(ref_kernels) != len(sigmas) or any(
                getattr(k, 'shape', None) != (n_r, n_r) for k in ref_kernels):
            raise ValueError(f'ref_kernels must hold one [{n_r}, {n_r}] sparse kernel per '
                             f'sigma ({len(sigmas)}), got {len(ref_kernels)}')
        ref_kernels = [sp.csr_matrix(k) for k in ref_kernels]  # once, not per step

    history: List[np.ndarray] = []
    for step, sigma in enumerate(sigmas):
        if n_s == 0:
            break
        k_s = gaussian_kernel(shape_distances, sigma, block=block)
        k_r = (gaussian_kernel(ref_distances, sigma, block=block) if ref_kernels is None
               else ref_kernels[step])
        score = (k_s @ sp.diags(mass)) @ k_r[pred]  # K_R symmetric: (Pi K_R^T) = K_R[pred]
        refined = _match(_sparse_top(score, candidates))
        pred = pred if refined is None else refined
        if return_history:
            history.append(pred)
    return (pred, history) if return_history else pred


# --------------------------------------------------------------------------- spectral PMF
def default_times(ref_evals: np.ndarray, num_steps: int = 5, coarse: float = 8.0,
                  fine: float = 0.5) -> np.ndarray:
    r"""Diffusion times from wide to narrow, as multiples of :math:`1/\lambda_{k}`.

    At :math:`t = \tau / \lambda_k` the highest basis frequency keeps the weight
    :math:`e^{-\tau}`: ``coarse`` = 8 keeps roughly the first eighth of the
    spectrum (a smooth kernel), ``fine`` = 0.5 nearly all of it.
    """
    lam = float(np.max(ref_evals))
    if not lam > 0:
        raise ValueError('the reference basis needs a positive largest eigenvalue')
    return np.geomspace(coarse, fine, num_steps) / lam


def spectral_product_manifold_filter(pred, shape_basis: SpectralBasis,
                                     ref_basis: SpectralBasis,
                                     times: Optional[Sequence[float]] = None,
                                     candidates: int = 32, block: int = 1024,
                                     return_history: bool = False):
    r"""Refine a shape-to-reference vertex map with the product manifold
    filter, heat kernels in truncated Laplace–Beltrami bases.

    Args:
        pred (array or LongTensor): ``[N_S]`` reference vertex per shape vertex.
        shape_basis (SpectralBasis): eigenpairs and masses of the shape.
        ref_basis (SpectralBasis): of the reference (computed once with
            :func:`~torch_acs.refine.zoomout.laplacian_basis`); the first
            ``min(k_S, k_R)`` pairs are used.
        times (sequence of float, optional): diffusion times, wide to narrow
            (default: :func:`default_times`).
        candidates (int, optional): reference vertices kept per shape vertex
            (doubled automatically until a full assignment exists).
            (default: :obj:`32`)
        block (int, optional): rows of the score formed at once. (default: :obj:`1024`)
        return_history (bool, optional): also return the map after every step.

    Returns:
        ``[N_S]`` int64 one-to-one map (and the history).
    """
    if not isinstance(shape_basis, SpectralBasis) or not isinstance(ref_basis, SpectralBasis):
        raise TypeError('spectral_product_manifold_filter needs SpectralBasis objects '
                        '(eigenvalues, eigenvectors, masses), e.g. from laplacian_basis')
    phi_s = np.asarray(shape_basis.evecs, np.float64)
    phi_r = np.asarray(ref_basis.evecs, np.float64)
    n_s, n_r = phi_s.shape[0], phi_r.shape[0]
    k = min(phi_s.shape[1], phi_r.shape[1])
    pred = _check_map(pred, n_s, n_r)
    if candidates < 1 or block < 1:
        raise ValueError(f'candidates and block must be >= 1, got {candidates}, {block}')
    times = default_times(ref_basis.evals[:k]) if times is None else \
        np.asarray(times, np.float64).ravel()
    if np.any(~np.isfinite(times)) or np.any(times < 0):
        raise ValueError(f'times must be finite and non-negative, got {times.tolist()}')
    lam_s = np.clip(np.asarray(shape_basis.evals[:k], np.float64), 0.0, None)
    lam_r = np.clip(np.asarray(ref_basis.evals[:k], np.float64), 0.0, None)
    right_t = np.ascontiguousarray(phi_r[:, :k].T)

    history: List[np.ndarray] = []
    for t in times:
        if n_s == 0:
            break
        C = functional_map(pred, shape_basis, ref_basis, k)
        left = phi_s[:, :k] @ (np.exp(-t * lam_s)[:, None] * C * np.exp(-t * lam_r)[None, :])
        c = candidates
        while (refined := _match(_dense_top(left, right_t, c, block))) is None:
            c = 2 * c  # the complete graph (c >= N_R) always has a full matching
        pred = refined
        if return_history:
            history.append(pred)
    return (pred, history) if return_history else pred
