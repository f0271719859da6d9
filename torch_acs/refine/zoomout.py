r"""Spectral upsampling of a point-to-point map (ZoomOut, Melzi et al. 2019).

A vertex map from a shape :math:`S` to the reference :math:`R`
(``pred[i]`` = reference vertex matched to shape vertex ``i``) pulls a
function :math:`f` on :math:`R` back to :math:`f \circ T` on :math:`S`, i.e.
``f[pred]``.  Expressed in truncated Laplace–Beltrami eigenbases
(:math:`\Phi_S^\top M_S \Phi_S = I`), the pull-back of the first ``k``
reference eigenfunctions has the coefficients

.. math::  C = \Phi_S^\top M_S \, \Phi_R[\text{pred}] \in \mathbb{R}^{k \times k},

the mass-weighted least-squares solution of :math:`\Phi_S C \approx \Phi_R[\text{pred}]`.
Conversely, a functional map :math:`C` carries the spectral coordinates
:math:`\Phi_R[j]` of each reference vertex to :math:`C \Phi_R[j]^\top` in the
shape's basis; each shape vertex :math:`i` is matched to the reference vertex
whose carried coordinates are nearest its own row :math:`\Phi_S[i]`.
Alternating the two steps while growing ``k`` from ``k_start`` to ``k_end``
smooths a noisy map towards a (near) isometric one.
"""
from __future__ import annotations

from typing import NamedTuple, Optional, Union

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh
from scipy.spatial import cKDTree

from torch_acs.geometry.mesh import face_rows, vertex_masses
from torch_acs.utils.arrays import as_numpy


class SpectralBasis(NamedTuple):
    """First ``k`` Laplace–Beltrami eigenpairs of a mesh.

    Attributes:
        evals (numpy.ndarray): ``[k]`` ascending eigenvalues (the first is ~0).
        evecs (numpy.ndarray): ``[N, k]`` eigenfunctions, ``evecs.T @ diag(mass) @ evecs = I``.
        mass (numpy.ndarray): ``[N]`` lumped vertex areas.
    """
    evals: np.ndarray
    evecs: np.ndarray
    mass: np.ndarray


def cotangent_stiffness(pos: np.ndarray, face: np.ndarray) -> sp.csr_matrix:
    r"""Isotropic cotangent stiffness :math:`S_{ij} = \int \nabla\phi_i \cdot \nabla\phi_j`.

    Per triangle with area :math:`A` and edge vectors :math:`e_c` opposite to
    corner :math:`c`, :math:`\nabla\phi_c = n \times e_c / 2A`, hence the local
    entries :math:`e_a \cdot e_b / 4A` (off-diagonal: :math:`-\cot/2`).
    Symmetric positive semi-definite, rows sum to zero.
    """
    pos = as_numpy(pos, np.float64)
    face = face_rows(face)
    p = pos[face]
    e = np.stack([p[:, 2] - p[:, 1], p[:, 0] - p[:, 2], p[:, 1] - p[:, 0]], axis=1)
    area = 0.5 * np.linalg.norm(np.cross(e[:, 0], e[:, 1]), axis=1)
    area = np.maximum(area, 1e-12 * max(area.max(), 1e-300))
    local = np.einsum('fad,fbd->fab', e, e) / (4.0 * area)[:, None, None]
    rows = np.repeat(face, 3, axis=1).ravel()
    cols = np.tile(face, (1, 3)).ravel()
    n = len(pos)
    stiff = sp.coo_matrix((local.ravel(), (rows, cols)), shape=(n, n)).tocsr()
    return ((stiff + stiff.T) * 0.5).tocsr()


def laplacian_basis(pos, face, k: int, unit_area: bool = False) -> SpectralBasis:
    r"""First ``k`` eigenpairs of :math:`S \phi = \lambda M \phi` (cotangent
    stiffness, lumped mass), by shift-invert Lanczos around :math:`-10^{-8}`.

    Args:
        pos (Tensor or array): ``[N, 3]`` vertex positions.
        face (Tensor or array): ``[F, 3]`` or PyG's ``[3, F]`` triangles.
        k (int): Number of eigenpairs, ``k < N``.
        unit_area (bool): Scale the mesh to total area 1 first (eigenvalues
            times the area, eigenvectors divided by its square root), so
            that bases of differently scaled shapes are comparable, as
            :func:`functional_map` and :func:`point_map` need.
            (default: :obj:`False`)

    Returns:
        :class:`SpectralBasis`, eigenvectors M-orthonormal, eigenvalues ascending.
    """
    pos = as_numpy(pos, np.float64)
    face = face_rows(face)
    n = len(pos)
    if unit_area:
        area = vertex_masses(pos, face, n).sum()
        if not area > 0:
            raise ValueError('the mesh has no area to normalise')
        pos = pos / np.sqrt(area)
    if not 0 < k < n:
        raise ValueError(f'k must be in 1..{n - 1}, got {k}')
    stiff = cotangent_stiffness(pos, face)
    mass = vertex_masses(pos, face, n)
    if np.any(mass <= 0):
        raise ValueError('every vertex must belong to a face of positive area')
    v0 = np.ones(n) / np.sqrt(n)  # deterministic start
    evals, evecs = eigsh(stiff, k=k, M=sp.diags(mass).tocsc(), sigma=-1e-8, which='LM', v0=v0)
    order = np.argsort(evals)
    evals, evecs = evals[order], evecs[:, order]
    # re-orthonormalise in the mass inner product (eigsh's are already, to ~1e-12)
    gram = evecs.T @ (mass[:, None] * evecs)
    evecs = evecs @ np.linalg.inv(np.linalg.cholesky(gram)).T
    # a deterministic sign: largest-magnitude entry positive
    idx = np.abs(evecs).argmax(axis=0)
    evecs = evecs * np.sign(evecs[idx, np.arange(k)])
    return SpectralBasis(evals, evecs, mass)


