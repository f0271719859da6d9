"""Holes in a surface: its boundary loops, and closing the small ones.

Shapes: ``pos [N, 3]`` float, ``face [F, 3]`` int, coherently wound.

Scanned bodies have holes (soles, armpits, the top of the head, occlusions);
the FAUST and SCAPE meshes a model is trained on are closed.  Spectral
descriptors see a hole everywhere, not only around it (the Laplacian's low
eigenfunctions change shape), so a network fed with them maps a holed scan
worse than the same scan closed; capping small holes first removes most of
that (measured in the README).
"""
from __future__ import annotations

from typing import List, NamedTuple, Optional

import numpy as np

from .mesh import norm3, vertex_normals


class FilledMesh(NamedTuple):
    """What :func:`fill_holes` returns."""

    pos: np.ndarray      # [N + H, 3]: the input's vertices, then the centres of the fans
    face: np.ndarray     # [F + caps, 3]: the input's faces first (a fan: L faces, ears: L - 2)
    loops: List[np.ndarray]      # the boundary loops that were filled (vertex indices, in order)
    left_open: List[np.ndarray]  # the loops of boundary_loops left open (longer than max_length)

    @property
    def skipped(self) -> int:
        """How many loops were left open."""
        return len(self.left_open)


def boundary_loops(face: np.ndarray, num_nodes: int) -> List[np.ndarray]:
    """The boundary of ``face`` as closed loops of vertex indices ``[L]``, each
    in the direction its faces run along it (so the surface lies to the left
    seen from the side the normals point to).

    A boundary half-edge ``a -> b`` is a face's edge whose reverse ``b -> a``
    is in no face. Loops through a vertex with more than one outgoing boundary
    half-edge (surfaces touching at a vertex) are not returned: where such a
    loop continues is ambiguous."""
    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    if not len(face):
        return []
    boundary = _boundary_half_edges(face, num_nodes)
    if not len(boundary):
        return []
    out_degree = np.bincount(boundary[:, 0], minlength=num_nodes)
    successor = np.full(num_nodes, -1, dtype=np.int64)
    simple = out_degree[boundary[:, 0]] == 1
    successor[boundary[simple, 0]] = boundary[simple, 1]
    ambiguous = out_degree > 1
    visited = np.zeros(num_nodes, dtype=bool)
    loops = []
    for start in boundary[simple, 0]:
        if visited[start]:
            continue
        loop, v = [], int(start)
        while v >= 0 and not visited[v] and not ambiguous[v]:
            visited[v] = True
            loop.append(v)
            v = int(successor[v])
        if v == start:
            loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def _half_edges(face: np.ndarray) -> np.ndarray:
    """``[3F, 2]``: every face's half-edges ``a -> b``, in winding order."""
    return np.concatenate([face[:, [0, 1]], face[:, [1, 2]], face[:, [2, 0]]])


def _boundary_half_edges(face: np.ndarray, num_nodes: int) -> np.ndarray:
    """``[B, 2]``: the half-edges ``a -> b`` of ``face`` whose reverse is in no face."""
    half = _half_edges(face)
    n = np.int64(num_nodes)
    return half[~np.isin(half[:, 1] * n + half[:, 0], half[:, 0] * n + half[:, 1])]


