"""Isotropic remeshing, closest-point maps and RemeshTransform (issue 12)."""
import numpy as np
import pytest
import torch
from torch_geometric.data import Data

from torch_acs.geometry import primitives
from torch_acs.transforms import RemeshTransform
from torch_acs.geometry.remesh import (carry_labels, closest_point_map, closest_points,
                                       edge_lengths, interpolate_values, isotropic_remesh,
                                       point_triangle_barycentric, resolution_edge_length)

pytest.importorskip("gpytoolbox")


def brute_closest(pos, face, q):
    """Independent reference: dense sampling of every triangle (fine barycentric grid)."""
    n = 30
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = i + j <= n
    w = np.stack([i[keep], j[keep], n - i[keep] - j[keep]], 1) / n  # [S, 3]
    pts = np.einsum("sc,fcd->fsd", w, pos[face]).reshape(-1, 3)
    d = np.linalg.norm(pts[None] - q[:, None], axis=2)
    return d.min(axis=1)


def test_point_triangle_regions():
    a, b, c = np.array([0.0, 0, 0]), np.array([1.0, 0, 0]), np.array([0.0, 1, 0])
    cases = {  # query -> expected closest point
        (0.2, 0.3, 0.5): (0.2, 0.3, 0.0),      # interior, above the plane
        (-1.0, -1.0, 0.2): (0.0, 0.0, 0.0),    # vertex A
        (2.0, -0.5, 0.0): (1.0, 0.0, 0.0),     # vertex B
        (-0.3, 3.0, 0.0): (0.0, 1.0, 0.0),     # vertex C
        (0.5, -2.0, 1.0): (0.5, 0.0, 0.0),     # edge AB
        (-2.0, 0.4, 0.0): (0.0, 0.4, 0.0),     # edge AC
        (1.0, 1.0, -0.3): (0.5, 0.5, 0.0),     # edge BC
    }
    q = np.array(list(cases), float)
    want = np.array(list(cases.values()), float)
    m = len(q)
    w = point_triangle_barycentric(q, np.tile(a, (m, 1)), np.tile(b, (m, 1)), np.tile(c, (m, 1)))
    assert (w >= 0).all() and np.allclose(w.sum(1), 1)
    got = w[:, :1] * a + w[:, 1:2] * b + w[:, 2:] * c
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_closest_points_sphere_and_torus():
    rng = np.random.default_rng(0)
    # Unit icosphere: radial projection is close to the truth; the exact reference
    # is brute force over densely sampled triangles.
    pos, face = primitives.icosphere(1)
    q = rng.normal(size=(40, 3))
    q *= rng.uniform(0.3, 2.0, size=(40, 1)) / np.linalg.norm(q, axis=1, keepdims=True)
    pts, fi, bary = closest_points(pos, face, q)
    d = np.linalg.norm(pts - q, axis=1)
    ref = brute_closest(pos, face, q)
    assert (d <= ref + 1e-12).all()            # never worse than the dense sampling
    assert np.abs(d - ref).max() < 5e-3        # and as good up to its resolution
    # the barycentric coordinates reproduce the returned point
    np.testing.assert_allclose(np.einsum("qc,qcd->qd", bary, pos[face[fi]]), pts, atol=1e-12)
    # distance from the sphere of radius ~1 (inscribed polyhedron): |1 - |q|| within mesh error
    assert np.abs(d - np.abs(1 - np.linalg.norm(q, axis=1))).max() < 0.2

    tpos, tface = primitives.torus(16, 8)
    q = tpos[rng.choice(len(tpos), 30)] + 0.1 * rng.normal(size=(30, 3))
    pts, fi, bary = closest_points(tpos, tface, q)
    d = np.linalg.norm(pts - q, axis=1)
    ref = brute_closest(tpos, tface, q)
    assert (d <= ref + 1e-12).all() and np.abs(d - ref).max() < 5e-3


