r"""Isotropic remeshing and closest-point maps between triangle meshes (numpy/scipy).

Shapes: ``pos`` is ``[N, 3]`` float, ``face`` is ``[F, 3]`` int, as in
:mod:`torch_acs.geometry.mesh`.

Why remesh at all: the normalised operator a Chebyshev filter is built from
depends on valence, triangle shapes and resolution, and ``K`` Chebyshev terms
reach ``K`` edge hops, whose geodesic radius scales with the edge length. A
network trained on one fixed triangulation (the FAUST registrations) learns
that triangulation. Remeshing every input to an isotropic mesh with the same
edge length relative to :math:`\sqrt{\text{area}}` removes most of that
dependence: train and test meshes then share valence statistics, triangle
shapes and density, whatever their original connectivity.

Remesher: :func:`isotropic_remesh` calls ``gpytoolbox.remesh_botsch`` (Botsch
and Kobbelt's split / collapse / flip / tangential-smoothing loop with
projection onto the input surface). Measured on one core (idle machine)
against pymeshlab's ``meshing_isotropic_explicit_remeshing`` (same absolute
target length, 5 and 10 iterations), on the FAUST registration ``tr_reg_080``
(6890 vertices, dense hands and face, edge length std/mean 0.62) and on the
independently remeshed FAUST_r ``tr_reg_080`` (5000 vertices, 0.49):

=====================  ==============  ====================  ===================
library                s / mesh        edge std / mean out   vertex count
=====================  ==============  ====================  ===================
gpytoolbox 0.3.8       0.35-0.9        0.12                  predictable: 0.96-1.02
                                                             x target (1k-5k)
pymeshlab 2025.7       0.9-2.2         0.36-0.52             1.3-1.7 x the
                                                             gpytoolbox count
=====================  ==============  ====================  ===================

Both returned closed, manifold, genus-0 meshes on both inputs. gpytoolbox is
2-3x faster, its edges are far more uniform (pymeshlab kept much of the
registrations' density contrast, which is exactly what must go) and the vertex
count follows the target, so it is the one used. :class:`RemeshTransform
<torch_acs.transforms.remesh.RemeshTransform>` (remesh plus the two
closest-point maps) takes about 2.4 s per FAUST mesh at 4000 vertices.
"""
from __future__ import annotations

import functools
import hashlib
import warnings
from pathlib import Path
from typing import Optional, Tuple, Union

import numpy as np
from scipy.spatial import cKDTree

from .mesh import face_areas, mesh_edges
from .validation import check_finite_positions

__all__ = ["RemeshError", "REMESH_TIMEOUT", "REMESH_CACHE_VERSION", "isotropic_remesh",
           "resolution_edge_length", "closest_point_map", "closest_points",
           "point_triangle_barycentric", "carry_labels", "interpolate_values", "edge_lengths"]

#: Area of an equilateral triangulation per vertex is ``sqrt(3)/2 h^2``
#: (``F ~ 2 N`` triangles of area ``sqrt(3)/4 h^2``) on a closed mesh.
_AREA_PER_VERTEX = np.sqrt(3.0) / 2.0
#: Calibration of :func:`resolution_edge_length` for ``remesh_botsch``: its
#: triangles are not all equilateral, and with this factor the output vertex
#: count over the target was 0.96-1.02 on an icosphere, a FAUST registration and
#: a FAUST_r mesh for targets of 1000-5000.
BOTSCH_LENGTH_FACTOR = 0.97


def _gpytoolbox():
    try:
        import gpytoolbox
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError("isotropic_remesh needs the PyPI package 'gpytoolbox' "
                          "(pip install gpytoolbox)") from err
    return gpytoolbox