def vertex_fans(face: np.ndarray, num_nodes: int) -> np.ndarray:
    """``[F, 3]``: for every corner ``face[f, c]``, a label of its fan, the faces
    around that vertex connected through edges at it.  A manifold vertex has
    one fan; where surfaces touch at a vertex (a pinch) it has several."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    corners = np.arange(face.size).reshape(-1, 3)
    n = np.int64(num_nodes)
    # each corner touches two edges at its vertex; corners sharing one are in one fan
    key = np.concatenate([face * n + np.roll(face, -1, axis=1),
                          face * n + np.roll(face, 1, axis=1)]).ravel()
    corner = np.concatenate([corners, corners]).ravel()
    order = np.argsort(key, kind="stable")
    same = key[order][1:] == key[order][:-1]
    a, b = corner[order][:-1][same], corner[order][1:][same]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(face.size, face.size))
    return connected_components(graph, directed=False)[1].reshape(-1, 3)


def unpinched(pos: np.ndarray, face: np.ndarray) -> np.ndarray:
    """``[F]`` bool: the faces to keep so that no vertex joins two open fans.

    Where holes touch at a vertex (a vertex with two or more open fans of
    faces), :func:`boundary_loops` cannot tell how the boundary goes on, so
    those holes could not be followed or closed.  Of the open fans at such a
    vertex only the one of largest area keeps its faces; this repeats until
    no such vertex is left or a round removes nothing (a boundary vertex on a
    non-manifold edge, whose faces form one fan, stays as it is).  Closed
    fans (surfaces touching at the vertex) are kept."""
    from .mesh import face_areas

    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    keep = np.ones(len(face), dtype=bool)
    area = face_areas(np.asarray(pos, dtype=np.float64), face)
    n = np.int64(len(pos))
    while keep.any():
        index = np.flatnonzero(keep)
        sub = face[index]
        boundary = _boundary_half_edges(sub, len(pos))
        pinched = np.bincount(boundary[:, 0], minlength=len(pos)) > 1
        if not pinched.any():
            break
        fan = vertex_fans(sub, len(pos))
        # a fan is open if one of its corners starts a boundary half-edge
        corner_out = np.isin(sub * n + np.roll(sub, -1, axis=1), boundary[:, 0] * n + boundary[:, 1])
        open_fan = np.zeros(sub.size, dtype=bool)
        open_fan[fan[corner_out]] = True
        at = pinched[sub] & open_fan[fan]                         # [F', 3] in an open fan at a pinch
        fan_area = np.bincount(fan[at], weights=np.repeat(area[index], 3).reshape(-1, 3)[at],
                               minlength=sub.size)
        # the largest open fan of each pinched vertex: order corners by (vertex, -area)
        vertex, label = sub[at], fan[at]
        order = np.lexsort((-fan_area[label], vertex))
        first = np.r_[True, vertex[order][1:] != vertex[order][:-1]]
        largest = np.zeros(sub.size, dtype=bool)
        largest[label[order][first]] = True
        drop = (at & ~largest[fan]).any(axis=1)
        if not drop.any():
            break
        keep[index[drop]] = False
    return keep


def loop_length(pos: np.ndarray, loop: np.ndarray) -> float:
    """Length of the closed polygon ``pos[loop]``."""
    p = pos[loop]
    return float(norm3(np.roll(p, -1, axis=0) - p).sum())


def fill_holes(pos: np.ndarray, face: np.ndarray, max_length: float,
               method: str = "fan") -> FilledMesh:
    """Close every boundary loop (:func:`boundary_loops`) no longer than
    ``max_length``, the caps wound like the faces around them.

    ``method="fan"``: a fan of triangles from a new vertex at the loop's
    centre (the length-weighted mean of its edges' midpoints).
    ``method="ears"``: no new vertex; :func:`ear_triangulation` of the loop,
    which zips long narrow holes (slits) shut across their width where a
    fan's triangles would span their length (a fan where no ear triangulation
    exists without repeating an edge of the mesh).

    The caps are meant for a remesher to even out, not a reconstruction of
    the missing surface; loops longer than ``max_length`` (the rim of a
    partial scan) stay open."""
    if method not in ("fan", "ears"):
        raise ValueError(f"method must be 'fan' or 'ears', got {method!r}")
    pos = np.asarray(pos, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    loops = boundary_loops(face, len(pos))
    filled, left_open, centres, caps = [], [], [], []
    normals = edges = None
    if method == "ears" and loops:
        normals = vertex_normals(pos, face)
        edges = _half_edges(face)
        on_any = np.zeros(len(pos), dtype=bool)
        on_any[np.concatenate(loops)] = True
        edges = edges[on_any[edges].all(axis=1)]  # only these can clash with a new edge
    for loop in loops:
        if len(loop) < 3 or loop_length(pos, loop) > max_length:
            left_open.append(loop)
            continue
        ears = None
        if method == "ears":
            ears = ear_triangulation(pos, loop, normals[loop],
                                     edges[np.isin(edges, loop).all(axis=1)])
        if ears is not None:
            caps.append(ears)
        else:
            p, q = pos[loop], pos[np.roll(loop, -1)]
            weight = norm3(q - p)
            centre = len(pos) + len(centres)
            centres.append((weight[:, None] * (p + q) / 2).sum(axis=0)
                           / max(weight.sum(), 1e-300))
            # the boundary runs a -> b along its faces; the cap's triangle runs b -> a
            caps.append(np.stack([np.roll(loop, -1), loop, np.full(len(loop), centre)], axis=1))
        filled.append(loop)
    if not filled:
        return FilledMesh(pos, face, [], left_open)
    if centres:
        pos = np.concatenate([pos, np.asarray(centres)])
    return FilledMesh(pos, np.concatenate([face] + caps), filled, left_open)


#: Corners :func:`ear_triangulation` tests for emptiness per step, at most.
MAX_EAR_CHECKS = 64


def ear_triangulation(pos: np.ndarray, loop: np.ndarray, normal: np.ndarray,
                      edges: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
    """``[L - 2, 3]``: a triangulation of the hole bounded by ``loop`` (in the
    direction of :func:`boundary_loops`) with no new vertex, wound like the
    surface around it; ``None`` if the greedy order below gets stuck where
    every corner's new edge would repeat one.

    Greedy ear clipping: each step cuts off the corner ``(prev, v, next)``
    with the shortest new edge ``prev - next`` among the best class of
    corners: first those that are convex (the triangle faces the way the
    surface does at its three vertices, ``normal [L, 3]``) and empty (no
    other vertex of the loop projects into the triangle within one edge
    length of its plane), then the convex ones, then any.  A new edge may
    not be one of ``edges [E, 2]`` (the mesh's, where both ends are on the
    loop) nor one added before: that would give an edge three faces.  A
    slit closes from its ends, across its width.  ``O(L^2)`` in all."""
    taken = set()
    for a, b in (() if edges is None else np.asarray(edges).reshape(-1, 2).tolist()):
        taken.add((min(a, b), max(a, b)))
    loop = np.asarray(loop, dtype=np.int64)
    remaining = np.arange(len(loop))
    out = []
    while len(remaining) > 3:
        r = remaining
        prev, nxt = np.roll(r, 1), np.roll(r, -1)
        a, b, c = pos[loop[nxt]], pos[loop[r]], pos[loop[prev]]  # the ear (next, v, prev)
        tri = np.cross(b - a, c - a)
        convex = np.einsum("ij,ij->i", tri, normal[r] + normal[prev] + normal[nxt]) > 0
        length = norm3(a - c)
        chosen, checks = None, 0
        for i in np.lexsort((length, ~convex)):      # convex first, then by length
            edge = tuple(sorted((int(loop[prev[i]]), int(loop[nxt[i]]))))
            if edge in taken:
                continue
            if chosen is None:
                chosen = (i, edge)                    # the fallback: convex or not, maybe not empty
                if not convex[i]:
                    break
            if convex[i] and _empty(pos[loop[r]], a[i], b[i], c[i], i, len(r)):
                chosen = (i, edge)
                break
            checks += 1
            if not convex[i] or checks == MAX_EAR_CHECKS:
                break
        if chosen is None:
            return None
        i, edge = chosen
        taken.add(edge)
        out.append([loop[nxt[i]], loop[r[i]], loop[prev[i]]])
        remaining = np.delete(remaining, i)
    r = remaining
    out.append([loop[r[2]], loop[r[1]], loop[r[0]]])
    return np.asarray(out, dtype=np.int64)


def _empty(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, i: int,
           count: int) -> bool:
    """Whether no point of ``points [L, 3]`` but the triangle's own corners
    (``i - 1, i, i + 1`` cyclically) projects inside triangle ``a b c`` within
    its longest edge of the triangle's plane."""
    others = np.ones(count, dtype=bool)
    others[[(i - 1) % count, i, (i + 1) % count]] = False
    q = points[others] - a
    u, v = b - a, c - a
    n = np.cross(u, v)
    nn = float(n @ n)
    if nn <= 0.0:
        return True                                   # degenerate: nothing can lie inside
    height = np.abs(q @ n) / np.sqrt(nn)
    # barycentric coordinates of the projections
    beta = np.cross(q, v) @ n / nn
    gamma = np.cross(u, q) @ n / nn
    inside = (beta >= 0) & (gamma >= 0) & (beta + gamma <= 1)
    reach = np.sqrt(max(u @ u, v @ v, (b - c) @ (b - c)))
    return not (inside & (height <= reach)).any()


