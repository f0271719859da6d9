r"""Maps to a bilaterally symmetric reference: finding and undoing mirrored parts.

A body is nearly symmetric under the reflection :math:`\sigma` that swaps its
left and right sides, and the Laplace–Beltrami eigenfunctions that ZoomOut
works in cannot tell the two sides apart.  A map that sends the left leg to
the right one is then as smooth, part by part, as the right map, and ZoomOut
keeps it.  Two quantities that need no ground truth tell such maps apart:

* *orientation*: :math:`\sigma` reverses orientation, so where a map is
  mirrored the images of the mesh's triangles turn the wrong way round on the
  reference (their normal points against the reference's surface normal);
  :func:`orientation_reversed` marks those vertices;
* *smoothness*: where a map swaps parts it tears at their seams (the left leg
  mapped right, the hips it joins mapped right way round); the Dirichlet
  energy of the map, :func:`map_dirichlet_energy`, the mean squared length on
  the reference of the images of the mesh's edges, rises with every tear.

:func:`symmetric_zoomout` uses both: it refines the map by ZoomOut, sends the
vertices of reversed orientation through :math:`\sigma` and refines again,
and keeps a candidate only if its Dirichlet energy is lower.  The reference's
self-map :math:`\sigma` comes from :func:`reflective_symmetry`.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from torch_acs.geometry.canonical import signed_volume
from torch_acs.geometry.mesh import (face_normals, face_rows, mesh_edges, vertex_masses,
                                     vertex_normals)
from torch_acs.refine.zoomout import BasisLike, laplacian_basis, zoomout
from torch_acs.utils.arrays import as_numpy

__all__ = ['reflective_symmetry', 'orientation_reversed', 'reversed_fraction',
           'map_dirichlet_energy', 'symmetric_zoomout', 'consistently_oriented']


def _mesh(pos, face) -> Tuple[np.ndarray, np.ndarray]:
    pos = as_numpy(pos, np.float64)
    face = face_rows(face)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f'pos must be [N, 3], got shape {list(pos.shape)}')
    if len(face) == 0:
        raise ValueError('the mesh has no faces')
    if face.min() < 0 or face.max() >= len(pos):
        raise ValueError('face indexes outside pos')
    return pos, face


def consistently_oriented(face, num_nodes: Optional[int] = None) -> bool:
    """Whether every interior edge of the triangulation ``face`` is traversed
    in opposite directions by its two triangles (a consistent winding, which
    the orientation tests below need)."""
    face = face_rows(face)
    directed = np.concatenate([face[:, [0, 1]], face[:, [1, 2]], face[:, [2, 0]]])
    n = int(face.max()) + 1 if num_nodes is None else int(num_nodes)
    code = directed[:, 0] * n + directed[:, 1]
    # a consistent winding uses each directed edge at most once
    return len(np.unique(code)) == len(code)


def _outward_sign(pos: np.ndarray, face: np.ndarray) -> float:
    """+1 if the faces wind with outward normals (positive signed volume), else -1."""
    return 1.0 if signed_volume(pos, face) >= 0 else -1.0


def _vertex_normals(pos: np.ndarray, face: np.ndarray) -> np.ndarray:
    """Unit outward vertex normals ``[N, 3]`` (area-weighted)."""
    return vertex_normals(pos, face) * _outward_sign(pos, face)


def _reference_normals(ref_pos, ref_face):
    ref_pos, ref_face = _mesh(ref_pos, ref_face)
    return ref_pos, _vertex_normals(ref_pos, ref_face)


def _face_orientation(pos, face, ref_pos, ref_normals, pred) -> np.ndarray:
    r"""``[F]`` signed area of each triangle's image on the reference, measured
    along the reference's outward normal there (negative: turned round)."""
    image = face_normals(ref_pos[pred], face, normalize=False) * _outward_sign(pos, face)
    normal = ref_normals[pred[face]].sum(axis=1)
    return np.einsum('ij,ij->i', image, normal)


