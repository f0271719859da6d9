"""Elementary triangle-mesh quantities in plain numpy.

Shapes: ``pos`` is ``[N, 3]`` float, ``face`` is ``[F, 3]`` int (vertex
indices, counter-clockwise seen from the side the normal points to).
"""
from __future__ import annotations

import numpy as np


# Row-wise 3-vector products. numpy's cross, norm(axis=-1) and reductions over a
# length-3 axis cost several times more than these column formulas (the same
# operations in the same order, so the results are the same).

def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross(a, b)`` for ``[..., 3]`` arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    np.multiply(a1, b2, out=out[..., 0])
    out[..., 0] -= a2 * b1
    np.multiply(a2, b0, out=out[..., 1])
    out[..., 1] -= a0 * b2
    np.multiply(a0, b1, out=out[..., 2])
    out[..., 2] -= a1 * b0
    return out


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(a * b).sum(-1)`` for ``[..., 3]`` arrays."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def norm3(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(v, axis=-1)`` for ``[..., 3]`` arrays."""
    return np.sqrt(dot3(v, v))


def nonzero3(v: np.ndarray) -> np.ndarray:
    """``np.abs(v).sum(-1) > 0``: some component is not zero."""
    return (v[..., 0] != 0) | (v[..., 1] != 0) | (v[..., 2] != 0)


def face_normals(pos: np.ndarray, face: np.ndarray, normalize: bool = True) -> np.ndarray:
    """``(v1 - v0) x (v2 - v0)`` per face, ``[F, 3]``; its norm is twice the area."""
    p0, p1, p2 = pos[face[:, 0]], pos[face[:, 1]], pos[face[:, 2]]
    n = cross3(p1 - p0, p2 - p0)
    if normalize:
        norm = norm3(n)
        n /= np.where(norm > 0, norm, 1.0)[:, None]
    return n


def face_areas(pos: np.ndarray, face: np.ndarray) -> np.ndarray:
    """Triangle areas, ``[F]``."""
    return 0.5 * norm3(face_normals(pos, face, normalize=False))


def vertex_normals(pos: np.ndarray, face: np.ndarray, weighting: str = "area") -> np.ndarray:
    """Vertex normals, ``[N, 3]`` (zero for isolated vertices).

    ``weighting='area'`` sums the faces' area vectors, ``'uniform'`` their unit
    normals.
    """
    if weighting not in ("area", "uniform"):
        raise ValueError(f"weighting must be 'area' or 'uniform' (got {weighting!r})")
    n = face_normals(pos, face, normalize=weighting == "uniform")
    # One bincount over the corners in order c = 0, 1, 2 adds in the same order
    # as three np.add.at passes would, only faster.
    corner = face.T.ravel()
    out = np.stack([np.bincount(corner, weights=np.tile(n[:, d], 3), minlength=len(pos))
                    for d in range(3)], axis=1).astype(np.float64, copy=False)
    norm = norm3(out)
    out /= np.where(norm > 0, norm, 1.0)[:, None]
    return out


def vertex_masses(pos: np.ndarray, face: np.ndarray, num_nodes: int | None = None) -> np.ndarray:
    """Lumped barycentric mass ``a_i = sum_{f ∋ i} area_f / 3``, ``[N]``."""
    num_nodes = len(pos) if num_nodes is None else num_nodes
    area = face_areas(pos, face)
    return np.bincount(face.ravel(), weights=np.repeat(area / 3.0, 3), minlength=num_nodes)


