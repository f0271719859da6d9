r"""Intrinsic, discretisation-robust per-vertex descriptors (numpy/scipy).

Shapes: ``pos [N, 3]`` float, ``face [F, 3]`` int.

Everything is computed on the mesh scaled to unit area, so descriptors do not
depend on the size of the shape; and from the cotangent Laplacian with lumped
mass, a consistent discretisation of the Laplace–Beltrami operator, so they
converge to the same values on any fine enough triangulation of one surface
(unlike the degree-normalised operator of :mod:`torch_acs.geometry.albo`).

* :func:`laplacian_eigenpairs`: ``S phi = lambda M phi`` with ``phi^T M phi = 1``;
  :func:`component_eigenpairs`: the same for every connected component of a
  mesh on its own;
* :func:`heat_kernel_signature` (Sun, Ovsjanikov, Guibas 2009):
  :math:`\mathrm{HKS}(x, t) = \sum_k e^{-\lambda_k t} \phi_k(x)^2`, at fixed
  times in unit-area units, optionally divided by the heat trace
  :math:`\sum_k e^{-\lambda_k t}` (then its area-weighted mean is 1 at every
  ``t``);
* :func:`wave_kernel_signature` (Aubry, Schlickewei, Cremers 2011), at fixed
  log-energies in unit-area units;
* :func:`normalized_xyz`: coordinates centred at the area-weighted centroid
  and divided by :math:`\sqrt{\text{area}}`.
"""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from .mesh import face_areas, vertex_masses

__all__ = ["cotangent_laplacian", "laplacian_eigenpairs", "component_eigenpairs",
           "vertex_components", "heat_kernel_signature",
           "wave_kernel_signature", "normalized_xyz", "surface_area", "default_hks_times",
           "default_wks_energies"]


def surface_area(pos: np.ndarray, face: np.ndarray) -> float:
    """Total area of ``(pos [N, 3], face [F, 3])``."""
    return float(face_areas(np.asarray(pos, np.float64), np.asarray(face, np.int64)).sum())


def cotangent_laplacian(pos: np.ndarray, face: np.ndarray):
    r"""``(S, M)``: the cotangent stiffness ``S [N, N]`` (positive semi-definite,
    :math:`S_{ij} = -\tfrac12(\cot\alpha_{ij} + \cot\beta_{ij})`, rows sum to 0)
    and the lumped mass ``M = diag(a) [N, N]``, :math:`a_i = \sum_{f \ni i} A_f / 3`,
    both scipy CSR."""
    pos = np.asarray(pos, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64)
    n = len(pos)
    rows, cols, vals = [], [], []
    for c in range(3):
        i, j, k = face[:, c], face[:, (c + 1) % 3], face[:, (c + 2) % 3]
        u, v = pos[j] - pos[i], pos[k] - pos[i]
        cross = np.linalg.norm(np.cross(u, v), axis=1)
        cot = np.einsum("ij,ij->i", u, v) / np.maximum(cross, 1e-300)
        # The angle at corner i is opposite edge (j, k).
        rows += [j, k]
        cols += [k, j]
        vals += [-0.5 * cot, -0.5 * cot]
    rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    off = sp.coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr()
    diag = -np.asarray(off.sum(axis=1)).ravel()
    S = (off + sp.diags(diag)).tocsr()
    M = sp.diags(vertex_masses(pos, face, n)).tocsr()
    return S, M