def test_query_on_surface_reproduced():
    pos, face = primitives.torus(30, 15)
    rng = np.random.default_rng(1)
    f = rng.integers(len(face), size=200)
    w = rng.dirichlet(np.ones(3), size=200)
    q = np.einsum("qc,qcd->qd", w, pos[face[f]])
    fi, bary = closest_point_map(pos, face, q)
    np.testing.assert_allclose(np.einsum("qc,qcd->qd", bary, pos[face[fi]]), q, atol=1e-10)
    # values linear in position are interpolated exactly
    np.testing.assert_allclose(interpolate_values(pos, face, fi, bary), q, atol=1e-10)


def test_labels_carried_on_relabelled_mesh():
    pos, face = primitives.icosphere(2)
    rng = np.random.default_rng(2)
    perm = rng.permutation(len(pos))  # new vertex i is old vertex perm[i]
    inv = np.argsort(perm)
    pos2, face2 = pos[perm], inv[face]
    labels = rng.permutation(len(pos)) + 100
    fi, bary = closest_point_map(pos2, face2, pos)
    # carried back at the vertices themselves: labels of the permuted mesh, read at
    # the original vertices, are the permuted labels
    np.testing.assert_array_equal(carry_labels(labels[perm], face2, fi, bary), labels)
    np.testing.assert_array_equal(carry_labels(np.full(len(pos), -1), face2, fi, bary), -1)


def test_resolution_and_edge_spread_sphere():
    pos, face = primitives.icosphere(4)
    for target in (800, 2500):
        h = resolution_edge_length(pos, face, target)
        new_pos, new_face = isotropic_remesh(pos, face, h, iterations=8)
        assert abs(len(new_pos) / target - 1) < 0.1
        length = edge_lengths(new_pos, new_face)
        assert length.std() / length.mean() < 0.2
        assert abs(length.mean() / h - 1) < 0.1
        # closed genus-0 output lying on the input surface
        assert len(new_pos) - len(length) + len(new_face) == 2
        assert np.abs(np.linalg.norm(new_pos, axis=1) - 1).max() < 0.01
    # scale invariance of the relative resolution
    assert np.isclose(resolution_edge_length(3 * pos, face, 800),
                      3 * resolution_edge_length(pos, face, 800))


def test_remesh_faust_registration():
    faust = pytest.importorskip("torch_acs.datasets.faust")
    try:
        data = faust.load_faust_mesh(0)
    except Exception as err:  # pragma: no cover - data not present
        pytest.skip(f"FAUST not available: {err}")
    from torch_acs.transforms.remesh import RemeshTransform, to_original_vertices

    pos0 = data.pos.double().numpy()
    t = RemeshTransform(num_vertices=3000)
    assert "num_vertices=3000" in repr(t) and "vertex_jitter" in repr(t)
    out = t(data.clone())
    n = out.num_nodes
    assert abs(n / 3000 - 1) < 0.1
    length = edge_lengths(out.pos.double().numpy(), out.face.numpy().T)
    assert length.std() / length.mean() < 0.2  # the registration's own spread is ~0.6
    # carried labels point at a nearby template vertex (within about one edge)
    dist = np.linalg.norm(pos0[out.y.numpy()] - out.pos.double().numpy(), axis=1)
    assert np.median(dist) < 0.5 * length.mean() and dist.max() < 3 * length.mean()
    # the map back reproduces the original vertices (up to the remesh's deviation)
    back = to_original_vertices(out.pos.double(), out.orig_index, out.orig_bary).numpy()
    err = np.linalg.norm(back - pos0, axis=1)
    assert np.median(err) < 0.1 * length.mean() and out.orig_index.shape == (3, 6890)
    # a jittered variant is another triangulation of the same surface
    aug = RemeshTransform(num_vertices=3000, length_jitter=0.15, vertex_jitter=0.1, seed=0)
    var = aug(data.clone())
    assert var.num_nodes != n or not torch.equal(var.pos, out.pos)
    d, _, _ = closest_points(out.pos.double().numpy(), out.face.numpy().T, var.pos.double().numpy())
    assert np.median(np.linalg.norm(d - var.pos.double().numpy(), axis=1)) < 0.05 * length.mean()