def face_rows(face) -> np.ndarray:
    """Triangles as a contiguous int64 ``[F, 3]`` array, from ``[F, 3]`` or
    torch_geometric's ``[3, F]`` (numpy array, torch tensor or nested lists).

    Only a ``3 × 3`` array fits both layouts.  It is read by its type: a
    torch tensor in torch_geometric's ``[3, F]`` layout (the layout of
    ``data.face``), anything else as ``[F, 3]``.
    """
    is_tensor = hasattr(face, "detach")
    if is_tensor:
        face = face.detach().cpu().numpy()
    face = np.asarray(face)
    if face.ndim != 2 or 3 not in face.shape:
        raise ValueError(f"face must be [F, 3] or [3, F], got shape {list(face.shape)}")
    if face.size and face.dtype.kind not in "iu":
        raise TypeError(f"face must hold integer vertex indices (got dtype {face.dtype})")
    columns = face.shape[1] == 3 and not (is_tensor and face.shape[0] == 3)
    return np.ascontiguousarray(face if columns else face.T, dtype=np.int64)


def without_unused_vertices(pos: np.ndarray, face: np.ndarray):
    """``(pos [N', ...], face [F, 3], kept [N'])``: the mesh without the vertices in
    no face, renumbered in their order; ``kept`` are their original indices."""
    kept = np.unique(face)
    new_index = np.full(len(pos), -1, dtype=np.int64)
    new_index[kept] = np.arange(len(kept))
    return pos[kept], new_index[face], kept


