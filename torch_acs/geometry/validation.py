"""Input validation and cleaning of triangle meshes for the ALBO.

Two stages, both used by :func:`torch_acs.geometry.albo_operators` (and by
:func:`torch_acs.geometry.principal_directions` /
:func:`torch_acs.geometry.curvature_tensors` unless ``validate=False``):

:func:`check_mesh` rejects input that has no sensible meaning, with an
exception that names the problem and the first offending vertices or faces:

* ``pos`` not ``[N, 3]``, not real numbers, or with NaN/inf coordinates;
* ``face`` not ``[F, 3]`` (``[F, 4]`` quads: triangulate first; ``[3, F]``:
  transpose), not integers (float faces, e.g. from MATLAB files), indices out
  of ``[0, N)`` (with a hint when they look 1-based), or a face that repeats a
  vertex (``[i, i, j]``).

:func:`clean_mesh` repairs what has a defined fallback, warning with
:class:`MeshWarning` (filter it with
``warnings.simplefilter("ignore", MeshWarning)``):

* zero-area faces are dropped: ``area <= DEGENERATE_AREA_TOL * mean area``,
  or an area within what rounding the coordinates to the dtype they came in
  could have made of a zero-area face (:func:`degenerate_faces`: a corner
  meant to lie on an edge, stored in float32, leaves a sliver of area
  ``~1e-7`` of the mean, whose cotangent weights would dominate the
  operator);
* repeated faces (the same three vertices, in any order) are dropped, the
  first copy is kept;
* inconsistently oriented faces are flipped so that every orientable
  connected component (faces joined by edges with exactly two faces) is
  coherently oriented; the orientation of the larger area is kept. A
  non-orientable component (a Moebius strip) is oriented along a spanning
  tree; the edges where its faces still disagree (the seam) carry no
  dihedral angle, as if the surface were cut there;
* vertices in no kept face are *isolated*: their rows and columns of the
  operator are zero (see :func:`torch_acs.geometry.albo_operators`);
* non-manifold edges (three or more faces) are kept with a warning: they
  carry no dihedral angle, and the FEM stiffness simply sums the faces;
* duplicate vertices (distinct indices at the same position) are kept with a
  warning: they are separate vertices, so the surface is cut there.

See ``docs/robustness.md`` for the full table of cases.
"""
from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np

from .mesh import face_areas, mesh_edges

#: A face is degenerate (dropped) when its area is at most this fraction of
#: the mean face area of the mesh (exactly zero area always is).
DEGENERATE_AREA_TOL = 1e-10

#: How many offending indices an error or warning lists.
MAX_LISTED = 5


class MeshWarning(UserWarning):
    """A mesh defect was repaired or a fallback was used."""


def describe_indices(idx, what: str = "") -> str:
    """``"3 faces: [1, 5, 9]"`` / ``"12 vertices, first 5: [...]"``."""
    idx = np.asarray(idx).ravel()
    n = len(idx)
    head = ", ".join(str(int(i)) for i in idx[:MAX_LISTED])
    label = f"{n} {what}" if what else f"{n}"
    if n > MAX_LISTED:
        return f"{label}, first {MAX_LISTED}: [{head}, ...]"
    return f"{label}: [{head}]"


def _warn(message: str):
    warnings.warn(message, MeshWarning, stacklevel=4)


def check_finite_positions(pos: np.ndarray) -> None:
    """A ValueError naming the vertices of ``pos [N, 3]`` with NaN or infinite
    coordinates, if any."""
    bad = ~np.isfinite(pos).all(axis=1)
    if bad.any():
        raise ValueError(f"pos has NaN or infinite coordinates at "
                         f"{describe_indices(np.flatnonzero(bad), 'vertices')}")