class RepairedSurface(NamedTuple):
    """What :func:`repaired_surface` returns."""

    pos: np.ndarray        # [N + H, 3]: the input's vertices, then any fan centres
    face: np.ndarray       # [F' + caps, 3]: the faces kept, then the caps
    capped: np.ndarray     # [F' + caps] bool: the faces added to close holes
    pieces: int            # connected pieces of the input
    small_pieces: int      # pieces left out (area under min_piece_area of the largest)
    left_out_vertices: int  # the vertices of those pieces' faces (kept in pos)
    fin_faces: int         # faces of small fins on non-manifold edges left out (see fins)
    unpinched_faces: int   # faces dropped where holes touched at a vertex
    filled: Optional[FilledMesh]  # None: holes not closed (max_hole_perimeter None)
    root_area: float       # sqrt of the area of the faces kept before capping
    limit: float           # rims up to this long (mesh units) were closed; 0 if none


def piece_areas(pos: np.ndarray, face: np.ndarray, manifold: bool = False):
    """``(piece [F], area [P])``: the connected piece of each face of ``face [F, 3]``
    (:func:`~torch_acs.geometry.canonical.face_components`, with ``manifold``) and
    each piece's area."""
    from .canonical import face_components
    from .mesh import face_areas

    piece = face_components(face, len(pos), manifold=manifold)
    return piece, np.bincount(piece, weights=face_areas(pos, face))