def mesh_edges(face: np.ndarray, num_nodes: int | None = None):
    """Undirected edges and their face adjacency.

    Returns:
        edges ``[E, 2]`` (sorted pairs ``i < j``, lexicographic order),
        face_edge ``[F, 3]``: the edge opposite corner ``c`` of each face
        (edge ``(face[:, (c+1)%3], face[:, (c+2)%3])``),
        count ``[E]``: the number of faces on each edge.
    """
    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    if len(face) == 0:
        return (np.zeros((0, 2), dtype=np.int64), np.zeros((0, 3), dtype=np.int64),
                np.zeros(0, dtype=np.int64))
    n = int(face.max()) + 1 if num_nodes is None else int(num_nodes)
    a = face[:, [1, 2, 0]].ravel()
    b = face[:, [2, 0, 1]].ravel()
    # i * n + j orders pairs lexicographically; a 1-D unique is much faster than axis=0.
    key = np.minimum(a, b) * n + np.maximum(a, b)
    unique, inverse, count = np.unique(key, return_inverse=True, return_counts=True)
    edges = np.stack([unique // n, unique % n], axis=1)
    face_edge = inverse.reshape(-1, 3)
    return edges, face_edge, count


#: :func:`interior_face_pairs` finds the pairs arithmetically up to this many
#: corners (``3 F``; the sums stay exact integers in floating point), by a sort beyond.
EXACT_PAIRS_MAX = 2 ** 25


def interior_face_pairs(face_edge: np.ndarray, count: np.ndarray):
    """The two faces of every edge with exactly two, in O(F).

    Returns ``e_id [P]`` (those edges, ascending), ``f_pair [P, 2]`` and
    ``c_pair [P, 2]`` (each face and its corner opposite the edge), the two in
    the order of the flat index ``3 f + c`` (as a stable sort by edge gives).
    Per edge, the sum and the sum of squares of its two flat indices determine
    both; in floating point they are exact integers below 2^53 for up to
    :data:`EXACT_PAIRS_MAX` corners (larger meshes take a stable sort).
    """
    flat = face_edge.ravel()
    e_id = np.flatnonzero(count == 2)
    if flat.size <= EXACT_PAIRS_MAX:
        k = np.arange(flat.size, dtype=np.float64)
        s1 = np.bincount(flat, weights=k, minlength=len(count))[e_id]
        s2 = np.bincount(flat, weights=k * k, minlength=len(count))[e_id]
        d = np.sqrt(2.0 * s2 - s1 * s1)  # k2 - k1, exactly
        first = ((s1 - d) * 0.5).astype(np.int64)
        second = ((s1 + d) * 0.5).astype(np.int64)
    else:
        interior = np.flatnonzero(count[flat] == 2)
        order = interior[np.argsort(flat[interior], kind="stable")].reshape(-1, 2)
        first, second = order[:, 0], order[:, 1]
    f_pair = np.stack([first // 3, second // 3], axis=1)
    c_pair = np.stack([first % 3, second % 3], axis=1)
    return e_id, f_pair, c_pair


def signed_dihedral_angles(pos: np.ndarray, face: np.ndarray, edges: np.ndarray,
                           face_edge: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Signed dihedral angle ``beta_e`` per edge, ``[E]``.

    ``beta_e`` is the angle between the normals of the two faces on ``e``:
    positive where the surface is convex (seen from the normals' side),
    negative where it is concave, and 0 on edges that do not have exactly two
    faces (boundary and non-manifold edges carry no curvature information),
    on edges whose two faces are oriented inconsistently (they traverse the
    edge in the same direction, so the sign would be meaningless: such an
    edge is treated as a cut) and on edges next to a zero-area face.
    The angle is ``atan2(|n1 x n2|, n1 . n2)``, accurate also for nearly flat
    edges (``arccos`` of the dot product loses half the digits there).
    """
    num_edges = len(edges)
    normals = face_normals(pos, face)
    # The two faces of each interior edge, and the corner opposite it in each.
    e_id, f_pair, c_pair = interior_face_pairs(face_edge, count)
    f1, f2 = f_pair[:, 0], f_pair[:, 1]
    n1, n2 = normals[f1], normals[f2]
    angle = np.arctan2(norm3(cross3(n1, n2)), dot3(n1, n2))
    # Convex when the far vertex of face 2 lies below the plane of face 1.
    far = pos[face[f2, c_pair[:, 1]]]
    on_edge = pos[edges[e_id, 0]]
    side = dot3(far - on_edge, n1)
    signed = np.where(side > 0, -angle, angle)
    # Coherent neighbours run the shared edge in opposite directions.
    coherent = face[f1, (c_pair[:, 0] + 1) % 3] != face[f2, (c_pair[:, 1] + 1) % 3]
    has_normals = nonzero3(n1) & nonzero3(n2)
    beta = np.zeros(num_edges)
    beta[e_id] = np.where(coherent & has_normals, signed, 0.0)
    return beta


def directed_pattern(edges: np.ndarray, num_nodes: int):
    """Directed edges plus self-loops, sorted by target then source.

    ``edges [E, 2]`` as :func:`mesh_edges` gives them (``i < j``). Returns
    ``index [2, 2 E + N]`` (rows: source, target) and the positions in it of
    ``(target, source) = (i, j)`` and of ``(j, i)`` per edge (``[E]`` each) and
    of each vertex's loop (``[N]``). As a CSR matrix (rows the targets) it is
    the pattern of ``A + I`` with sorted column indices.
    """
    n = np.int64(num_nodes)
    i, j = edges[:, 0].astype(np.int64), edges[:, 1].astype(np.int64)
    loops = np.arange(num_nodes, dtype=np.int64)
    key = np.concatenate([i * n + j, j * n + i, loops * (n + 1)])  # target * N + source
    order = np.argsort(key)
    position = np.empty_like(order)
    position[order] = np.arange(len(order))
    key = key[order]
    tgt = key // n
    index = np.stack([key - tgt * n, tgt])
    num_edges = len(edges)
    return index, position[:num_edges], position[num_edges:2 * num_edges], position[2 * num_edges:]


def pattern_csr(index: np.ndarray, num_nodes: int, data: np.ndarray | None = None):
    """``(indptr, indices)`` of :func:`directed_pattern`'s ``index`` as CSR (rows = targets),
    or the ``scipy.sparse.csr_matrix`` itself when ``data`` is given."""
    itype = np.int32 if max(num_nodes, index.shape[1]) < 2 ** 31 - 1 else np.int64
    indptr = np.zeros(num_nodes + 1, dtype=itype)
    np.cumsum(np.bincount(index[1], minlength=num_nodes), out=indptr[1:])
    indices = index[0].astype(itype)
    if data is None:
        return indptr, indices
    import scipy.sparse as sp

    return sp.csr_matrix((data, indices, indptr), shape=(num_nodes, num_nodes))


def vertex_adjacency(edges: np.ndarray, num_nodes: int):
    """Symmetric vertex adjacency as a scipy CSR matrix of ones, ``[N, N]``."""
    import scipy.sparse as sp

    i = np.concatenate([edges[:, 0], edges[:, 1]])
    j = np.concatenate([edges[:, 1], edges[:, 0]])
    return sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(num_nodes, num_nodes))


#: :func:`sym3_eigh` hands a matrix to LAPACK where its eigenvectors are
#: ill-conditioned, so that it returns what LAPACK does there (any basis of a
#: repeated eigenvalue's eigenspace is correct, but callers such as the
#: ``'released'`` directions on a cylinder depend on which): where the
#: eigenvalue spread ``p = sqrt(tr(B^2) / 6)`` (``B`` the traceless part) is
#: below ``SYM3_SPREAD_MIN`` times the largest entry (a multiple of the
#: identity), where two eigenvalues are closer than ``SYM3_GAP_MIN * p``, and
#: for exactly diagonal, zero or non-finite matrices. Elsewhere the two agree
#: to round-off over these thresholds (about 1e-10).
SYM3_SPREAD_MIN = 1e-6
SYM3_GAP_MIN = 1e-6
#: Rows per block: small enough for the temporaries to stay in cache.
SYM3_BLOCK = 4096


def sym3_eigh(a: np.ndarray):
    """Batched ``np.linalg.eigh`` for symmetric 3x3 matrices, in closed form.

    ``a`` is ``[M, 3, 3]`` (its lower triangle is read, as LAPACK's default);
    returns ``(w [M, 3] ascending, v [M, 3, 3])`` with ``a v[:, :, k] = w[:, k]
    v[:, :, k]``, like :func:`numpy.linalg.eigh` (eigenvector signs may
    differ), several times faster than the batched LAPACK call and as
    accurate: eigenvalues to round-off times ``max |a_ij|``, eigenvectors to
    round-off over the relative gap.

    Per matrix, scaled by its largest entry ``s`` and shifted by ``q = tr / 3``
    (``B = a / s - q I``, spread ``p = sqrt(tr(B^2) / 6)``), the eigenvalues
    of ``B / p`` are ``2 cos(phi + 2 pi k / 3)``, ``phi = arccos(det(B / p) /
    2) / 3``. The one farthest from the other two (the largest where ``det >=
    0``, else the smallest; its gap is at least ``sqrt(3) p``) is well
    conditioned, and so is its eigenvector: the longest cross product of two
    rows of ``B / p - beta I``. The other two eigenpairs come from the 2x2
    matrix in the plane orthogonal to it, which stays accurate where they are
    close or equal (the trigonometric formula alone loses half the digits
    there). Matrices flagged by :data:`SYM3_SPREAD_MIN` (near multiples of the
    identity, exactly diagonal, zero or not finite) go to
    :func:`numpy.linalg.eigh`.
    """
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 3 or a.shape[1:] != (3, 3):
        raise ValueError(f"a must have shape [M, 3, 3] (got {list(a.shape)})")
    return sym3_eigh_lower(a.reshape(len(a), 9)[:, [0, 3, 4, 6, 7, 8]])


#: (row, column) of the six stored entries of a symmetric 3x3 matrix's lower
#: triangle, in the order :func:`sym3_eigh_lower` takes them.
SYM3_LOWER = ((0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2))


def sym3_eigh_lower(lower: np.ndarray):
    """:func:`sym3_eigh` from lower triangles ``[M, 6]``: ``(a00, a10, a11, a20, a21, a22)``."""
    lower = np.asarray(lower, dtype=np.float64)
    m = len(lower)
    w = np.empty((m, 3))
    vec = np.empty((m, 3, 3))
    hard = []
    for start in range(0, m, SYM3_BLOCK):
        stop = min(start + SYM3_BLOCK, m)
        w_b, vec_b, hard_b = _sym3_eigh_block(lower[start:stop].T)
        w[start:stop] = w_b.T
        vec[start:stop] = vec_b.transpose(2, 0, 1)
        hard.append(start + hard_b)
    hard = np.concatenate(hard) if hard else np.zeros(0, dtype=np.int64)
    if len(hard):
        full = lower[hard][:, [0, 1, 3, 1, 2, 4, 3, 4, 5]].reshape(-1, 3, 3)
        w[hard], vec[hard] = np.linalg.eigh(full)
    return w, vec


def _sym3_eigh_block(lower: np.ndarray):
    """:func:`sym3_eigh` on a block ``[6, m]``: ``(w [3, m], vec [3, 3, m], LAPACK's rows)``."""
    m = lower.shape[1]
    scale = np.abs(lower).max(axis=0)
    with np.errstate(all="ignore"):
        good = (scale > 0) & np.isfinite(scale)
        x00, x10, x11, x20, x21, x22 = lower * (1.0 / np.where(good, scale, 1.0))
        q = (x00 + x11 + x22) * (1.0 / 3.0)
        b00, b11, b22 = x00 - q, x11 - q, x22 - q
        off = x10 * x10 + x20 * x20 + x21 * x21
        p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) * (1.0 / 6.0))
    hard = ~(good & (off > 0) & (p >= SYM3_SPREAD_MIN))
    if hard.any():  # rare: those rows are solved by LAPACK at the end; a placeholder here
        scale = np.where(hard, 1.0, scale)
        p[hard], q[hard] = 1.0, 0.0
        for x in (x10, x20, x21):
            x[hard] = 0.0
        b00[hard], b11[hard], b22[hard] = -1.0, 0.0, 1.0
    ip = 1.0 / p
    b00, b11, b22, b10, b20, b21 = b00 * ip, b11 * ip, b22 * ip, x10 * ip, x20 * ip, x21 * ip
    half_det = 0.5 * (b00 * (b11 * b22 - b21 * b21) - b10 * (b10 * b22 - b21 * b20)
                      + b20 * (b10 * b21 - b11 * b20))
    top = half_det >= 0  # the isolated eigenvalue is the largest, else the smallest
    # phi in [0, pi/3]; +2 pi/3 gives the smallest eigenvalue.
    beta = 2.0 * np.cos(np.arccos(np.clip(half_det, -1.0, 1.0)) * (1.0 / 3.0)
                        + (2.0 * np.pi / 3.0) * ~top)

    # Its eigenvector: the longest cross product of two rows of B/p - beta I.
    d0, d1, d2 = b00 - beta, b11 - beta, b22 - beta
    c01 = (b10 * b21 - b20 * d1, b20 * b10 - d0 * b21, d0 * d1 - b10 * b10)  # rows 0 x 1
    c02 = (b10 * d2 - b20 * b21, b20 * b20 - d0 * d2, d0 * b21 - b10 * b20)  # rows 0 x 2
    c12 = (d1 * d2 - b21 * b21, b21 * b20 - b10 * d2, b10 * b21 - d1 * b20)  # rows 1 x 2
    n01 = c01[0] * c01[0] + c01[1] * c01[1] + c01[2] * c01[2]
    n02 = c02[0] * c02[0] + c02[1] * c02[1] + c02[2] * c02[2]
    n12 = c12[0] * c12[0] + c12[1] * c12[1] + c12[2] * c12[2]
    # Exact selection with 0/1 weights (all values are finite here).
    g02 = n02 > n01
    g12 = n12 > np.maximum(n01, n02)
    f12 = g12.astype(np.float64)
    f02 = (g02 & ~g12).astype(np.float64)
    f01 = 1.0 - f02 - f12
    inv_norm = 1.0 / np.sqrt(f01 * n01 + f02 * n02 + f12 * n12)
    w0, w1, w2 = ((f01 * k01 + f02 * k02 + f12 * k12) * inv_norm
                  for k01, k02, k12 in zip(c01, c02, c12))

    # Orthonormal (u, v) spanning the plane orthogonal to w.
    f0 = (np.abs(w0) > np.abs(w1)).astype(np.float64)
    f1 = 1.0 - f0
    inv_u = 1.0 / np.sqrt(f0 * (w0 * w0) + f1 * (w1 * w1) + w2 * w2)
    u0 = (-f0 * inv_u) * w2
    u1 = (f1 * inv_u) * w2
    u2 = (f0 * w0 - f1 * w1) * inv_u
    v0, v1, v2 = w1 * u2 - w2 * u1, w2 * u0 - w0 * u2, w0 * u1 - w1 * u0
    # The 2x2 matrix [[u'Bu, u'Bv], [u'Bv, v'Bv]] of B/p in that plane.
    bu0 = b00 * u0 + b10 * u1 + b20 * u2
    bu1 = b10 * u0 + b11 * u1 + b21 * u2
    bu2 = b20 * u0 + b21 * u1 + b22 * u2
    cuu = u0 * bu0 + u1 * bu1 + u2 * bu2
    cuv = v0 * bu0 + v1 * bu1 + v2 * bu2
    cvv = (v0 * (b00 * v0 + b10 * v1 + b20 * v2) + v1 * (b10 * v0 + b11 * v1 + b21 * v2)
           + v2 * (b20 * v0 + b21 * v1 + b22 * v2))
    mean = 0.5 * (cuu + cvv)
    half = 0.5 * (cuu - cvv)
    rad = np.sqrt(half * half + cuv * cuv)
    hard |= rad < 0.5 * SYM3_GAP_MIN  # the other two (nearly) coincide: LAPACK's basis
    # Eigenvector of mean + rad in (u, v) coordinates: (rad + half, cuv) where
    # half >= 0, else (cuv, rad - half) (the longer of the two); (1, 0) if they are equal.
    fp = (half >= 0).astype(np.float64)
    fn = 1.0 - fp
    longer = rad + np.abs(half)
    x_ = fp * longer + fn * cuv
    y_ = fp * cuv + fn * longer
    n_ = np.sqrt(x_ * x_ + y_ * y_)
    same = n_ == 0
    if same.any():
        x_[same], n_[same] = 1.0, 1.0
    inv_n = 1.0 / n_
    ct, st = x_ * inv_n, y_ * inv_n
    hi = (ct * u0 + st * v0, ct * u1 + st * v1, ct * u2 + st * v2)  # eigenvalue mean + rad
    lo = (ct * v0 - st * u0, ct * v1 - st * u1, ct * v2 - st * u2)  # eigenvalue mean - rad

    # Ascending order: (lo, hi, w) where the isolated one is the largest, else (w, lo, hi).
    ft = top.astype(np.float64)
    fb = 1.0 - ft
    sp_ = scale * p
    qs = q * scale
    e_lo, e_hi, e_iso = qs + sp_ * (mean - rad), qs + sp_ * (mean + rad), qs + sp_ * beta
    w = np.empty((3, m))
    w[0] = ft * e_lo + fb * e_iso
    w[1] = ft * e_hi + fb * e_lo
    w[2] = ft * e_iso + fb * e_hi
    vec = np.empty((3, 3, m))
    for i, (wi, li, hi_i) in enumerate(zip((w0, w1, w2), lo, hi)):
        vec[i, 0] = ft * li + fb * wi
        vec[i, 1] = ft * hi_i + fb * li
        vec[i, 2] = ft * wi + fb * hi_i
    return w, vec, np.flatnonzero(hard)