def _as_mesh(pos, face) -> Tuple[np.ndarray, np.ndarray]:
    pos = np.ascontiguousarray(np.asarray(pos, dtype=np.float64))
    face = np.ascontiguousarray(np.asarray(face, dtype=np.int64))
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos must be [N, 3] (got {list(pos.shape)})")
    check_finite_positions(pos)
    if face.ndim != 2 or face.shape[1] != 3:
        raise ValueError(f"face must be [F, 3] (got {list(face.shape)})")
    if len(face) and (face.min() < 0 or face.max() >= len(pos)):
        raise ValueError("face holds vertex indices out of range")
    return pos, face


def edge_lengths(pos: np.ndarray, face: np.ndarray) -> np.ndarray:
    """Lengths of the undirected edges of ``face [F, 3]``, ``[E]``."""
    e = np.concatenate([face[:, [0, 1]], face[:, [1, 2]], face[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    return np.linalg.norm(pos[e[:, 0]] - pos[e[:, 1]], axis=1)


def resolution_edge_length(pos: np.ndarray, face: np.ndarray, target_vertices: int) -> float:
    r"""Edge length ``h`` for which an isotropic remesh of ``(pos [N, 3], face [F, 3])``
    has about ``target_vertices`` vertices:
    :math:`h = c \sqrt{2 A / (\sqrt{3}\, n)}`, ``A`` the surface area, ``n`` the
    target and ``c`` = :data:`BOTSCH_LENGTH_FACTOR`. Proportional to
    :math:`\sqrt{A}`, so the same ``target_vertices`` gives every mesh the same
    density relative to its size.
    """
    if target_vertices < 4:
        raise ValueError(f"target_vertices must be >= 4 (got {target_vertices})")
    pos, face = _as_mesh(pos, face)
    area = float(face_areas(pos, face).sum())
    if not area > 0:
        raise ValueError("the mesh has zero area")
    return BOTSCH_LENGTH_FACTOR * float(np.sqrt(area / (_AREA_PER_VERTEX * target_vertices)))


def isotropic_remesh(pos: np.ndarray, face: np.ndarray, target_edge: float,
                     iterations: int = 10, seed: Optional[int] = None,
                     jitter: float = 0.0, fallback: bool = True,
                     cache_dir: Optional[Union[str, Path]] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Isotropic remesh of ``(pos [N, 3], face [F, 3])`` to edge length ``target_edge``.

    ``gpytoolbox.remesh_botsch`` with projection onto the input surface (see
    the module docstring for why this library). Its result is deterministic
    for a given input. With ``jitter > 0`` every output vertex is then moved by
    a random displacement (Gaussian, std ``jitter * target_edge`` per
    coordinate) and projected back onto the input surface with
    :func:`closest_points` (same connectivity, other vertex placement and
    triangle shapes, geometry unchanged), so that ``seed`` selects one of many
    discretisations of the same surface (augmentation; keep ``jitter`` below
    about 0.3 so that triangles do not fold). ``seed`` is only used when
    ``jitter > 0``.

    Fallback: ``remesh_botsch`` can loop without end or abort on some inputs
    (SCAPE ``mesh016``, a clean closed manifold, hangs with 3-10 iterations
    and target lengths 0.95-1.05 times the one for 4000 vertices), yet
    finishes a single iteration in about a second. With ``fallback=True`` a
    failed run (a :class:`RemeshError`) is redone one iteration per call, each
    call on the previous result under its own time limit, up to
    ``iterations`` calls or the first failing one, and the vertices are then
    projected onto the input surface (:func:`closest_points`); a
    :class:`~torch_acs.geometry.validation.MeshWarning` says so. On
    ``mesh016`` this gives 4038 vertices for a target of 4000 with edge length
    std/mean 0.12, as on meshes that need no fallback. If the first single
    iteration fails too, the :class:`RemeshError` is raised. Zero-area and
    repeated faces of the result (the fallback can leave a few) are dropped,
    with the vertices they leave in no face.

    Cache: with ``cache_dir`` set, the remesh before the jitter (the costly,
    deterministic part: seconds per mesh, minutes when the fallback runs) is
    stored there as an ``.npz`` file named by a hash of the input arrays,
    ``target_edge``, ``iterations``, ``fallback``, the gpytoolbox version and
    :data:`REMESH_CACHE_VERSION`, and read back by any later call with the same
    values (the jitter is applied afresh). A file that cannot be read, or does not
    hold a valid mesh, is recomputed and replaced with a
    :class:`~torch_acs.geometry.validation.MeshWarning`; a folder that cannot be
    written gives a warning and the uncached result. Failures
    (:class:`RemeshError`) are not cached. The fallback's warning is given only
    by the call that computed the remesh.

    Returns ``(pos' [N', 3] float64, face' [F', 3] int64)``.
    """
    pos, face = _as_mesh(pos, face)
    if not (np.isfinite(target_edge) and target_edge > 0):
        raise ValueError(f"target_edge must be a positive number (got {target_edge})")
    if int(iterations) != iterations or iterations < 1:
        raise ValueError(f"iterations must be a positive integer (got {iterations})")
    _gpytoolbox()  # a clear ImportError here, not in the child process
    path = (None if cache_dir is None
            else _remesh_cache_path(Path(cache_dir), pos, face, target_edge, iterations,
                                    fallback))
    cached = None if path is None else _read_cached_remesh(path)
    if cached is not None:
        new_pos, new_face = cached
    else:
        new_pos, new_face = _remesh_without_jitter(pos, face, float(target_edge),
                                                   int(iterations), fallback)
        if path is not None:
            _write_cached_remesh(path, new_pos, new_face)
    if jitter > 0:
        rng = np.random.default_rng(seed)
        moved = new_pos + rng.normal(scale=jitter * target_edge, size=new_pos.shape)
        new_pos, _, _ = closest_points(pos, face, moved)
    return new_pos, new_face


def _remesh_without_jitter(pos: np.ndarray, face: np.ndarray, target_edge: float,
                           iterations: int, fallback: bool) -> Tuple[np.ndarray, np.ndarray]:
    """:func:`isotropic_remesh` up to its jitter (the part that the cache holds)."""
    try:
        new_pos, new_face = _guarded_botsch(pos, face, target_edge, iterations)
    except RemeshError as error:
        if not fallback:
            raise
        new_pos, new_face = _stepwise_botsch(pos, face, target_edge, iterations, error)
    new_pos, new_face = _without_degenerate_faces(new_pos, new_face)
    if len(new_face) == 0:
        raise RemeshError(f"isotropic remeshing of a mesh with {len(pos)} vertices and "
                          f"{len(face)} faces (target edge {target_edge:.4g}) left no "
                          f"triangle of non-zero area (a mesh of many tiny pieces, e.g. "
                          f"unwelded triangles, can do this)")
    return new_pos, new_face


#: Part of every remesh cache key: raise it when the remesh of a given input
#: changes (the remesher's call, the fallback, the clean-up of its output), so
#: that files written before are not read.
REMESH_CACHE_VERSION = 1


@functools.lru_cache(maxsize=None)
def _remesher_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("gpytoolbox")
    except PackageNotFoundError:  # pragma: no cover - an unpackaged checkout
        return "unknown"


def _remesh_cache_path(cache_dir: Path, pos: np.ndarray, face: np.ndarray, target_edge: float,
                       iterations: int, fallback: bool) -> Path:
    key = hashlib.sha1(f"isotropic_remesh/{REMESH_CACHE_VERSION} gpytoolbox={_remesher_version()} "
                       f"target_edge={float(target_edge)!r} iterations={int(iterations)} "
                       f"fallback={bool(fallback)}".encode())
    for arr in (pos, face):
        key.update(f"{arr.dtype}{arr.shape}".encode())
        key.update(arr.tobytes())
    return cache_dir / f"{key.hexdigest()}.npz"


def _read_cached_remesh(path: Path) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """The remesh stored at ``path``, or None if there is none or it is unusable
    (then with a warning, and the caller recomputes it and overwrites the file)."""
    from torch_acs.utils.files import read_cached_arrays

    from .validation import MeshWarning

    def check(new_pos, new_face):
        if new_pos.dtype.kind != "f" or new_face.dtype.kind not in "iu":
            raise ValueError(f"dtypes {new_pos.dtype} / {new_face.dtype}")
        _as_mesh(new_pos, new_face)  # shapes, finite positions, index range
        if not len(new_face):
            raise ValueError("no faces")

    cached = read_cached_arrays(path, ("pos", "face"), check, "remesh", MeshWarning)
    if cached is None:
        return None
    return (np.ascontiguousarray(cached[0], dtype=np.float64),
            np.ascontiguousarray(cached[1], dtype=np.int64))


def _write_cached_remesh(path: Path, pos: np.ndarray, face: np.ndarray) -> None:
    from torch_acs.utils.files import write_cached_arrays

    from .validation import MeshWarning

    write_cached_arrays(path, {"pos": pos, "face": face}, "remesh", MeshWarning)


def _without_degenerate_faces(pos: np.ndarray, face: np.ndarray):
    """The remesher's output less its zero-area and repeated faces (its fallback
    can leave some) and the vertices they leave in no face; unchanged if it has none."""
    from .mesh import without_unused_vertices
    from .validation import clean_mesh

    if len(face) == 0:
        return pos, face
    cleaned = clean_mesh(pos, face, reorient=False, warn=False)
    if len(cleaned.kept) == len(face) and cleaned.active.all():
        return pos, face
    return without_unused_vertices(pos, cleaned.face)[:2]


class RemeshError(RuntimeError):
    """The remesher failed on a mesh (it crashed, hung or returned no triangles)."""


#: Seconds a remesh may take before it counts as hung: ``base + per_face * F``
#: (a FAUST mesh takes about 1 s; SCAPE's mesh016 made ``remesh_botsch`` loop
#: for minutes, or abort with ``std::bad_alloc`` when its target was jittered).
REMESH_TIMEOUT = (60.0, 1e-3)
#: Fraction of :data:`REMESH_TIMEOUT` allowed to each single-iteration call of
#: the fallback (one iteration on a 25k-face mesh takes about 1 s).
STEP_TIMEOUT_FRACTION = 0.25


def _botsch_child(conn, pos, face, target_edge, iterations):
    import faulthandler
    import sys

    import gpytoolbox as gp

    faulthandler.disable()  # a crash here is the parent's RemeshError, not a dump in its log
    try:
        new_pos, new_face = gp.remesh_botsch(pos, face.astype(np.int32), i=iterations,
                                             h=target_edge, project=True)
    except Exception:  # refused: the parent's RemeshError says why; no child traceback
        sys.exit(1)
    conn.send((np.asarray(new_pos, dtype=np.float64), np.asarray(new_face, dtype=np.int64)))
    conn.close()


def _guarded_botsch(pos, face, target_edge, iterations, time_fraction=1.0):
    """``remesh_botsch`` in a forked child process, so that a crash (it can abort
    the whole process from C++) or an endless loop becomes a :class:`RemeshError`
    (time limit: ``time_fraction`` times :data:`REMESH_TIMEOUT`)."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_botsch_child, args=(child, pos, face, target_edge, iterations),
                       daemon=True)
    proc.start()
    child.close()
    timeout = time_fraction * (REMESH_TIMEOUT[0] + REMESH_TIMEOUT[1] * len(face))
    result = None
    try:
        if parent.poll(timeout):
            result = parent.recv()
    except EOFError:  # the child died before sending
        result = None
    finally:
        proc.join(1.0)
        if proc.is_alive():
            proc.kill()
            proc.join()
    if result is None:
        why = (f"did not finish within {timeout:.0f} s" if proc.exitcode in (None, -9)
               else f"crashed (exit code {proc.exitcode})")
        shared = int((mesh_edges(face)[2] > 2).sum())  # edges in more than two faces
        cause = (f"it has {shared} non-manifold edges (shared by more than two faces), which "
                 f"the remesher refuses" if shared else
                 "self-intersecting or touching parts can cause this")
        raise RemeshError(f"isotropic remeshing (gpytoolbox.remesh_botsch) {why} on a mesh "
                          f"with {len(pos)} vertices and {len(face)} faces (target edge "
                          f"{target_edge:.4g}); {cause}: repair the mesh, or use it without "
                          f"remeshing")
    new_pos, new_face = result
    if len(new_face) == 0:
        raise RemeshError("isotropic remeshing returned no triangles")
    return new_pos, new_face