def check_mesh(pos, face):
    """Validate ``pos [N, 3]`` and ``face [F, 3]``; return float64 / int64 copies.

    Raises:
        TypeError: ``pos`` not real-valued numbers, ``face`` not integers.
        ValueError: wrong shapes, NaN/inf coordinates, indices out of range,
            faces repeating a vertex. The message names the first few
            offending vertices or faces.
    """
    pos = np.asarray(pos)
    face = np.asarray(face)
    if pos.size == 0 and pos.ndim == 1:
        pos = pos.reshape(0, 3)
    if (face.size == 0 and face.ndim == 1) or face.shape == (0, 3):
        face = np.zeros((0, 3), dtype=np.int64)  # an empty list has no dtype worth checking

    if pos.dtype.kind not in "fiu" or pos.dtype == np.bool_:
        raise TypeError(f"pos must hold real numbers (got dtype {pos.dtype})")
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos must have shape [N, 3] (got {list(pos.shape)})")
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    check_finite_positions(pos)

    if face.ndim != 2 or face.shape[1] != 3:
        shape = list(face.shape)
        hint = ""
        if face.ndim == 2 and face.shape[1] == 4:
            hint = (": these look like quads; triangulate them first, e.g. "
                    "(a, b, c, d) -> (a, b, c), (a, c, d)")
        elif face.ndim == 2 and face.shape[0] == 3:
            hint = ": it looks like [3, F]; pass face.T (torch_geometric's data.face is [3, F])"
        raise ValueError(f"face must have shape [F, 3] with triangles (got {shape}){hint}")
    if face.dtype.kind not in "iu":
        hint = ""
        if face.dtype.kind == "f" and np.isfinite(face).all() and (face == np.round(face)).all():
            hint = ("; they are whole numbers: cast with face.astype(np.int64) "
                    "(and subtract 1 if they count from 1, as MATLAB does)")
        raise TypeError(f"face must hold integer vertex indices (got dtype {face.dtype}){hint}")
    num_nodes = len(pos)
    if len(face):
        if face.dtype.kind == "u" and int(face.max()) > np.iinfo(np.int64).max:
            raise ValueError("face has vertex indices beyond the int64 range")
        face = np.ascontiguousarray(face, dtype=np.int64)
        out = ((face < 0) | (face >= num_nodes)).any(axis=1)
        if out.any():
            rows = np.flatnonzero(out)
            example = face[rows[0]].tolist()
            hint = ""
            if face.min() >= 1 and face.max() == num_nodes:
                hint = " (the indices look 1-based: subtract 1)"
            raise ValueError(f"face refers to vertices outside [0, {num_nodes}) in "
                             f"{describe_indices(rows, 'faces')} (face {rows[0]} = "
                             f"{example}){hint}")
        rep = ((face[:, 0] == face[:, 1]) | (face[:, 1] == face[:, 2])
               | (face[:, 2] == face[:, 0]))
        if rep.any():
            rows = np.flatnonzero(rep)
            raise ValueError(
                f"face repeats a vertex in {describe_indices(rows, 'faces')} (face {rows[0]} = "
                f"{face[rows[0]].tolist()}); such faces have no area: drop them, e.g. "
                f"for face [F, 3] (as here): face = face[(face[:, 0] != face[:, 1]) & "
                f"(face[:, 1] != face[:, 2]) & (face[:, 2] != face[:, 0])], or for PyG's "
                f"data.face [3, F] (what ALBOTransform takes): f = data.face; "
                f"data.face = f[:, (f[0] != f[1]) & (f[1] != f[2]) & (f[2] != f[0])]")
    else:
        face = np.zeros((0, 3), dtype=np.int64)
    return pos, face


def unit_roundoff(dtype) -> float:
    """The largest relative error of rounding a real number to ``dtype`` (a numpy or
    torch dtype): half its machine epsilon; 0 for integer dtypes, whose values are
    exact."""
    import torch

    if isinstance(dtype, torch.dtype):
        return float(torch.finfo(dtype).eps) / 2 if dtype.is_floating_point else 0.0
    dtype = np.dtype(dtype)
    return float(np.finfo(dtype).eps) / 2 if dtype.kind == "f" else 0.0


def positions_roundoff(pos) -> float:
    """:func:`unit_roundoff` of the dtype of ``pos`` (a numpy array, a torch tensor
    or a nested list) as given, before :func:`check_mesh` turns it into float64."""
    dtype = getattr(pos, "dtype", None)
    return unit_roundoff(dtype if dtype is not None else np.asarray(pos).dtype)


