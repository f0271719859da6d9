"""One representative of a surface whatever the file made of it: coincident
vertices welded, vertices and faces in a canonical order, faces wound outward.

Steps that are exact on the surface (an isotropic remesher, or any other
order-dependent algorithm, then sees the same input for every vertex order,
seam splitting and winding sense of a file)."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .mesh import mesh_edges
from .validation import check_mesh, clean_mesh, positions_roundoff

#: A component whose enclosed volume is at most this fraction of its bounding box's
#: volume is flat (or a thin open sheet): its winding sense is chosen by a rule on
#: the sorted face array instead (:func:`canonical_mesh`).
FLAT_VOLUME = 1e-9

#: Ties between coincident vertices that refinement cannot resolve are broken
#: (:func:`_copy_ranks`, one connected component per break) at most this many
#: times; further ties keep the input order.
MAX_INDIVIDUALISED = 256


class CanonicalMesh(NamedTuple):
    pos: np.ndarray    # [M, 3] positions sorted (x, then y, then z); copies that stay apart repeated
    face: np.ndarray   # [F', 3] coherently wound, outward, smallest index first, rows sorted
    index: np.ndarray  # [N] int64: canonical vertex of each input vertex
    welded: int        # input vertices merged into another one at the same position
    reversed: int      # components whose winding was turned to point outward
    isolated: np.ndarray  # [K] input vertices in no kept face
    dropped: int       # input faces dropped (zero area, repeated, or collapsed by welding)
    reoriented: int    # faces reversed because they disagreed with their neighbours


def signed_volume(pos: np.ndarray, face: np.ndarray) -> float:
    """Volume enclosed by the triangles ``face [F, 3]`` (positive when they are wound
    counter-clockwise seen from outside), measured from the centroid of the vertices
    they use, so that an open surface gets the value of its cone from there."""
    used = np.unique(face)
    p = pos - pos[used].mean(axis=0)
    a, b, c = p[face[:, 0]], p[face[:, 1]], p[face[:, 2]]
    return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


def face_components(face: np.ndarray, num_nodes: int, manifold: bool = False) -> np.ndarray:
    """``[F]`` component label of each face (faces sharing an edge are connected;
    with ``manifold=True`` only across edges of at most two faces, so that a fin
    on a non-manifold edge is a component of its own)."""
    _, face_edge, count = mesh_edges(face, num_nodes)
    f = len(face)
    rows, cols = np.repeat(np.arange(f), 3), face_edge.ravel()
    if manifold:
        joins = count[cols] <= 2
        rows, cols = rows[joins], cols[joins]
    graph = sp.csr_matrix((np.ones(len(rows)), (rows, f + cols)),
                          shape=(f + len(count),) * 2)
    return connected_components(graph, directed=False)[1][:f]


def snapped_rims(pos: np.ndarray, face: np.ndarray, tolerance: float) -> np.ndarray:
    """``pos [N, 3]`` with the boundary vertices of ``face [F, 3]`` (on an edge of
    one face) that lie within ``tolerance`` (mesh units) of another boundary
    vertex moved onto one position: each cluster of such vertices (joined by
    pairs closer than ``tolerance``) onto its lexicographically smallest
    position, whatever the vertex order. Exporters that write each triangle
    with its own corners (STL) or round the two sides of a seam differently
    leave copies a few units of roundoff apart; inside the surface nothing
    moves."""
    from scipy.spatial import cKDTree

    if tolerance <= 0 or len(face) == 0:
        return pos
    edges, _, count = mesh_edges(face, len(pos))
    rim = np.unique(edges[count == 1])
    if len(rim) < 2:
        return pos
    points = pos[rim]
    pairs = cKDTree(points).query_pairs(tolerance, output_type="ndarray")
    if len(pairs) == 0:
        return pos
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                          shape=(len(rim),) * 2)
    _, cluster = connected_components(graph, directed=False)
    order = np.lexsort(points.T[::-1])
    _, first = np.unique(cluster[order], return_index=True)  # smallest position of each
    out = pos.copy()
    out[rim] = points[order[first]][cluster]
    return out


def canonical_mesh(pos: np.ndarray, face: np.ndarray, weld_tolerance: float = 0.0
                   ) -> CanonicalMesh:
    """The canonical representative of the mesh ``pos [N, 3]``, ``face [F, 3]``.

    * vertices at one position (``-0.0`` and ``0.0`` alike) become one
      (exporters split a surface at texture or normal seams that way), which
      turns such seams back into interior edges; with ``weld_tolerance > 0``,
      boundary vertices closer than that fraction of the bounding-box diagonal
      are first moved onto one position (:func:`snapped_rims`), so that
      corners a roundoff apart weld too. Only copies that are all on
      the boundary are welded (and vertices in no face into any copy):
      coincident vertices inside the surface belong to parts that touch, and
      stay apart; no vertex is welded if welding would add non-manifold edges;
    * the vertices are sorted by position, copies that stay apart by their
      neighbourhoods (:func:`_copy_ranks`); the faces by their (rotated) rows:
      a permutation of the input's vertices or faces gives the same output
      (copies that stay apart and cannot be told apart even so, more than
      :data:`MAX_INDIVIDUALISED` times, keep their input order);
    * zero-area and repeated faces are dropped first (they would hide where
      the boundary runs), faces that collapse when vertices are welded after,
      the rest wound coherently (:func:`clean_mesh`, without
      warnings: ``dropped`` and ``reoriented`` count them for the caller), and
      every connected component whose enclosed volume
      (:func:`signed_volume`) is negative is reversed, so that normals point
      outward whichever way the file wound them. A flat component (volume at
      most :data:`FLAT_VOLUME` of its bounding box) gets whichever of its two
      windings has the lexicographically smaller sorted face array. (The
      inner wall of a hollow solid is turned outward as well: nesting is not
      looked at.)

    ``pos`` and ``face`` are checked by :func:`check_mesh` (float64 / int64 out);
    zero area is judged at the precision of ``pos``'s dtype as given
    (:func:`~torch_acs.geometry.validation.degenerate_faces`).
    ``index`` maps the input vertices to the output ones: a per-vertex value
    ``v [M, ...]`` computed on the output belongs to the input's vertices as
    ``v[index]``.
    """
    roundoff = positions_roundoff(pos)
    pos, face = check_mesh(pos, face)
    pos = pos + 0.0  # -0.0 -> 0.0
    if weld_tolerance > 0 and len(pos):
        diagonal = float(np.linalg.norm(pos.max(axis=0) - pos.min(axis=0)))
        pos = snapped_rims(pos, face, weld_tolerance * diagonal)
    num_input_faces = len(face)
    # zero-area and repeated faces go first: they would count as neighbours across a
    # seam's boundary edges
    proper = clean_mesh(pos, face, reorient=False, warn=False, roundoff=roundoff)
    face, edges, count = proper.face, proper.topology.edges, proper.topology.count
    by_position = np.lexsort(pos.T[::-1])
    first = np.ones(len(pos), dtype=bool)
    first[1:] = (pos[by_position[1:]] != pos[by_position[:-1]]).any(axis=1)
    place = np.empty(len(pos), dtype=np.int64)
    place[by_position] = np.cumsum(first) - 1  # rank of the position, equal for copies
    used = np.zeros(len(pos), dtype=bool)
    used[face.ravel()] = True
    order = np.lexsort((_copy_ranks(place, edges, used), place))
    p = pos[order]
    new_position = np.ones(len(p), dtype=bool)
    new_position[1:] = place[order[1:]] != place[order[:-1]]
    group = place[order]  # the position's rank: consecutive from 0 along the order
    # A seam's copies lie on the boundary of the split surface; coincident vertices
    # inside the surface are parts that touch, and stay apart. Vertices in no face
    # join any copy.
    inside = used.copy()
    inside[edges[count == 1].ravel()] = False
    size = group[-1] + 1 if len(p) else 0
    n_inside = np.bincount(group, weights=inside[order], minlength=size)
    n_used = np.bincount(group, weights=used[order], minlength=size)
    weld = (n_inside == 0) | (n_used == 1)
    f, unique, index = _relabel(face, p, order, new_position | ~weld[group])
    if len(unique) < len(pos) and _nonmanifold(f, len(unique)) > _nonmanifold(face, len(pos)):
        # no seam welded; vertices in no face still join a copy
        f, unique, index = _relabel(face, p, order, new_position | ~(n_used <= 1)[group])
    reoriented = reversed_components = 0
    if len(f):
        clean = clean_mesh(unique, _sorted_faces(f), warn=False, roundoff=roundoff)
        f, reoriented = clean.face, int(clean.flipped.sum())
    if len(f):
        f, reversed_components = _outward(unique, f)
    isolated = np.ones(len(unique), dtype=bool)
    isolated[f.ravel()] = False
    return CanonicalMesh(unique, np.ascontiguousarray(f), index, len(pos) - len(unique),
                         reversed_components, np.flatnonzero(isolated[index]),
                         num_input_faces - len(f), reoriented)


def _mix(x: np.ndarray, seed: int) -> np.ndarray:
    """A 64-bit hash of each entry of the uint64 array ``x`` (splitmix64)."""
    z = x + np.uint64(seed * 0x9E3779B97F4A7C15 % 2 ** 64)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def _ranks_within(place: np.ndarray, keys) -> np.ndarray:
    """``[M]`` dense rank of every entry among the entries at its ``place``, by the
    tuple ``keys`` (arrays of length ``M``, most significant first); equal tuples
    share a rank."""
    key = np.lexsort(tuple(k for k in keys[::-1]) + (place,))
    p = place[key]
    same_place = np.r_[False, p[1:] == p[:-1]]
    same_key = same_place.copy()
    for k in keys:
        ks = k[key]
        same_key[1:] &= ks[1:] == ks[:-1]
    total = np.cumsum(~same_key) - 1
    start = np.flatnonzero(~same_place)
    out = np.empty(len(place), dtype=np.int64)
    out[key] = total - np.repeat(total[start], np.diff(np.r_[start, len(key)]))
    return out


def _copy_ranks(place: np.ndarray, edges: np.ndarray, used: np.ndarray) -> np.ndarray:
    """``[N]`` rank of every vertex among the vertices at its position (``place``:
    rank of the position; 0 for a vertex alone there; vertices in no face,
    ``~used``, rank after all others at their position: their order changes
    nothing in the output).

    Colour refinement: a vertex's colour is (place, rank); the copies at one
    position are ranked by their colour, then by the multiset of their
    neighbours' colours (two independent 64-bit hashes of it), until no rank
    splits further. Copies still tied are symmetric as far as refinement sees;
    the one that comes first in the input is chosen and, in every position
    where copies still tie, the tied copies in its connected component go
    before the others; refinement runs again, up to
    :data:`MAX_INDIVIDUALISED` times. Where the tie is a symmetry of the mesh
    that keeps positions (a surface given twice), that symmetry maps the
    chosen copy's component onto the other's, so either choice gives the same
    output. Ties that refinement cannot resolve and that are no such symmetry
    (contrived meshes, e.g. a surface whose faces cross over to its own
    coincident copy) can leave the order of the output dependent on the input
    order. Each round costs a few passes over the edges: all of
    :func:`canonical_mesh` takes 0.3-0.4 s on a thin 20k-vertex torus given
    twice (8 s when one vertex was told apart per round, the split then
    spreading one ring per pass); meshes without unwelded copies skip all of
    it."""
    n = len(place)
    rank = np.zeros(n, dtype=np.int64)
    rank[~used] = n
    if not used.any():
        return rank
    per_place = np.bincount(place[used], minlength=int(place.max()) + 1)
    shared = used & (per_place[place] > 1)
    if not shared.any():
        return rank
    copies = np.flatnonzero(shared)
    width = np.uint64(int(per_place.max()))
    src = np.concatenate([edges[:, 0], edges[:, 1]])
    dst = np.concatenate([edges[:, 1], edges[:, 0]])

    def refine(r):
        while True:
            colour = place.astype(np.uint64) * width + r.astype(np.uint64)
            h1 = np.zeros(n, dtype=np.uint64)
            h2 = np.zeros(n, dtype=np.uint64)
            np.add.at(h1, src, _mix(colour[dst], 1))
            np.add.at(h2, src, _mix(colour[dst], 2))
            new = r.copy()
            new[copies] = _ranks_within(place[copies], (r[copies], h1[copies], h2[copies]))
            if np.array_equal(new, r):
                return r
            r = new

    rank = refine(rank)
    component = None
    for _ in range(MAX_INDIVIDUALISED):
        key = np.lexsort((rank[copies], place[copies]))
        c = copies[key]
        tied = (place[c][1:] == place[c][:-1]) & (rank[c][1:] == rank[c][:-1])
        if not tied.any():
            break
        if component is None:
            graph = sp.csr_matrix((np.ones(len(src)), (src, dst)), shape=(n, n))
            component = connected_components(graph, directed=False)[1]
        at = int(np.flatnonzero(tied)[0])  # c[at] and c[at + 1] tie: the first tied cell
        cell = (place == place[c[at]]) & (rank == rank[c[at]])
        chosen = int(np.flatnonzero(cell)[0])  # first in the input among the tied
        in_tie = np.zeros(n, dtype=bool)
        in_tie[c[:-1][tied]] = True
        in_tie[c[1:][tied]] = True
        behind = (in_tie & (component != component[chosen])).astype(np.int64)
        if not behind[cell].any():  # the cell's copies are all in one component
            behind = cell.astype(np.int64)
            behind[chosen] = 0
        rank = rank.copy()
        rank[copies] = _ranks_within(place[copies], (rank[copies], behind[copies]))
        rank = refine(rank)
    return rank


def _outward(pos: np.ndarray, face: np.ndarray):
    """``face`` with every component wound outward (see :func:`canonical_mesh`),
    sorted, and the number of components reversed."""
    label = face_components(face, len(pos))
    out, reversed_components = [], 0
    for c in range(int(label.max()) + 1):
        part = face[label == c]
        used = pos[np.unique(part)]
        box = float(np.prod(used.max(axis=0) - used.min(axis=0)))
        volume = signed_volume(pos, part)
        if abs(volume) > FLAT_VOLUME * box:
            flip = volume < 0
        else:
            ahead, back = _sorted_faces(part).ravel(), _sorted_faces(part[:, [0, 2, 1]]).ravel()
            diff = np.flatnonzero(ahead != back)
            flip = bool(len(diff)) and back[diff[0]] < ahead[diff[0]]
        reversed_components += int(flip)
        out.append(part[:, [0, 2, 1]] if flip else part)
    return _sorted_faces(np.concatenate(out)), reversed_components


def _nonmanifold(face: np.ndarray, num_nodes: int) -> int:
    """Number of edges of ``face [F, 3]`` in more than two faces."""
    return int((mesh_edges(face, num_nodes)[2] > 2).sum()) if len(face) else 0


def _relabel(face, sorted_pos, order, starts):
    """Faces, positions and input-to-output map when the sorted vertices
    ``sorted_pos = pos[order]`` merge into runs that begin where ``starts``."""
    cid = np.cumsum(starts) - 1
    index = np.empty(len(order), dtype=np.int64)
    index[order] = cid
    f = index[face] if len(face) else face
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    return f, sorted_pos[starts], index


def _sorted_faces(face: np.ndarray) -> np.ndarray:
    """Every face rotated to start at its smallest vertex (the winding is kept), rows
    sorted."""
    shift = np.argmin(face, axis=1)
    face = face[np.arange(len(face))[:, None], (shift[:, None] + np.arange(3)) % 3]
    return face[np.lexsort(face.T[::-1])]
