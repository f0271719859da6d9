"""Principal curvature directions from the normal-cycle curvature tensor.

Cohen-Steiner & Morvan, "Restricted Delaunay triangulations and normal
cycle", SoCG 2003: each interior edge ``e`` contributes
``T_e = beta_e * (|e| / mean_edge_length) * e_hat e_hat^T``; a vertex takes the
mean of its incident edges' tensors, then ``smoothing`` passes of uniform
averaging over its closed 1-ring.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .mesh import (cross3, directed_pattern, mesh_edges, nonzero3, norm3, pattern_csr,
                   signed_dihedral_angles, sym3_eigh_lower, vertex_normals, SYM3_LOWER)
from .validation import check_mesh, clean_mesh, log_ramp, normalize_scale, positions_roundoff

DIRECTIONS = ("robust", "released", "tangent")


class PrincipalDirections(NamedTuple):
    u_max: np.ndarray  # [N, 3] direction of the larger signed curvature
    u_min: np.ndarray  # [N, 3] direction of the smaller signed curvature
    k_max: np.ndarray  # [N] curvature along u_max (tensor-scale units)
    k_min: np.ndarray  # [N]


def curvature_tensors(pos: np.ndarray, face: np.ndarray, smoothing: int = 10,
                      validate: bool = True, topology=None, pattern=None) -> np.ndarray:
    """Smoothed normal-cycle tensors per vertex, ``[N, 3, 3]``.

    With ``validate=True`` the mesh first goes through
    :func:`torch_acs.geometry.validation.check_mesh` and
    :func:`~torch_acs.geometry.validation.clean_mesh` (zero-area and repeated
    faces dropped, orientation made coherent). ``topology`` optionally passes
    ``mesh_edges(face)`` precomputed, ``pattern`` its
    :func:`~torch_acs.geometry.mesh.directed_pattern`. Vertices without
    interior edges (isolated ones, or those only on boundary / non-manifold
    edges) start from a zero tensor.
    """
    pos, face, lower = _validated_tensor_lower(pos, face, smoothing, validate, topology, pattern)
    return lower[:, [0, 1, 3, 1, 2, 4, 3, 4, 5]].reshape(len(pos), 3, 3)


def _validated_tensor_lower(pos, face, smoothing, validate, topology, pattern):
    """``(pos, face, lower)``: the mesh as used (checked, rescaled and cleaned
    when ``validate``) and its tensors' lower triangles ``[N, 6]``."""
    if validate:
        roundoff = positions_roundoff(pos)
        pos, face = check_mesh(pos, face)
        pos = normalize_scale(pos)
        clean = clean_mesh(pos, face, roundoff=roundoff)
        face, topology, pattern = clean.face, clean.topology, None
    return pos, face, _tensor_lower(pos, face, smoothing, topology, pattern)


def _tensor_lower(pos, face, smoothing, topology, pattern) -> np.ndarray:
    """:func:`curvature_tensors` (validated input) as lower triangles ``[N, 6]``, in the
    order of :data:`SYM3_LOWER`."""
    num_nodes = len(pos)
    edges, face_edge, count = mesh_edges(face, num_nodes) if topology is None else topology
    beta = signed_dihedral_angles(pos, face, edges, face_edge, count)
    vec = pos[edges[:, 1]] - pos[edges[:, 0]]
    length = norm3(vec)
    mean_length = length.mean() if len(length) else 1.0
    mean_length = mean_length if mean_length > 0 else 1.0
    interior = count == 2
    e_hat = vec[interior] / np.where(length > 0, length, 1.0)[interior, None]
    coef = (beta * length / mean_length)[interior]
    # T_e = coef e_hat e_hat^T: its lower triangle (xx, yx, yy, zx, zy, zz), each
    # entry (i, j) computed as (coef e_i) e_j.
    ce = coef[:, None] * e_hat
    lower = [ce[:, i] * e_hat[:, j] for i, j in SYM3_LOWER]

    # One bincount over both end points (end 0 first, then end 1) adds in the
    # same order as two np.add.at passes would, only faster.
    ends = np.concatenate([edges[interior, 0], edges[interior, 1]])
    tensor = np.stack([np.bincount(ends, weights=np.concatenate([t, t]), minlength=num_nodes)
                       for t in lower], axis=1).astype(np.float64, copy=False)
    incident = np.bincount(ends, minlength=num_nodes).astype(np.float64)
    tensor /= np.maximum(incident, 1)[:, None]

    if smoothing > 0 and num_nodes > 0:
        # Uniform averaging over the closed 1-ring: (A + I) with rows scaled to sum 1.
        index = (directed_pattern(edges, num_nodes) if pattern is None else pattern)[0]
        degree = np.bincount(index[1], minlength=num_nodes)
        ring = pattern_csr(index, num_nodes, np.repeat(1.0 / degree, degree))
        for _ in range(smoothing):
            tensor = ring @ tensor
    return tensor