def fins(pos: np.ndarray, face: np.ndarray, min_area: float) -> np.ndarray:
    """``[F]`` bool: the faces of the fins of ``face [F, 3]``: pieces joined to
    the rest only across non-manifold edges (three or more faces) whose area is
    under ``min_area`` times the largest piece's. Pieces here are
    :func:`~torch_acs.geometry.canonical.face_components` with ``manifold=True``
    (faces joined across edges of two faces only). Without the fins the edges
    they hung on have two faces again, as the remesher and the boundary
    following of :func:`fill_holes` need; a large sheet on a non-manifold edge
    (two bodies glued along an edge) is not a fin and stays."""
    from .mesh import mesh_edges

    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    _, face_edge, count = mesh_edges(face, len(pos))
    on_fin_edge = (count[face_edge] > 2).any(axis=1)
    if not on_fin_edge.any():
        return np.zeros(len(face), dtype=bool)
    piece, area = piece_areas(pos, face, manifold=True)
    hangs = np.zeros(len(area), dtype=bool)
    hangs[piece[on_fin_edge]] = True
    return (hangs & (area < min_area * area.max()))[piece]


def repaired_surface(pos: np.ndarray, face: np.ndarray, min_piece_area: Optional[float] = 0.1,
                     max_hole_perimeter: Optional[float] = float("inf"),
                     method: str = "ears") -> RepairedSurface:
    """A scanned surface made ready for spectral features: the faces of the
    connected pieces whose area is under ``min_piece_area`` times the largest
    one's left out, and those of the fins as small on non-manifold edges
    (:func:`fins`; ``None``: all kept), the holes that touch at vertices
    joined (:func:`unpinched`), and every hole whose rim is at most
    ``max_hole_perimeter * sqrt(area)`` long closed (:func:`fill_holes` with
    ``method``; ``None``: none closed, and no unpinching)."""
    from .mesh import face_areas

    pos = np.asarray(pos, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    pieces = small = left_out = unpinched_faces = fin_faces = 0
    if min_piece_area is not None and len(face):
        fin = fins(pos, face, min_piece_area)
        fin_faces = int(fin.sum())
        face = face[~fin]
    if min_piece_area is not None and len(face):
        piece, area = piece_areas(pos, face)
        pieces = len(area)
        drop = area < min_piece_area * area.max()
        small = int(drop.sum())
        if small:
            left_out = len(np.unique(face[drop[piece]]))
            face = face[~drop[piece]]
    if max_hole_perimeter is None:
        return RepairedSurface(pos, face, np.zeros(len(face), dtype=bool), pieces, small,
                               left_out, fin_faces, 0, None,
                               float(np.sqrt(face_areas(pos, face).sum())), 0.0)
    keep = unpinched(pos, face)
    unpinched_faces = int((~keep).sum())
    face = face[keep]
    root_area = float(np.sqrt(face_areas(pos, face).sum()))
    limit = (float("inf") if max_hole_perimeter == float("inf")
             else max_hole_perimeter * root_area)
    filled = fill_holes(pos, face, limit, method=method)
    capped = np.arange(len(filled.face)) >= len(face)
    return RepairedSurface(filled.pos, filled.face, capped, pieces, small, left_out,
                           fin_faces, unpinched_faces, filled, root_area, limit)