def test_remesh_transform_batches():
    from torch_geometric.data import Batch, Data

    from torch_acs.transforms.remesh import RemeshTransform, to_original_vertices

    meshes = []
    for radius, sub in ((1.0, 3), (2.0, 4)):
        pos, face = primitives.icosphere(sub)
        d = Data(pos=torch.from_numpy(radius * pos).float(),
                 face=torch.from_numpy(face.T.copy()).long(),
                 y=torch.arange(len(pos)))
        meshes.append(RemeshTransform(num_vertices=300)(d))
    # same relative density whatever the size and input resolution (a few hundred
    # vertices: counts vary by up to ~10 %)
    assert abs(meshes[0].num_nodes / meshes[1].num_nodes - 1) < 0.15
    batch = Batch.from_data_list(meshes)
    back = to_original_vertices(batch.pos.double(), batch.orig_index, batch.orig_bary)
    single = torch.cat([to_original_vertices(m.pos.double(), m.orig_index, m.orig_bary)
                        for m in meshes])
    torch.testing.assert_close(back, single)
    assert back.size(0) == sum(m.orig_num_nodes for m in meshes)


def test_a_crashing_or_hanging_remesher_becomes_a_clear_error(monkeypatch):
    """gpytoolbox's remesher can abort the process from C++ or loop for minutes
    (SCAPE mesh016): it runs in a child process, and either becomes a RemeshError."""
    import os
    import time as _time

    from torch_acs.geometry import remesh as rm

    pos, face = primitives.torus(16, 8)
    h = rm.resolution_edge_length(pos, face, 100)
    monkeypatch.setattr(rm, "_botsch_child", lambda *a: os.abort())
    with pytest.raises(rm.RemeshError, match="crashed"):
        rm.isotropic_remesh(pos, face, h)
    monkeypatch.setattr(rm, "_botsch_child", lambda *a: _time.sleep(30))
    monkeypatch.setattr(rm, "REMESH_TIMEOUT", (0.5, 0.0))
    with pytest.raises(rm.RemeshError, match="did not finish"):
        rm.isotropic_remesh(pos, face, h)
    # the transform raises, or keeps the mesh with a warning when asked to
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T),
                y=torch.arange(len(pos)))
    with pytest.raises(rm.RemeshError):
        RemeshTransform(100)(data.clone())
    from torch_acs.geometry.validation import MeshWarning

    with pytest.warns(MeshWarning, match="used as it is"):
        kept = RemeshTransform(100, on_failure="keep")(data.clone())
    assert torch.equal(kept.pos, data.pos) and torch.equal(kept.y, data.y)
    assert bool((kept.orig_bary.max(dim=1).values > 0.999).all())
    # a vertex in no face is left out, as a remesh leaves it out, and mapped by closest point
    stray = Data(pos=torch.cat([data.pos, data.pos[:1] + 0.01]), face=data.face)
    with pytest.warns(MeshWarning, match="used as it is"):
        kept = RemeshTransform(100, on_failure="keep")(stray)
    assert torch.equal(kept.pos, data.pos) and kept.orig_num_nodes == len(pos) + 1
    assert int(kept.orig_index[kept.orig_bary[-1].argmax(), -1]) == 0


def test_a_remesh_of_only_zero_area_faces_is_a_remesh_error(monkeypatch):
    """A remesher output whose every face has zero area (met on an unwelded triangle
    soup) is a RemeshError, which the transform's on_failure='keep' turns into the
    mesh as it is, not an empty mesh that the closest-point map cannot use."""
    import gpytoolbox

    from torch_acs.geometry import remesh as rm
    from torch_acs.geometry.validation import MeshWarning

    pos, face = primitives.torus(16, 8)
    flat = np.zeros((3, 3))
    monkeypatch.setattr(gpytoolbox, "remesh_botsch",
                        lambda v, f, **kwargs: (flat, np.array([[0, 1, 2]])))
    with pytest.raises(rm.RemeshError, match="left no triangle of non-zero area"):
        rm.isotropic_remesh(pos, face, rm.resolution_edge_length(pos, face, 100))
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T))
    with pytest.warns(MeshWarning, match="used as it is"):
        kept = RemeshTransform(100, on_failure="keep")(data.clone())
    assert torch.equal(kept.pos, data.pos) and torch.equal(kept.face, data.face)