BasisLike = Union[SpectralBasis, np.ndarray]


def _unpack(basis: BasisLike):
    if isinstance(basis, SpectralBasis):
        return np.asarray(basis.evecs, dtype=np.float64), np.asarray(basis.mass, np.float64)
    return np.asarray(basis, dtype=np.float64), None


def functional_map(pred, shape_basis: BasisLike, ref_basis: BasisLike,
                   k: Optional[int] = None) -> np.ndarray:
    r"""``[k, k]`` functional map :math:`C` with :math:`\Phi_S C \approx \Phi_R[\text{pred}]`.

    Mass-weighted least squares (:math:`C = \Phi_S^\top M_S \Phi_R[\text{pred}]`)
    when ``shape_basis`` is a :class:`SpectralBasis`; plain least squares
    (pseudo-inverse) when it is a bare ``[N, k]`` array.
    """
    phi_s, mass = _unpack(shape_basis)
    phi_r, _ = _unpack(ref_basis)
    k = min(phi_s.shape[1], phi_r.shape[1]) if k is None else k
    pulled = phi_r[np.asarray(pred, dtype=np.int64), :k]
    if mass is not None:
        return phi_s[:, :k].T @ (mass[:, None] * pulled)
    return np.linalg.lstsq(phi_s[:, :k], pulled, rcond=None)[0]


def point_map(C: np.ndarray, shape_basis: BasisLike, ref_basis: BasisLike) -> np.ndarray:
    r"""Vertex map induced by a functional map :math:`C` (reference → shape coefficients).

    A reference vertex :math:`j` has the spectral coordinates :math:`\Phi_R[j]`;
    carried to the shape they become :math:`C\,\Phi_R[j]^\top`.  Each shape
    vertex :math:`i` takes the reference vertex whose carried coordinates are
    nearest its own: ``pred[i] = argmin_j |Φ_S[i] - (Φ_R C^T)[j]|``
    (a :class:`scipy.spatial.cKDTree` over the ``N_R`` carried points).

    Comparing in the shape's embedding rather than pushing :math:`\Phi_S C`
    into the reference one matters when :math:`C` is not orthogonal (shapes
    only near-isometric): on FAUST it cuts the mean error several-fold.
    """
    k = C.shape[0]
    phi_s, _ = _unpack(shape_basis)
    phi_r, _ = _unpack(ref_basis)
    tree = cKDTree(phi_r[:, :C.shape[1]] @ C.T)
    _, pred = tree.query(phi_s[:, :k], k=1)
    return pred.astype(np.int64)


def zoomout(pred, shape_basis: BasisLike, ref_basis: BasisLike, k_start: int = 20,
            k_end: int = 80, step: int = 5, return_history: bool = False):
    r"""Refine a shape-to-reference vertex map by ZoomOut.

    For ``k = k_start, k_start + step, ..., k_end``: the ``k × k`` functional
    map of the current map (:func:`functional_map`), then the map it induces
    (:func:`point_map`, nearest neighbour in the ``k``-dimensional spectral
    embedding).

    Args:
        pred (array or LongTensor): ``[N_S]`` reference vertex per shape vertex.
        shape_basis (SpectralBasis or array): basis of the shape, ``≥ k_end`` columns.
        ref_basis (SpectralBasis or array): basis of the reference, ``≥ k_end`` columns
            (compute it once, e.g. with :func:`laplacian_basis`, and reuse it).
        k_start, k_end, step (int): spectral sizes visited (``k_end`` included).
        return_history (bool): also return the list of intermediate maps.

    Returns:
        ``[N_S]`` int64 refined map (and the history, if asked).
    """
    pred = as_numpy(pred, np.int64).ravel()
    phi_s, _ = _unpack(shape_basis)
    phi_r, _ = _unpack(ref_basis)
    if len(pred) != phi_s.shape[0]:
        raise ValueError(f'pred has {len(pred)} entries, the shape basis {phi_s.shape[0]} rows')
    if pred.size and (pred.min() < 0 or pred.max() >= phi_r.shape[0]):
        raise ValueError('pred indexes outside the reference basis')
    if not (1 <= k_start <= k_end and step >= 1):
        raise ValueError(f'need 1 <= k_start <= k_end and step >= 1, got '
                         f'{k_start}, {k_end}, {step}')
    if k_end > min(phi_s.shape[1], phi_r.shape[1]):
        raise ValueError(f'k_end={k_end} exceeds the bases ({phi_s.shape[1]}, {phi_r.shape[1]})')
    ks = list(range(k_start, k_end + 1, step))
    if ks[-1] != k_end:
        ks.append(k_end)
    history = []
    for k in ks:
        C = functional_map(pred, shape_basis, ref_basis, k)
        pred = point_map(C, shape_basis, ref_basis)
        if return_history:
            history.append(pred)
    return (pred, history) if return_history else pred