def _signed_faces(pos, face, ref_pos, ref_face, pred, ref_normals=None):
    """Checked ``(pos, face)`` and the ``[F]`` signed image areas of ``pred``."""
    pos, face = _mesh(pos, face)
    pred = as_numpy(pred, np.int64).ravel()
    if ref_normals is None:
        ref_pos, ref_normals = _reference_normals(ref_pos, ref_face)
    else:
        ref_pos = as_numpy(ref_pos, np.float64)
    _check_map(pred, len(pos), len(ref_pos))
    return pos, face, _face_orientation(pos, face, ref_pos, ref_normals, pred)


def _ring_sum(face: np.ndarray, num_nodes: int, values: np.ndarray, rings: int) -> np.ndarray:
    """Per vertex, the sum of the face ``values`` over its incident faces, then
    summed over the ``rings``-ring neighbourhood (closed 1-ring, ``rings`` times)."""
    per_vertex = np.zeros(num_nodes)
    for corner in range(3):
        np.add.at(per_vertex, face[:, corner], values)
    if rings > 0:
        edges = mesh_edges(face, num_nodes)[0]
        adj = sp.coo_matrix((np.ones(2 * len(edges)),
                             (np.concatenate([edges[:, 0], edges[:, 1]]),
                              np.concatenate([edges[:, 1], edges[:, 0]]))),
                            shape=(num_nodes, num_nodes)).tocsr()
        adj = adj + sp.identity(num_nodes, format='csr')
        for _ in range(rings):
            per_vertex = adj @ per_vertex
    return per_vertex


def orientation_reversed(pos, face, ref_pos, ref_face, pred, rings: int = 3,
                         _ref_normals=None) -> np.ndarray:
    r"""Bool ``[N]``: the vertices of the mesh ``(pos, face)`` around which the map
    ``pred`` (``[N]`` reference vertex indices) reverses orientation.

    Each triangle's image :math:`(r_{\pi(a)}, r_{\pi(b)}, r_{\pi(c)})` has a
    signed area along the reference's outward normal at its corners; a vertex is
    reversed when these signed areas, summed over the triangles within
    ``rings + 1`` edges of it, are negative (single triangles are too noisy:
    a map is many-to-one at the reference's resolution).  Triangles across a
    tear have large images of either sign, so near a seam the test is noisy.
    Both meshes must be consistently wound; the winding's sense (outward or
    inward) is found from the signed volume, so either is accepted.
    """
    pos, face, signed = _signed_faces(pos, face, ref_pos, ref_face, pred, _ref_normals)
    return _ring_sum(face, len(pos), signed, rings) < 0


def reversed_fraction(pos, face, ref_pos, ref_face, pred, _ref_normals=None) -> float:
    """The fraction of the image area (signed areas as in :func:`orientation_reversed`,
    triangle by triangle) that is turned round: about 0 for a correct map, about 1
    for one mirrored as a whole."""
    _, _, signed = _signed_faces(pos, face, ref_pos, ref_face, pred, _ref_normals)
    total = np.abs(signed).sum()
    return float(np.abs(signed[signed < 0]).sum() / total) if total > 0 else 0.0


def map_dirichlet_energy(pos, face, ref_pos, pred) -> float:
    r"""Dirichlet energy of the map ``pred`` as a function into the reference's
    space, per edge: :math:`\sum_{(i,j) \in E} \lVert r_{\pi(i)} - r_{\pi(j)} \rVert^2
    / \sum_{(i,j) \in E} \lVert p_i - p_j \rVert^2`.

    It compares candidate maps *of one mesh* (lower: smoother, fewer tears);
    a map that swaps parts tears along their seams and scores higher.
    """
    pos, face = _mesh(pos, face)
    ref_pos = as_numpy(ref_pos, np.float64)
    pred = as_numpy(pred, np.int64).ravel()
    _check_map(pred, len(pos), len(ref_pos))
    edges = mesh_edges(face, len(pos))[0]
    length = ((pos[edges[:, 0]] - pos[edges[:, 1]]) ** 2).sum()
    if not length > 0:
        raise ValueError('the mesh has no edge of positive length')
    image = ((ref_pos[pred[edges[:, 0]]] - ref_pos[pred[edges[:, 1]]]) ** 2).sum()
    return float(image / length)