def _quadratic_form(lower: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``u^T T u`` per row, ``T`` symmetric given by its lower triangle ``[N, 6]``."""
    u0, u1, u2 = u[:, 0], u[:, 1], u[:, 2]
    return (lower[:, 0] * u0 * u0 + lower[:, 2] * u1 * u1 + lower[:, 5] * u2 * u2
            + 2.0 * (lower[:, 1] * u1 * u0 + lower[:, 3] * u2 * u0 + lower[:, 4] * u2 * u1))


def principal_directions(pos: np.ndarray, face: np.ndarray, smoothing: int = 10,
                         directions: str = "robust", validate: bool = True,
                         topology=None, pattern=None) -> PrincipalDirections:
    """Principal directions per vertex.

    ``directions='robust'`` and ``'released'`` take ``u_min`` as the
    eigenvector of the tensor's eigenvalue of largest magnitude (the tensor's
    strong axis runs along the edges that bend, i.e. along the direction of
    least curvature). ``'robust'``: ``u_max = n_v x u_min`` with the vertex
    normal ``n_v``; the curvature along each direction is a Rayleigh quotient
    of the tensor, and the two are swapped where the signed curvatures are in
    the other order. ``'released'``: the eigenvector of the middle eigenvalue
    is ``u_max``, as in the ACSCNN release (ill-defined where one principal
    curvature vanishes).

    ``directions='tangent'``: the tensor is first restricted to the tangent
    plane of ``n_v`` (a 2 x 2 eigenproblem in it), so ``u_min`` is its strong
    tangent axis; the rest as ``'robust'``. The 3-D rules go wrong where the
    smoothed tensor's strong axis leans towards the normal (the surface bends
    strongly within the smoothing radius: fingertips, the poles of a coarse
    ellipsoid): ``u_min`` is then nearly the normal, ``u_max = n_v x u_min`` is
    decided by what little of ``u_min`` lies in the tangent plane, yet the two
    Rayleigh quotients differ, so :func:`direction_confidence` trusts them.
    Measured: on a 16 x 32 ellipsoid of revolution the 3-D rules' ALBO changes
    by up to 0.35 when the mesh is scaled by 1e-3 and 0.36-0.38 when it is rotated
    (the tangent rule: 1e-15 to 4e-15); on the FAUST registration ``tr_reg_000`` 322 of
    6890 vertices have the robust rule's ``u_min`` within 60 degrees of the normal, and
    ``u_max`` of the two rules differs by a median 0.11 degrees, 4.3 at the 90th
    percentile and more than 10 degrees at 364 vertices. ``'robust'`` stays
    the default because every shipped weight and published number was made
    with it (the shipped FAUST model given tangent-rule operators at test time:
    mean error 0.0139 -> 0.0143 on six FAUST_r test shapes).

    Where the directions are undefined (flat or umbilic points, see
    :func:`direction_confidence`) they are still returned, but they are
    decided by round-off; :func:`torch_acs.geometry.albo_operators` makes
    such vertices isotropic. ``validate``, ``topology`` and ``pattern`` are as
    in :func:`curvature_tensors`.
    """
    if directions not in DIRECTIONS:
        raise ValueError(f"directions must be one of {DIRECTIONS}, got {directions!r}")
    pos, face, lower = _validated_tensor_lower(pos, face, smoothing, validate, topology, pattern)
    if directions == "tangent":
        u_max, u_min = _tangent_directions(lower, vertex_normals(pos, face, weighting="uniform"))
        return _ordered(lower, u_max, u_min)
    evals, evecs = sym3_eigh_lower(lower)  # ascending, as np.linalg.eigh
    order = np.argsort(np.abs(evals), axis=1)  # ascending magnitude
    take = lambda k: np.take_along_axis(evecs, order[:, None, k:k + 1], axis=2)[:, :, 0]
    u_min = take(2)
    if directions == "released":
        u_max = take(1)
    else:
        normal = vertex_normals(pos, face, weighting="uniform")
        u_max = cross3(normal, u_min)
        norm = norm3(u_max)
        u_max /= np.where(norm > 0, norm, 1.0)[:, None]
    if directions == "robust":
        return _ordered(lower, u_max, u_min)
    # A direction's curvature is the tensor's value across it, i.e. along the other one.
    return PrincipalDirections(u_max, u_min, _quadratic_form(lower, u_min),
                               _quadratic_form(lower, u_max))


def _ordered(lower: np.ndarray, u_max: np.ndarray, u_min: np.ndarray) -> PrincipalDirections:
    """Directions with their curvatures (a direction's curvature is the tensor's
    value across it, i.e. along the other one), swapped where the signed
    curvatures are in the other order."""
    k_of_umax = _quadratic_form(lower, u_min)
    k_of_umin = _quadratic_form(lower, u_max)
    swap = k_of_umax < k_of_umin
    u_max[swap], u_min[swap] = u_min[swap].copy(), u_max[swap].copy()
    k_of_umax[swap], k_of_umin[swap] = k_of_umin[swap], k_of_umax[swap]
    return PrincipalDirections(u_max, u_min, k_of_umax, k_of_umin)


def _tangent_directions(lower: np.ndarray, normal: np.ndarray):
    """``(u_max, u_min)``, ``[N, 3]`` each, before ordering by curvature
    (:func:`_ordered`): ``u_min`` the eigenvector of the larger eigenvalue of
    the tensor restricted to the plane normal to ``normal``, ``u_max = n x
    u_min``; both zero where the normal is."""
    length = norm3(normal)
    n = normal / np.where(length > 0, length, 1.0)[:, None]
    # Tangent basis (e1, e2): e1 = n x (the coordinate axis least aligned with n).
    axis = np.zeros_like(n)
    axis[np.arange(len(n)), np.argmin(np.abs(n), axis=1)] = 1.0
    e1 = cross3(n, axis)
    e1 /= np.maximum(norm3(e1), 1e-300)[:, None]
    e2 = cross3(n, e1)
    a11, a22 = _quadratic_form(lower, e1), _quadratic_form(lower, e2)
    a12 = 0.5 * (_quadratic_form(lower, e1 + e2) - a11 - a22)
    # The 2 x 2 eigenvector at angle phi from e1 has the larger eigenvalue.
    phi = 0.5 * np.arctan2(2.0 * a12, a11 - a22)
    u_min = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    u_max = cross3(n, u_min)
    undefined = length <= 0
    u_min[undefined] = 0.0
    u_max[undefined] = 0.0
    return u_max, u_min


#: Relative gap ``|k_max - k_min| / (|k_max| + |k_min|)``: at or below the first
#: value a vertex is umbilic (its directions are decided by round-off), at or
#: above the second the directions are fully trusted; log-linear in between.
#: Clean scans stay far above (FAUST registrations: >= 3e-3).
UMBILIC_GAP = (1e-7, 1e-5)

#: Curvature scale ``|k_max| + |k_min|`` (the tensor is dimensionless: about the
#: dihedral angle, in radians, per mean edge length): at or below the first
#: value a vertex is flat, at or above the second it is curved. A dihedral
#: angle of 1e-5 rad per edge bends a 1000-edge-wide mesh by 0.01 rad in all;
#: FAUST registrations stay >= 2e-3.
FLAT_SCALE = (1e-6, 1e-5)


def direction_confidence(dirs: PrincipalDirections) -> np.ndarray:
    """How well the principal directions are defined per vertex, ``[N]`` in ``[0, 1]``.

    The product of a ramp in the relative curvature gap (:data:`UMBILIC_GAP`,
    0 at umbilic points such as the symmetric vertices of an icosphere) and a
    ramp in the curvature scale (:data:`FLAT_SCALE`, 0 on planes), and 0 where
    a direction is the zero vector (the vertex normal vanished). Exactly 1 on
    every vertex of a generic curved mesh.
    """
    k_max, k_min = dirs.k_max, dirs.k_min
    scale = np.abs(k_max) + np.abs(k_min)
    gap = np.abs(k_max - k_min) / np.where(scale > 0, scale, 1.0)
    weight = log_ramp(gap, *UMBILIC_GAP) * log_ramp(scale, *FLAT_SCALE)
    nonzero = nonzero3(dirs.u_max) & nonzero3(dirs.u_min)
    return np.where(nonzero, weight, 0.0)