def degenerate_faces(pos: np.ndarray, face: np.ndarray, area: np.ndarray,
                     tol: float = DEGENERATE_AREA_TOL, roundoff: float = 0.0) -> np.ndarray:
    r"""Bool ``[F]``: the faces that have no area to speak of.

    A face is degenerate when its ``area`` is at most ``tol`` times the mean
    area, or at most the change that rounding its corners' coordinates (with
    unit roundoff ``roundoff``, see :func:`unit_roundoff`) can make to an
    area: corner :math:`v` moves by at most
    :math:`\varepsilon_v = \sqrt{3}\, u \max_i |p_{v,i}|`, which changes the
    area by at most :math:`\varepsilon_v |e_v| / 2` (:math:`e_v` the edge
    opposite :math:`v`), so a face with
    :math:`A \le \frac12 \sum_v \varepsilon_v |e_v|` may be a zero-area face
    (a vertex on an edge, three points on a line) as stored. ``pos`` may be
    scaled by a power of two (:func:`normalize_scale`) first: the bound scales
    with it.
    """
    degenerate = area <= tol * area.mean() if len(face) else np.zeros(0, dtype=bool)
    if roundoff > 0 and len(face):
        corner = pos[face]                                   # [F, 3, 3]
        eps = np.sqrt(3.0) * roundoff * np.abs(corner).max(axis=2)          # [F, 3]
        opposite = np.linalg.norm(corner[:, [2, 0, 1]] - corner[:, [1, 2, 0]], axis=2)
        degenerate |= area <= 0.5 * (eps * opposite).sum(axis=1)
    return degenerate


def normalize_scale(pos: np.ndarray) -> np.ndarray:
    """``pos`` times a power of two bringing ``max |pos|`` near 1, if it is extreme.

    The ALBO is scale invariant, and scaling by a power of two is exact in
    floating point, so this changes nothing but the overflow (``|pos| >
    1e100``: areas would be infinite) or underflow (``|pos| < 1e-100``: areas
    would vanish) of the intermediate products. Other meshes are returned as
    they are.
    """
    if len(pos) == 0:
        return pos
    m = float(np.abs(pos).max())
    if m == 0 or 1e-100 <= m <= 1e100:
        return pos
    return np.ldexp(pos, -int(np.frexp(m)[1]))


class Topology(NamedTuple):
    edges: np.ndarray      # [E, 2]
    face_edge: np.ndarray  # [F, 3]
    count: np.ndarray      # [E]


class CleanMesh(NamedTuple):
    face: np.ndarray      # [F', 3] kept faces, consistently oriented where possible
    kept: np.ndarray      # [F'] their rows in the input ``face``
    area: np.ndarray      # [F'] their areas
    active: np.ndarray    # [N] bool: the vertex is in a kept face
    topology: Topology    # mesh_edges(face) of the kept faces
    flipped: np.ndarray   # [F'] bool: the face was reversed


def _interior_pairs(face_edge: np.ndarray, count: np.ndarray):
    """For each edge with exactly two faces: (edge, (face1, face2), (corner1, corner2))."""
    flat_edge = face_edge.ravel()
    interior = count[flat_edge] == 2
    flat_face = np.repeat(np.arange(len(face_edge)), 3)[interior]
    flat_corner = np.tile(np.arange(3), len(face_edge))[interior]
    order = np.argsort(flat_edge[interior], kind="stable")
    e_id = flat_edge[interior][order].reshape(-1, 2)[:, 0]
    return (e_id, flat_face[order].reshape(-1, 2), flat_corner[order].reshape(-1, 2))


def orientation_conflicts(face: np.ndarray, f_pair: np.ndarray, c_pair: np.ndarray) -> np.ndarray:
    """``[P]`` bool: the two faces traverse their shared edge in the same direction.

    Corner ``c``'s opposite edge runs from ``face[(c+1)%3]`` to ``face[(c+2)%3]``;
    coherently oriented neighbours run it in opposite directions.
    """
    start1 = face[f_pair[:, 0], (c_pair[:, 0] + 1) % 3]
    start2 = face[f_pair[:, 1], (c_pair[:, 1] + 1) % 3]
    return start1 == start2