def _stepwise_botsch(pos, face, target_edge, iterations, error):
    """The fallback of :func:`isotropic_remesh`: one ``remesh_botsch`` iteration per
    guarded call, each on the previous result, then a projection onto the input."""
    from .validation import MeshWarning

    cur_pos, cur_face = pos, face
    done = 0
    for _ in range(iterations):
        try:
            cur_pos, cur_face = _guarded_botsch(cur_pos, cur_face, target_edge, 1,
                                                time_fraction=STEP_TIMEOUT_FRACTION)
        except RemeshError as step_error:
            if done == 0:
                raise RemeshError(f"{error}; redone one iteration at a time, the first "
                                  f"iteration failed too ({step_error})") from step_error
            break
        done += 1
    warnings.warn(f"{error}; redone one iteration per call instead: {done} of {iterations} "
                  f"iterations, {len(cur_pos)} vertices", MeshWarning, stacklevel=3)
    projected, _, _ = closest_points(pos, face, cur_pos)
    return projected, cur_face


# --------------------------------------------------------------------------- closest points
def point_triangle_barycentric(p: np.ndarray, a: np.ndarray, b: np.ndarray,
                               c: np.ndarray) -> np.ndarray:
    """Barycentric coordinates ``[M, 3]`` of the point of triangle ``(a, b, c)`` closest
    to ``p`` (all ``[M, 3]``), by the Voronoi-region case analysis of the triangle
    (vertex, edge or interior region). Coordinates are ``>= 0`` and sum to 1.
    Degenerate triangles fall back to the best of their edges' projections.
    """
    ab, ac, ap = b - a, c - a, p - a
    bp, cp = p - b, p - c

    def dot(u, v):
        return np.einsum("ij,ij->i", u, v)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    m = len(p)
    out = np.empty((m, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        # Interior (default), then the regions in reverse order of precedence, so
        # that the first matching region of the case analysis wins.
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
        out[:] = np.stack([1.0 - v - w, v, w], axis=1)
        bad = ~np.isfinite(out).all(axis=1) | (denom <= 0)
        cases = []
        # edge BC
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        cases.append(((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
                      np.stack([np.zeros(m), 1.0 - t, t], axis=1)))
        # vertex C
        cases.append(((d6 >= 0) & (d5 <= d6), np.tile([0.0, 0.0, 1.0], (m, 1))))
        # edge AC
        t = d2 / (d2 - d6)
        cases.append(((vb <= 0) & (d2 >= 0) & (d6 <= 0),
                      np.stack([1.0 - t, np.zeros(m), t], axis=1)))
        # edge AB
        t = d1 / (d1 - d3)
        cases.append(((vc <= 0) & (d1 >= 0) & (d3 <= 0),
                      np.stack([1.0 - t, t, np.zeros(m)], axis=1)))
        # vertex B
        cases.append(((d3 >= 0) & (d4 <= d3), np.tile([0.0, 1.0, 0.0], (m, 1))))
        # vertex A
        cases.append(((d1 <= 0) & (d2 <= 0), np.tile([1.0, 0.0, 0.0], (m, 1))))
        for mask, value in cases:
            mask = mask & np.isfinite(value).all(axis=1)
            out[mask] = value[mask]
            bad &= ~mask
    if bad.any():
        out[bad] = _degenerate_barycentric(p[bad], a[bad], b[bad], c[bad])
    np.clip(out, 0.0, 1.0, out=out)
    out /= out.sum(axis=1, keepdims=True)
    return out


def _segment_t(p, a, b):
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    t = np.einsum("ij,ij->i", p - a, d) / np.where(dd > 0, dd, 1.0)
    return np.clip(np.where(dd > 0, t, 0.0), 0.0, 1.0)


def _degenerate_barycentric(p, a, b, c):
    best = np.full(len(p), np.inf)
    out = np.zeros((len(p), 3))
    for i, j in ((0, 1), (1, 2), (2, 0)):
        corners = (a, b, c)
        t = _segment_t(p, corners[i], corners[j])
        q = corners[i] + t[:, None] * (corners[j] - corners[i])
        dist = np.linalg.norm(p - q, axis=1)
        better = dist < best
        best[better] = dist[better]
        row = np.zeros((better.sum(), 3))
        row[:, i] = 1.0 - t[better]
        row[:, j] = t[better]
        out[better] = row
    return out


def closest_points(src_pos: np.ndarray, src_face: np.ndarray, query_points: np.ndarray,
                   k: int = 8):
    """Exact closest points of a triangle mesh ``(src_pos [N, 3], src_face [F, 3])`` to
    ``query_points [Q, 3]``.

    Candidates are the ``k`` faces with the nearest centroids (scipy
    ``cKDTree``); each is projected exactly
    (:func:`point_triangle_barycentric`). A face outside the candidates can only
    be closer if its centroid lies within ``best + R`` of the query (``R`` the
    largest centroid-to-corner distance of the faces searched), so queries for
    which the ``k``-th candidate centroid is nearer than that are redone with
    twice as many candidates until the bound holds: the answer is exact, not
    heuristic. So that a few large faces (the caps of closed holes, say) do not
    make ``R`` large for all, the faces are searched in groups by size: those
    up to :data:`LARGE_FACE_FACTOR` times the median radius of the faces not
    yet searched, then the rest the same way, keeping the nearest point.

    Returns ``(points [Q, 3], face_index [Q] int64, barycentric [Q, 3])``.
    """
    src_pos, src_face = _as_mesh(src_pos, src_face)
    query = np.ascontiguousarray(np.asarray(query_points, dtype=np.float64))
    if query.ndim != 2 or query.shape[1] != 3:
        raise ValueError(f"query_points must be [Q, 3] (got {list(query.shape)})")
    if len(src_face) == 0:
        raise ValueError("the source mesh has no faces")
    tri = src_pos[src_face]  # [F, 3, 3]
    if not (np.isfinite(tri).all() and np.isfinite(query).all()):
        raise ValueError("closest_points: the mesh's vertices and the query points must be "
                         "finite (found NaN or inf)")
    centroid = tri.mean(axis=1)
    face_radius = np.linalg.norm(tri - centroid[:, None], axis=2).max(axis=1)
    best = np.full(len(query), np.inf)
    face_index = np.zeros(len(query), dtype=np.int64)
    bary = np.zeros((len(query), 3))
    remaining = np.arange(len(src_face))
    while len(remaining):
        small = face_radius[remaining] <= LARGE_FACE_FACTOR * np.median(face_radius[remaining])
        group, remaining = remaining[small], remaining[~small]
        d, fi, w = _closest_in(query, tri[group], centroid[group],
                               float(face_radius[group].max()), k)
        closer = d < best
        best[closer], face_index[closer], bary[closer] = d[closer], group[fi[closer]], w[closer]
    points = np.einsum("qc,qcd->qd", bary, tri[face_index])
    return points, face_index, bary


#: :func:`closest_points` searches the faces larger than this many times the
#: median centroid-to-corner radius apart (on a uniform mesh: none).
LARGE_FACE_FACTOR = 4.0


def _closest_in(query: np.ndarray, tri: np.ndarray, centroid: np.ndarray, radius: float,
                k: int):
    """``(distance [Q], face [Q], barycentric [Q, 3])``: the closest point of the
    triangles ``tri [F, 3, 3]`` (centroids ``[F, 3]``, none farther than
    ``radius`` from its corners) to each query (see :func:`closest_points`)."""
    tree = cKDTree(centroid)
    num_faces = len(tri)
    q_count = len(query)
    distance = np.zeros(q_count)
    face_index = np.zeros(q_count, dtype=np.int64)
    bary = np.zeros((q_count, 3))
    todo = np.arange(q_count)
    k = max(1, min(int(k), num_faces))
    while len(todo):
        unsure = []
        # queries far from the surface need many candidates each: in chunks of at
        # most CLOSEST_PAIRS (query, face) pairs, so that memory stays bounded
        for chunk in np.array_split(todo, -(-len(todo) * k // CLOSEST_PAIRS)):
            dist_c, cand = tree.query(query[chunk], k=k)
            dist_c = dist_c.reshape(len(chunk), k)
            cand = cand.reshape(len(chunk), k)
            p = np.repeat(query[chunk], k, axis=0)
            flat = cand.ravel()
            w = point_triangle_barycentric(p, tri[flat, 0], tri[flat, 1], tri[flat, 2])
            proj = np.einsum("mc,mcd->md", w, tri[flat])
            d = np.linalg.norm(proj - p, axis=1).reshape(len(chunk), k)
            best = d.argmin(axis=1)
            rows = np.arange(len(chunk))
            face_index[chunk] = cand[rows, best]
            bary[chunk] = w.reshape(len(chunk), k, 3)[rows, best]
            distance[chunk] = d[rows, best]
            unsure.append(chunk[dist_c[:, -1] < d[rows, best] + radius])
        if k >= num_faces:
            break
        todo = np.concatenate(unsure)
        k = min(2 * k, num_faces)
    return distance, face_index, bary


#: At most this many (query, face) pairs are projected at once by
#: :func:`closest_points` (about 0.4 GB of temporaries at 200 bytes a pair).
CLOSEST_PAIRS = 2_000_000


def closest_point_map(src_pos: np.ndarray, src_face: np.ndarray, query_points: np.ndarray):
    """For each of ``query_points [Q, 3]``, the face of ``(src_pos [N, 3], src_face [F, 3])``
    holding its closest surface point and that point's barycentric coordinates:
    ``(face_index [Q] int64, barycentric [Q, 3] float64)``, with
    ``sum_c barycentric[q, c] * src_pos[src_face[face_index[q], c]]`` the closest point.
    See :func:`closest_points`.
    """
    _, face_index, bary = closest_points(src_pos, src_face, query_points)
    return face_index, bary


def carry_labels(labels: np.ndarray, src_face: np.ndarray, face_index: np.ndarray,
                 bary: np.ndarray) -> np.ndarray:
    """Per-vertex ``labels [N]`` of a source mesh carried to query points: the label of
    the corner of ``src_face[face_index]`` with the largest barycentric coordinate.
    Returns ``[Q]`` with the dtype of ``labels`` (``-1`` stays ``-1``).
    """
    corner = np.asarray(src_face)[np.asarray(face_index)]  # [Q, 3]
    pick = corner[np.arange(len(corner)), np.argmax(bary, axis=1)]
    return np.asarray(labels)[pick]


def interpolate_values(values: np.ndarray, src_face: np.ndarray, face_index: np.ndarray,
                       bary: np.ndarray) -> np.ndarray:
    """Per-vertex ``values [N, ...]`` of a source mesh interpolated linearly
    (barycentric) at query points: ``[Q, ...]``."""
    values = np.asarray(values)
    corner = np.asarray(src_face)[np.asarray(face_index)]  # [Q, 3]
    w = np.asarray(bary, dtype=np.float64)
    out = w[:, 0].reshape((-1,) + (1,) * (values.ndim - 1)) * values[corner[:, 0]]
    for c in (1, 2):
        out = out + w[:, c].reshape((-1,) + (1,) * (values.ndim - 1)) * values[corner[:, c]]
    return out