def _check_map(pred: np.ndarray, n: int, n_ref: int) -> None:
    if len(pred) != n:
        raise ValueError(f'the map has {len(pred)} entries for {n} vertices')
    if n and (pred.min() < 0 or pred.max() >= n_ref):
        raise ValueError(f"the map points outside the reference's {n_ref} vertices")


def reflective_symmetry(pos, face, axis=None, k: int = 80,
                        return_info: bool = False):
    r"""The left–right self-map :math:`\sigma` of a nearly symmetric mesh: ``[N]``
    int64, ``sigma[i]`` the vertex mirroring vertex ``i``.

    The mesh is reflected across the plane through its area centroid normal to
    ``axis`` (``0``, ``1``, ``2`` for a coordinate axis or a 3-vector; default:
    of the three principal axes of the area-weighted vertex spread, the one
    whose reflection lands nearest the surface), each reflected vertex is matched
    to the nearest vertex, and that self-map is made smooth and intrinsic by
    ZoomOut in the mesh's own unit-area basis (``k`` = 10 → ``k``), which
    removes the error of a pose that is not exactly symmetric.

    With ``return_info``, also a dict: ``axis`` (the plane's unit normal),
    ``reflection_distance`` (median distance from a reflected vertex to the
    nearest vertex, over the square root of the area) and ``involution``
    (fraction of vertices with ``sigma[sigma[i]] == i``).
    """
    pos, face = _mesh(pos, face)
    mass = vertex_masses(pos, face, len(pos))
    area = mass.sum()
    if not area > 0:
        raise ValueError('the mesh has no area')
    centre = (mass[:, None] * pos).sum(0) / area
    if axis is None:
        spread = ((pos - centre) * mass[:, None]).T @ (pos - centre)
        candidates = list(np.linalg.eigh(spread)[1].T)
    elif np.ndim(axis) == 0:
        if int(axis) not in (0, 1, 2):
            raise ValueError(f'axis must be 0, 1, 2 or a 3-vector, got {axis!r}')
        candidates = [np.eye(3)[int(axis)]]
    else:
        candidates = [np.asarray(axis, dtype=np.float64).reshape(3)]
    tree = cKDTree(pos)
    best = None
    for normal in candidates:
        norm = np.linalg.norm(normal)
        if not norm > 0:
            raise ValueError('axis must be a non-zero vector')
        normal = normal / norm
        reflected = pos - 2.0 * ((pos - centre) @ normal)[:, None] * normal
        dist, match = tree.query(reflected)
        score = float(np.median(dist))
        if best is None or score < best[0]:
            best = (score, normal, match)
    score, normal, sigma = best
    basis = laplacian_basis(pos, face, min(k, len(pos) - 1), unit_area=True)
    sigma = zoomout(sigma, basis, basis, min(10, basis.evecs.shape[1]), basis.evecs.shape[1], 5)
    if not return_info:
        return sigma
    info = {'axis': normal.tolist(), 'reflection_distance': float(score / np.sqrt(area)),
            'involution': float(np.mean(sigma[sigma] == np.arange(len(pos))))}
    return sigma, info