def _orient(face: np.ndarray, area: np.ndarray, f_pair: np.ndarray, conflict: np.ndarray):
    """Flip mask making each component coherent; plus the non-orientable faces."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    num_faces = len(face)
    f1, f2 = f_pair[:, 0], f_pair[:, 1]
    # Doubled graph: node f = face f as given, node f + F = face f reversed.
    shift = num_faces * conflict
    rows = np.concatenate([f1, f1 + num_faces])
    cols = np.concatenate([f2 + shift, f2 + num_faces - shift])
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)),
                          shape=(2 * num_faces, 2 * num_faces)).tocsr()
    _, label = connected_components(graph, directed=False)
    own, mirror = label[:num_faces], label[num_faces:]
    orientable = own != mirror
    # In an orientable component the faces split into two coherent groups
    # (label own == A or own == B, A and B mirrors); flip the smaller-area group.
    group_area = np.bincount(own, weights=area, minlength=2 * num_faces)
    a_own, a_mirror = group_area[own], group_area[mirror]
    flip = orientable & ((a_own < a_mirror) | ((a_own == a_mirror) & (own > mirror)))

    bad = np.flatnonzero(~orientable)
    if len(bad):
        # Non-orientable components: orient along a breadth-first spanning tree
        # from each component's first face; parities to the root by pointer jumping.
        face_graph = sp.coo_matrix((1.0 + conflict, (f1, f2)), shape=(num_faces, num_faces))
        face_graph = (face_graph + face_graph.T).tocsr()
        _, comp = connected_components(face_graph, directed=False)
        for c in np.unique(comp[bad]):
            members = np.flatnonzero(comp == c)
            sub = face_graph[members][:, members]
            order, pred = breadth_first_order(sub, 0, directed=False, return_predecessors=True)
            local = np.arange(len(members))
            ptr = np.where(pred >= 0, pred, local)
            parity = np.zeros(len(members), dtype=bool)
            tree = order[1:]
            parity[tree] = np.asarray(sub[ptr[tree], tree]).ravel() == 2.0
            while (ptr != ptr[ptr]).any():
                parity = parity ^ parity[ptr]
                ptr = ptr[ptr]
            flip[members] = parity
    return flip, bad


def clean_mesh(pos: np.ndarray, face: np.ndarray, degenerate_tol: float = DEGENERATE_AREA_TOL,
               reorient: bool = True, warn: bool = True, roundoff: float = 0.0) -> CleanMesh:
    """Drop degenerate and repeated faces, orient coherently, find isolated vertices.

    ``pos`` and ``face`` must have passed :func:`check_mesh`; ``roundoff`` is the
    unit roundoff of the dtype the positions came in (:func:`unit_roundoff`, as
    :func:`check_mesh` returns float64), for :func:`degenerate_faces`. Every repair is
    reported with a :class:`MeshWarning` naming the first few faces or
    vertices concerned (unless ``warn=False``). A clean mesh costs a few
    vectorised passes (no sorting beyond the edge table, which the curvature
    reuses).
    """
    num_nodes = len(pos)
    area = face_areas(pos, face)
    keep = np.ones(len(face), dtype=bool)
    topology = Topology(*mesh_edges(face, num_nodes))
    if len(face):
        degenerate = degenerate_faces(pos, face, area, degenerate_tol, roundoff)
        if degenerate.any():
            keep &= ~degenerate
            if warn:
                rounding = (f", or within the rounding of coordinates with unit roundoff "
                            f"{roundoff:.3g}" if roundoff > 0 else "")
                _warn(f"dropped {describe_indices(np.flatnonzero(degenerate), 'zero-area faces')}"
                      f" (area <= {degenerate_tol:g} x mean area{rounding})")
        # Repeated faces: the same vertex set twice (either orientation). Two
        # edges of a triangle fix it, so a 1-D key on its two smallest edge ids
        # finds them without sorting rows.
        fe = np.sort(topology.face_edge, axis=1)
        key = fe[:, 0] * len(topology.edges) + fe[:, 1]
        order = np.argsort(key, kind="stable")
        same = key[order[1:]] == key[order[:-1]]
        if same.any():
            # Stable sort: each run of equal keys starts with its lowest face index.
            rep = np.sort(order[1:][same])
            rep = rep[keep[rep]]
            if len(rep):
                keep[rep] = False
                if warn:
                    _warn(f"dropped {describe_indices(rep, 'repeated faces')} "
                          f"(same three vertices as an earlier face)")
    kept = np.arange(len(face))
    if not keep.all():
        kept = np.flatnonzero(keep)
        face, area = face[kept], area[kept]
        topology = Topology(*mesh_edges(face, num_nodes))
    flipped = np.zeros(len(face), dtype=bool)

    if len(face):
        nonmanifold = np.flatnonzero(topology.count > 2)
        if len(nonmanifold) and warn:
            edges = topology.edges[nonmanifold[:MAX_LISTED]].tolist()
            _warn(f"{len(nonmanifold)} non-manifold edges (more than two faces), e.g. "
                  f"{edges}: no dihedral angle there")
        # Coherent neighbours run an edge in opposite directions: of its two
        # half-edges a -> b exactly one has a < b.
        forward = (face[:, [1, 2, 0]] < face[:, [2, 0, 1]]).ravel()
        n_forward = np.bincount(topology.face_edge.ravel(), weights=forward,
                                minlength=len(topology.edges))
        if reorient and ((topology.count == 2) & (n_forward != 1)).any():
            _, f_pair, c_pair = _interior_pairs(topology.face_edge, topology.count)
            conflict = orientation_conflicts(face, f_pair, c_pair)
            flipped, bad = _orient(face, area, f_pair, conflict)
            if flipped.any():
                face = face.copy()
                face[flipped] = face[flipped][:, [0, 2, 1]]
                # Reversing a face keeps its edges; corners 1 and 2 swap.
                face_edge = topology.face_edge.copy()
                face_edge[flipped] = face_edge[flipped][:, [0, 2, 1]]
                topology = Topology(topology.edges, face_edge, topology.count)
                if warn:
                    _warn(f"reversed {describe_indices(kept[flipped], 'faces')} whose "
                          f"orientation disagreed with their neighbours")
            if len(bad) and warn:
                _warn(f"the surface is not orientable ({describe_indices(kept[bad], 'faces')} "
                      f"in non-orientable components): the edges where the orientation "
                      f"flips carry no dihedral angle")

    active = np.zeros(num_nodes, dtype=bool)
    active[face.ravel()] = True
    if warn and not active.all():
        isolated = np.flatnonzero(~active)
        _warn(f"{describe_indices(isolated, 'isolated vertices')} in no (non-degenerate) "
              f"face: their rows and columns of the operator are zero")
    if warn and len(face):
        # Distinct vertices at one position cut the surface: look on the boundary.
        on_boundary = np.unique(topology.edges[topology.count == 1])
        if len(on_boundary) > 1:
            p = pos[on_boundary]
            order = np.lexsort(p.T[::-1])
            dup = (p[order[1:]] == p[order[:-1]]).all(axis=1)
            if dup.any():
                pairs = np.stack([on_boundary[order[:-1]][dup], on_boundary[order[1:]][dup]], 1)
                _warn(f"{len(pairs)} pairs of distinct boundary vertices share a position, "
                      f"e.g. {pairs[:MAX_LISTED].tolist()}: they are not merged, the surface "
                      f"is cut there")
    return CleanMesh(face, kept, area, active, topology, flipped)


def log_ramp(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """0 for ``x <= lo``, 1 for ``x >= hi``, linear in ``log x`` in between."""
    x = np.asarray(x, dtype=np.float64)
    if (x >= hi).all():  # the common case: fully trusted everywhere (NaN fails the test)
        return np.ones_like(x)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.log(np.maximum(x, lo) / lo) / np.log(hi / lo)
    return np.clip(np.nan_to_num(t, nan=0.0), 0.0, 1.0)


def check_finite_operator(weight: np.ndarray, index: np.ndarray):
    """Last line of defence: raise rather than return a non-finite operator."""
    if np.isfinite(weight).all():
        return
    bad = ~np.isfinite(weight).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        verts = np.unique(index[:, rows])
        raise FloatingPointError(
            f"the operator is not finite at {describe_indices(verts, 'vertices')}; "
            f"please report this mesh")


__all__ = ["MeshWarning", "DEGENERATE_AREA_TOL", "check_mesh", "clean_mesh", "CleanMesh",
           "normalize_scale", "unit_roundoff", "positions_roundoff", "degenerate_faces",
           "Topology", "orientation_conflicts", "log_ramp", "describe_indices",
           "check_finite_operator"]