def _botsch_failing_beyond_one_iteration(monkeypatch):
    """Makes gpytoolbox's remesher crash whenever it is asked for more than one
    iteration (the forked child inherits the patch), like it hangs on SCAPE mesh016."""
    import os

    import gpytoolbox

    real = gpytoolbox.remesh_botsch

    def flaky(v, f, i=10, **kwargs):
        if i > 1:
            os._exit(7)
        return real(v, f, i=i, **kwargs)

    monkeypatch.setattr(gpytoolbox, "remesh_botsch", flaky)


def test_fallback_remeshes_one_iteration_per_call(monkeypatch):
    from torch_acs.geometry import remesh as rm
    from torch_acs.geometry.validation import MeshWarning

    pos, face = primitives.torus(48, 24)
    h = rm.resolution_edge_length(pos, face, 600)
    normal_pos, _ = rm.isotropic_remesh(pos, face, h)
    _botsch_failing_beyond_one_iteration(monkeypatch)
    with pytest.raises(rm.RemeshError, match="crashed"):
        rm.isotropic_remesh(pos, face, h, fallback=False)
    with pytest.warns(MeshWarning, match="10 of 10 iterations"):
        new_pos, new_face = rm.isotropic_remesh(pos, face, h)
    assert abs(len(new_pos) / len(normal_pos) - 1) < 0.1
    on_surface, _, _ = rm.closest_points(pos, face, new_pos)
    assert np.abs(on_surface - new_pos).max() < 1e-9
    lengths = rm.edge_lengths(new_pos, new_face)
    assert lengths.std() / lengths.mean() < 0.25
    assert abs(lengths.mean() / h - 1) < 0.25
    # corner indices cover exactly the new vertices
    assert new_face.min() == 0 and new_face.max() == len(new_pos) - 1
    # the transform uses the fallback unless told not to
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T))
    with pytest.warns(MeshWarning, match="one iteration per call"):
        out = RemeshTransform(600)(data.clone())
    assert abs(out.num_nodes / len(normal_pos) - 1) < 0.1
    with pytest.raises(rm.RemeshError):
        RemeshTransform(600, fallback=False)(data.clone())
    assert "fallback=False" in repr(RemeshTransform(600, fallback=False))


def test_fallback_stops_at_the_first_failing_iteration(monkeypatch):
    """Iterations after the first may fail: the result of the ones done is kept."""
    import os

    import gpytoolbox

    from torch_acs.geometry import remesh as rm
    from torch_acs.geometry.validation import MeshWarning

    real = gpytoolbox.remesh_botsch
    calls = {"n": 0}

    def flaky(v, f, i=10, **kwargs):
        if i > 1 or calls["n"] >= 3:
            os._exit(7)
        return real(v, f, i=i, **kwargs)

    pos, face = primitives.torus(48, 24)
    h = rm.resolution_edge_length(pos, face, 600)
    monkeypatch.setattr(gpytoolbox, "remesh_botsch", flaky)
    # the counter lives in the parent: advance it between the forked calls
    guarded = rm._guarded_botsch

    def counting(*args, **kwargs):
        out = guarded(*args, **kwargs)
        calls["n"] += 1
        return out

    monkeypatch.setattr(rm, "_guarded_botsch", counting)
    with pytest.warns(MeshWarning, match="3 of 10 iterations"):
        new_pos, _ = rm.isotropic_remesh(pos, face, h)
    assert abs(len(new_pos) / 600 - 1) < 0.25