def symmetric_zoomout(pred, pos, face, ref_pos, ref_face, symmetry,
                      shape_basis: Optional[BasisLike] = None,
                      ref_basis: Optional[BasisLike] = None, k_start: int = 20,
                      k_end: int = 80, step: int = 5, rounds: int = 3, rings: int = 3,
                      return_info: bool = False):
    r"""ZoomOut that undoes mirrored parts of the map (see the module docstring).

    1. ``best`` = ZoomOut of ``pred``. If most of its image area is reversed
       (:func:`reversed_fraction` > 0.5: the whole map is a mirror image, which
       tears nothing and so has no higher energy), ``best`` = ZoomOut of
       ``symmetry[best]``.
    2. Up to ``rounds`` times: the vertices around which ``best`` reverses
       orientation (:func:`orientation_reversed`) are sent through the
       reference's symmetry (``pred[i] -> symmetry[pred[i]]``), the result is
       refined by ZoomOut, and it replaces ``best`` if its Dirichlet energy
       (:func:`map_dirichlet_energy`) is lower; otherwise, or when no vertex is
       reversed, stop.
    3. Should ``best`` still be reversed over most of its image area, it is
       mirrored and refined once more as in step 1.

    Args:
        pred (array): ``[N]`` reference vertex per mesh vertex (the network's map).
        pos, face: the mesh (``[N, 3]``; ``[F, 3]`` or ``[3, F]``), consistently wound.
        ref_pos, ref_face: the reference, consistently wound.
        symmetry (array): ``[N_R]`` the reference's left–right self-map
            (:func:`reflective_symmetry`).
        shape_basis, ref_basis (SpectralBasis, optional): unit-area bases with
            at least ``k_end`` columns (computed when not given).
        k_start, k_end, step (int): ZoomOut's spectral sizes.
        rounds (int): most orientation repairs tried.
        rings (int): neighbourhood of :func:`orientation_reversed`.
        return_info (bool): also return a dict with the energies and
            reversed fractions of the candidates tried and which was kept.

    Returns:
        ``[N]`` int64 map (and the dict, if asked).  Meshes whose winding is not
        consistent get plain ZoomOut (``info['fallback']`` says so).
    """
    pos, face = _mesh(pos, face)
    ref_pos, ref_face = _mesh(ref_pos, ref_face)
    pred = as_numpy(pred, np.int64).ravel()
    symmetry = as_numpy(symmetry, np.int64).ravel()
    _check_map(pred, len(pos), len(ref_pos))
    if len(symmetry) != len(ref_pos) or symmetry.min() < 0 or symmetry.max() >= len(ref_pos):
        raise ValueError(f'symmetry must map the {len(ref_pos)} reference vertices to '
                         f'themselves')
    if shape_basis is None:
        shape_basis = laplacian_basis(pos, face, k_end, unit_area=True)
    if ref_basis is None:
        ref_basis = laplacian_basis(ref_pos, ref_face, k_end, unit_area=True)

    def refine(p):
        return zoomout(p, shape_basis, ref_basis, k_start, k_end, step)

    best = refine(pred)
    info: Dict[str, object] = {'fallback': None, 'kept': 'zoomout', 'tried': []}
    if not (consistently_oriented(face, len(pos)) and consistently_oriented(ref_face,
                                                                           len(ref_pos))):
        info['fallback'] = 'inconsistent winding: plain ZoomOut'
        return (best, info) if return_info else best
    ref_normals = _vertex_normals(ref_pos, ref_face)

    def reversed_area(p):
        return reversed_fraction(pos, face, ref_pos, ref_face, p, _ref_normals=ref_normals)

    def unmirror(p, fraction, label):
        if fraction <= 0.5:
            return p
        info['kept'] = f"{info['kept']}, {label}"
        return refine(symmetry[p])

    info['zoomout_reversed_fraction'] = reversed_area(best)
    best = unmirror(best, info['zoomout_reversed_fraction'], 'mirrored as a whole')
    first = '' if info['kept'] == 'zoomout' else 'mirrored as a whole, '
    energy = map_dirichlet_energy(pos, face, ref_pos, best)
    tried: List[Dict[str, float]] = [{'candidate': info['kept'], 'energy': energy}]
    for r in range(rounds):
        flip = orientation_reversed(pos, face, ref_pos, ref_face, best, rings,
                                    _ref_normals=ref_normals)
        if not flip.any():
            break
        repaired = best.copy()
        repaired[flip] = symmetry[repaired[flip]]
        candidate = refine(repaired)
        cand_energy = map_dirichlet_energy(pos, face, ref_pos, candidate)
        tried.append({'candidate': f'repair {r + 1}', 'flipped': float(flip.mean()),
                      'energy': cand_energy})
        if not cand_energy < energy:
            break
        best, energy = candidate, cand_energy
        info['kept'] = f'{first}repair {r + 1}'
    best = unmirror(best, reversed_area(best), 'then mirrored as a whole')
    info['reversed_fraction'] = reversed_area(best)
    info['tried'] = tried
    return (best, info) if return_info else best