def laplacian_eigenpairs(pos: np.ndarray, face: np.ndarray, k: int = 64,
                         normalize_area: bool = True) -> Tuple[np.ndarray, np.ndarray]:
    """The ``k`` smallest eigenpairs of ``S phi = lambda M phi`` (:func:`cotangent_laplacian`),
    by scipy ``eigsh`` in shift-invert mode around a small negative shift.

    With ``normalize_area`` the mesh is first scaled to unit area (eigenvalues
    then do not depend on its size). Returns ``(evals [k] ascending, evecs [N, k])``,
    ``evecs^T M evecs = I`` (``M`` of the scaled mesh), the first eigenvalue ~0.

    If eigenvalue ``k`` is degenerate (exact symmetries: spheres, tori of
    revolution), the truncated signatures depend on which members of its
    eigenspace the solver returns; pick ``k`` at the end of a cluster there.
    Scanned or registered bodies have no such symmetry.
    """
    pos = np.asarray(pos, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64)
    if normalize_area:
        pos = pos / np.sqrt(surface_area(pos, face))
    n = len(pos)
    k = int(k)
    if not 1 <= k < n - 1:
        raise ValueError(f"k must be in [1, N - 2] (got k={k}, N={n})")
    S, M = cotangent_laplacian(pos, face)
    # A shift below 0 keeps S - sigma M positive definite (S is singular).
    scale = float(S.diagonal().mean() / max(M.diagonal().mean(), 1e-300))
    sigma = -1e-6 * scale
    v0 = np.random.default_rng(0).standard_normal(n)
    # Lanczos can miss members of a (near-)degenerate cluster at the far end of
    # the window it computes (seen on spheres), so ask for a margin of extra
    # eigenpairs and keep the k smallest.
    k_eff = min(k + max(8, k // 4), n - 2)
    evals, evecs = spla.eigsh(S, k=k_eff, M=M, sigma=sigma, which="LM", v0=v0, tol=1e-10,
                              ncv=min(n - 1, max(2 * k_eff + 1, 20)))
    order = np.argsort(evals)[:k]
    evals, evecs = evals[order], evecs[:, order]
    evals = np.maximum(evals, 0.0)
    return evals, evecs


#: Components with at most this many vertices get all their eigenpairs from a
#: dense solver (:func:`component_eigenpairs`).
DENSE_EIGEN_LIMIT = 200


def vertex_components(face: np.ndarray, num_nodes: int) -> Tuple[int, np.ndarray]:
    """``(count, label [N])``: connected components of the vertices, two vertices
    being connected when they share a face (the blocks into which the cotangent
    Laplacian decouples; vertices in no face are components of their own)."""
    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    rows = np.concatenate([face[:, 0], face[:, 1]])
    cols = np.concatenate([face[:, 1], face[:, 2]])
    graph = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(num_nodes, num_nodes))
    return connected_components(graph, directed=False)


#: A vertex whose lumped mass is at most this fraction of the mean is massless
#: (in faces of zero area only) for :func:`component_eigenpairs`.
MASSLESS = 1e-12


def component_eigenpairs(pos: np.ndarray, face: np.ndarray, k: int = 64):
    """Per connected component (:func:`vertex_components`), its own ``k``
    smallest eigenpairs of ``S phi = lambda M phi`` (all of them for a component
    of at most ``k`` vertices), on the mesh scaled to unit total area (every
    component by the same factor, so that parts of one body keep their relative
    size).  Yields ``(vertices [n_c], evals [k_c], evecs [n_c, k_c])`` per
    component, ``evecs`` M-orthonormal on the component.

    A mesh in several pieces (a scan with floating debris) has the union of its
    pieces' spectra; solved at once, the pieces would share the ``k``
    eigenpairs and any signature normalised over them (the heat trace), so a
    speck of debris would change every vertex's descriptor.  Components of at
    most :data:`DENSE_EIGEN_LIMIT` vertices are solved densely.  Every vertex
    must be in a face (an isolated vertex has no mass): ``ValueError``
    otherwise.
    """
    pos = np.asarray(pos, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    n = len(pos)
    used = np.zeros(n, dtype=bool)
    used[face.ravel()] = True
    if not used.all():
        missing = np.flatnonzero(~used)
        raise ValueError(f"{len(missing)} of the {n} vertices are in no face (e.g. vertex "
                         f"{int(missing[0])}): the Laplacian has no mass there and spectral "
                         f"descriptors are undefined; remove such vertices first")
    mass = vertex_masses(pos, face, n)
    massless = mass <= MASSLESS * mass.mean()
    if massless.any():
        missing = np.flatnonzero(massless)
        raise ValueError(f"{len(missing)} of the {n} vertices are only in faces of zero area "
                         f"(e.g. vertex {int(missing[0])}): the Laplacian has no mass there "
                         f"and spectral descriptors are undefined; drop degenerate faces and "
                         f"the vertices they leave in no face first "
                         f"(torch_acs.geometry.clean_mesh)")
    pos = pos / np.sqrt(surface_area(pos, face))
    count, label = vertex_components(face, n)
    by_label = np.argsort(label, kind="stable")
    starts = np.searchsorted(label[by_label], np.arange(count + 1))
    face_label = label[face[:, 0]]
    face_order = np.argsort(face_label, kind="stable")
    face_starts = np.searchsorted(face_label[face_order], np.arange(count + 1))
    local = np.empty(n, dtype=np.int64)
    for c in range(count):
        verts = by_label[starts[c]:starts[c + 1]]
        local[verts] = np.arange(len(verts))
        f = local[face[face_order[face_starts[c]:face_starts[c + 1]]]]
        p = pos[verts]
        if len(verts) <= max(DENSE_EIGEN_LIMIT, k + 2):
            S, M = cotangent_laplacian(p, f)
            evals, evecs = scipy.linalg.eigh(S.toarray(), M.toarray())
            keep = min(k, len(verts))
            evals, evecs = np.maximum(evals[:keep], 0.0), evecs[:, :keep]
        else:
            evals, evecs = laplacian_eigenpairs(p, f, k=k, normalize_area=False)
        yield verts, evals, evecs


def default_hks_times(num: int = 16, t_min: float = 1e-3, t_max: float = 1e-1) -> np.ndarray:
    """Log-spaced diffusion times for a unit-area shape, ``[num]``.

    For a unit-area human body, ``t = 1e-3`` is a heat radius of about
    ``sqrt(4t) ~ 0.06 sqrt(area)`` (a few edge lengths at 4-5k vertices; the
    first ~100 eigenpairs resolve it), and ``t = 0.1`` about the size of a limb.
    """
    return np.geomspace(t_min, t_max, int(num))


def heat_kernel_signature(evals: np.ndarray, evecs: np.ndarray,
                          times: Optional[np.ndarray] = None,
                          normalize: bool = True) -> np.ndarray:
    """HKS ``[N, T]`` from eigenpairs (``evals [k]``, ``evecs [N, k]``, M-orthonormal) at
    ``times [T]`` (default :func:`default_hks_times`); with ``normalize`` each
    column is divided by the heat trace ``sum_k exp(-lambda_k t)``."""
    times = default_hks_times() if times is None else np.asarray(times, dtype=np.float64)
    decay = np.exp(-np.outer(evals, times))  # [k, T]
    hks = (evecs ** 2) @ decay
    if normalize:
        hks = hks / decay.sum(axis=0, keepdims=True)
    return hks


def default_wks_energies(num: int = 16, e_min: float = np.log(40.0),
                         e_max: float = np.log(1500.0)) -> np.ndarray:
    """Log-eigenvalue centres for a unit-area shape, ``[num]`` (``lambda`` from 40 to
    1500 spans the ~5th to ~120th eigenvalue of a unit-area human body)."""
    return np.linspace(e_min, e_max, int(num))


def wave_kernel_signature(evals: np.ndarray, evecs: np.ndarray,
                          energies: Optional[np.ndarray] = None,
                          sigma: Optional[float] = None) -> np.ndarray:
    r"""WKS ``[N, E]``: :math:`\sum_k \phi_k(x)^2 g_e(\lambda_k) / \sum_k g_e(\lambda_k)`,
    :math:`g_e(\lambda) = \exp(-(e - \log\lambda)^2 / 2\sigma^2)`, over the
    non-zero eigenvalues, at log-energies ``energies [E]`` (default
    :func:`default_wks_energies`); ``sigma`` defaults to 7 times their spacing."""
    energies = default_wks_energies() if energies is None else np.asarray(energies, np.float64)
    if sigma is None:
        spacing = (energies[-1] - energies[0]) / max(len(energies) - 1, 1)
        sigma = 7.0 * spacing if spacing > 0 else 1.0
    keep = evals > 1e-8 * max(float(evals.max()), 1e-300)
    log_l = np.log(evals[keep])
    g = np.exp(-((energies[None, :] - log_l[:, None]) ** 2) / (2.0 * sigma ** 2))  # [k, E]
    return (evecs[:, keep] ** 2) @ g / np.maximum(g.sum(axis=0, keepdims=True), 1e-300)


def normalized_xyz(pos: np.ndarray, face: np.ndarray) -> np.ndarray:
    """``(pos - c) / sqrt(area)`` ``[N, 3]``, ``c`` the area-weighted centroid
    (of the surface, so it does not depend on the vertex density)."""
    pos = np.asarray(pos, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64)
    area = face_areas(pos, face)
    total = float(area.sum())
    centroid = (area[:, None] * pos[face].mean(axis=1)).sum(axis=0) / total
    return (pos - centroid) / np.sqrt(total)