def test_scape_mesh016_is_remeshed(monkeypatch):
    """The SCAPE pose on which gpytoolbox's remesher hangs (with 3-10 iterations) is
    remeshed by the one-iteration-per-call fallback, near the target size, on the
    input surface, with edges as uniform as an ordinary remesh's."""
    import warnings

    from torch_acs.datasets.scape import default_scape_root
    from torch_acs.geometry import remesh as rm
    from torch_acs.io import read_mesh

    mesh = read_mesh(default_scape_root() / "meshes" / "mesh016.off")
    pos = mesh.pos.numpy().astype(np.float64)
    face = mesh.face.numpy().T.astype(np.int64)
    h = rm.resolution_edge_length(pos, face, 4000)
    # the one-shot run is known to hang: let it fail sooner than by default
    monkeypatch.setattr(rm, "REMESH_TIMEOUT", (16.0, 0.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        new_pos, new_face = rm.isotropic_remesh(pos, face, h)
    assert 3600 < len(new_pos) < 4400
    on_surface, _, _ = rm.closest_points(pos, face, new_pos)
    assert np.abs(on_surface - new_pos).max() < 1e-9
    lengths = rm.edge_lengths(new_pos, new_face)
    assert lengths.std() / lengths.mean() < 0.2


def test_closest_points_exact_beside_a_few_large_faces():
    """A fine torus plus a few triangles a hundred times larger (as the caps of
    closed holes are): the faces are searched in groups by size, and the answer
    is still the exact closest point (against projecting onto every face)."""
    rng = np.random.default_rng(3)
    pos, face = primitives.torus(60, 30, 1.0, 0.3)
    big = np.array([[-3.0, -3.0, 0.5], [3.0, -3.0, 0.5], [0.0, 3.0, 0.5],
                    [-3.0, 3.0, -0.6], [3.0, 3.0, -0.6], [0.0, -3.0, -0.6]])
    pos = np.concatenate([pos, big])
    n = len(pos) - 6
    face = np.concatenate([face, [[n, n + 1, n + 2], [n + 3, n + 4, n + 5]]])
    q = rng.uniform(-2.0, 2.0, size=(300, 3)) * [1, 1, 0.5]
    pts, fi, bary = closest_points(pos, face, q)
    tri = pos[face]
    p = np.repeat(q, len(face), axis=0)
    w = point_triangle_barycentric(p, np.tile(tri[:, 0], (len(q), 1)),
                                   np.tile(tri[:, 1], (len(q), 1)), np.tile(tri[:, 2], (len(q), 1)))
    every = np.linalg.norm(np.einsum("mc,mcd->md", w, np.tile(tri, (len(q), 1, 1))) - p,
                           axis=1).reshape(len(q), len(face))
    np.testing.assert_allclose(np.linalg.norm(pts - q, axis=1), every.min(axis=1), atol=1e-12)
    assert (fi >= len(face) - 2).any() and (fi < len(face) - 2).any()  # both kinds win somewhere


def test_closest_points_far_from_the_surface_in_bounded_memory(monkeypatch):
    """Queries far from the surface (a floor plate meters from a body, say) need
    nearly every face as a candidate: they are projected in chunks of at most
    CLOSEST_PAIRS pairs (here 20,000, against 2000 x 1280 unchunked), and the
    answer is still the exact one (against projecting onto every face)."""
    import tracemalloc

    import torch_acs.geometry.remesh as rm

    pos, face = primitives.icosphere(3)  # 1280 faces
    rng = np.random.default_rng(5)
    direction = rng.normal(size=(2000, 3))
    q = 100.0 * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    monkeypatch.setattr(rm, "CLOSEST_PAIRS", 20_000)
    tracemalloc.start()
    try:
        pts, fi, _ = closest_points(pos, face, q)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 30 * 2 ** 20, peak  # measured: 10.6 MiB chunked, 67.7 MiB not
    tri = pos[face]
    sample = np.arange(0, 2000, 97)
    p = np.repeat(q[sample], len(face), axis=0)
    t = np.tile(tri, (len(sample), 1, 1))
    w = point_triangle_barycentric(p, t[:, 0], t[:, 1], t[:, 2])
    every = np.linalg.norm(np.einsum("mc,mcd->md", w, t) - p, axis=1).reshape(len(sample), -1)
    np.testing.assert_allclose(np.linalg.norm(pts[sample] - q[sample], axis=1),
                               every.min(axis=1), atol=1e-9)


def test_remesh_failure_names_non_manifold_edges():
    """One fin triangle on an edge of a closed mesh makes that edge non-manifold;
    gpytoolbox refuses such a mesh, and the error says so (it blamed
    self-intersections)."""
    import torch_acs.geometry.remesh as rm

    pos, face = primitives.icosphere(2)
    assert (rm.mesh_edges(face)[2] <= 2).all()
    a, b = face[0, 0], face[0, 1]
    fin_pos = np.concatenate([pos, [pos[a] * 1.5]])
    fin_face = np.concatenate([face, [[a, b, len(pos)]]])
    assert (rm.mesh_edges(fin_face)[2] > 2).sum() == 1
    with pytest.raises(rm.RemeshError, match="1 non-manifold edges"):
        rm._guarded_botsch(fin_pos, fin_face, 0.1, 3)


def test_degenerate_faces_of_a_remesh_are_dropped():
    """What the remesher's fallback can leave (a zero-area face, a repeated face, and
    vertices then in no face) is removed; a clean mesh passes unchanged."""
    from torch_acs.geometry.remesh import _without_degenerate_faces

    pos, face = primitives.icosphere(1)
    assert _without_degenerate_faces(pos, face)[1] is face
    n = len(pos)
    extra = np.array([[0.0, 0.0, 0.0], [1e-9, 0.0, 0.0], [2e-9, 0.0, 0.0]])
    bad_pos = np.concatenate([pos, extra])
    bad_face = np.concatenate([face, face[:1], [[n, n + 1, n + 2]]])
    new_pos, new_face = _without_degenerate_faces(bad_pos, bad_face)
    np.testing.assert_array_equal(new_pos, pos)
    np.testing.assert_array_equal(new_face, face)


@pytest.mark.parametrize("dtype", [torch.uint8, torch.int16, torch.int32, torch.long])
def test_face_dtype_kept_only_where_it_numbers_every_new_vertex(dtype):
    """162-vertex icosphere faces fit uint8; the 600-vertex remesh does not, so
    its faces become int64 instead of wrapping past 255."""
    pos, face = primitives.icosphere(2)
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T, dtype=dtype))
    out = RemeshTransform(num_vertices=600)(data)
    assert out.num_nodes > 256
    assert out.face.dtype == (torch.long if dtype == torch.uint8 else dtype)
    assert int(out.face.max()) == out.num_nodes - 1
    assert torch.unique(out.face).numel() == out.num_nodes


def test_non_finite_positions_are_named_not_taken_for_zero_area():
    pos, face = primitives.icosphere(2)
    pos = pos.copy()
    pos[7, 1] = np.nan
    with pytest.raises(ValueError, match=r"pos has NaN or infinite coordinates at 1 vertices: \[7\]"):
        RemeshTransform(num_vertices=600)(Data(pos=torch.tensor(pos), face=torch.tensor(face.T)))


def test_float_faces_are_refused_before_any_work():
    """Float face indices: a clear TypeError from every mesh transform (the remesh
    transform used to remesh first and then fail in torch.iinfo)."""
    from torch_acs.transforms import SHOTTransform
    from torch_acs.transforms.scan import SimulatedScan

    pos, face = primitives.icosphere(2)
    data = Data(pos=torch.tensor(pos), face=torch.tensor(face.T, dtype=torch.float32))
    for transform in (RemeshTransform(num_vertices=600), SimulatedScan(2, seed=0),
                      SHOTTransform()):
        with pytest.raises(TypeError, match=r"data\.face must be an integer tensor"):
            transform(data.clone())
