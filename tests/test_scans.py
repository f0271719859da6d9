"""Simulated depth scans (torch_acs.geometry.scans) and the partial-scan
augmentation (torch_acs.transforms.scan.SimulatedScan), on analytic surfaces."""
import numpy as np
import pytest
import torch
from torch_geometric.data import Data

from torch_acs.geometry import primitives
from torch_acs.geometry.holes import boundary_loops, loop_length
from torch_acs.geometry.mesh import face_areas, face_normals
from torch_acs.geometry.scans import scanned_faces, view_directions, visible_faces


def two_spheres():
    """Unit sphere at the origin and a second one at z = -3 behind it (seen along -z)."""
    pos, face = primitives.icosphere(4)
    return (np.concatenate([pos, pos + [0.0, 0.0, -3.0]]),
            np.concatenate([face, face + len(pos)]), len(face))


def test_a_view_records_the_front_facing_unoccluded_faces():
    pos, face, first = two_spheres()
    seen = visible_faces(pos, face, [0.0, 0.0, 1.0], cell=0.01, tolerance=0.02)
    normal = face_normals(pos, face)
    centre = pos[face].mean(axis=1)
    # the front sphere: every face clearly facing the camera, none facing away
    front = normal[:first, 2]
    assert seen[:first][front > 0.5].all() and not seen[:first][front < 0].any()
    # the back sphere: hidden where the front sphere covers it (|xy| < 1 - margin)
    back = seen[first:]
    radial = np.linalg.norm(centre[first:, :2], axis=1)
    assert not back[radial < 0.9].any()
    assert back[(radial > 1.1) & (normal[first:, 2] > 0.5)].all()


def test_view_directions_are_horizontal_and_evenly_spaced():
    d = view_directions(4, first_turn=0.3)
    np.testing.assert_allclose(d[:, 1], 0.0)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    np.testing.assert_allclose(d[0], [np.sin(0.3), 0.0, np.cos(0.3)])
    np.testing.assert_allclose(d @ d.T, np.round(d @ d.T), atol=1e-12)  # 90 degrees apart
    assert view_directions(3, up=2)[:, 2].tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="num_views"):
        view_directions(0)


def test_views_from_all_sides_record_a_convex_surface_whole():
    pos, face = primitives.icosphere(3)
    seen = scanned_faces(pos, face, view_directions(8), cell=0.01, tolerance=0.02)
    # only the faces near the poles face no horizontal view
    polar = np.abs(face_normals(pos, face)[:, 1]) > 0.95
    assert seen[~polar].all()


@pytest.fixture
def body():
    """An ellipsoid standing along +y, with per-vertex labels."""
    pos, face = primitives.ellipsoid((0.3, 0.9, 0.2), 40, 80)
    pos = pos[:, [0, 2, 1]]
    face = face[:, [0, 2, 1]]  # keep the outward winding after swapping two axes
    assert (np.einsum("fd,fd->f", face_normals(pos, face), pos[face].mean(axis=1)) > 0).all()
    return Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.from_numpy(face.T.copy()),
                y=torch.arange(len(pos)))


def test_a_simulated_single_view_scan_keeps_labels_and_closes_its_rim(body):
    from torch_acs.transforms.scan import SimulatedScan

    out = SimulatedScan(1, seed=0)(body.clone())
    pos0 = body.pos.double().numpy()
    pos, face = out.pos.double().numpy(), out.face.numpy().T
    # the recorded vertices are original ones, with their own labels
    np.testing.assert_array_equal(pos, pos0[out.y.numpy()])
    assert 0.3 < len(pos) / len(pos0) < 0.7
    assert boundary_loops(face, len(pos)) == []       # the rim closed (default)
    caps = out.face_unlabelled.numpy()
    assert caps.any() and not caps.all() and len(caps) == len(face)
    # the caps lie across the cut: their area is about the body's cross-section
    assert 0.1 < face_areas(pos, face[caps]).sum() / face_areas(pos, face[~caps]).sum() < 1.0


def test_a_simulated_scan_can_leave_its_rim_open(body):
    from torch_acs.transforms.scan import SimulatedScan

    out = SimulatedScan(1, max_hole_perimeter=2.0, seed=0)(body.clone())
    pos, face = out.pos.double().numpy(), out.face.numpy().T
    loops = boundary_loops(face, len(pos))
    root_area = np.sqrt(face_areas(pos, face).sum())
    assert len(loops) >= 1 and max(loop_length(pos, lp) for lp in loops) > 2.0 * root_area
    assert not out.face_unlabelled.any()


def _distance_to(pos, face, points):
    from torch_acs.geometry.remesh import closest_points

    return np.linalg.norm(closest_points(pos, face, points)[0] - points, axis=1)


def test_the_remesh_of_a_scan_leaves_its_caps_unlabelled(body):
    """New vertices nearer a cap than the recorded surface are unlabelled; the others
    carry the recorded surface's labels (checked against the distances to each)."""
    pytest.importorskip("gpytoolbox")
    from torch_acs.transforms import RemeshTransform
    from torch_acs.transforms.scan import SimulatedScan

    scan = SimulatedScan(1, seed=1)(body.clone())
    pos, face = scan.pos.double().numpy(), scan.face.numpy().T
    caps = scan.face_unlabelled.numpy()
    out = RemeshTransform(2000, keep_map=False)(scan.clone())
    assert "face_unlabelled" not in out
    new = out.pos.double().numpy()
    to_caps, to_rest = _distance_to(pos, face[caps], new), _distance_to(pos, face[~caps], new)
    unlabelled = out.y.numpy() < 0
    clear = np.abs(to_caps - to_rest) > 1e-6
    np.testing.assert_array_equal(unlabelled[clear], (to_caps < to_rest)[clear])
    assert 0.05 < unlabelled.mean() < 0.6
    # labelled vertices: the label of a recorded vertex within one edge of them
    labelled = ~unlabelled
    ref = body.pos.double().numpy()[out.y.numpy()[labelled]]
    assert np.linalg.norm(ref - new[labelled], axis=1).max() < 0.1


def test_a_scan_kept_as_it_is_keeps_its_rim_labels(body, monkeypatch):
    """When the remesher fails (on_failure='keep') the scan's own vertices come
    back: every one keeps its label, rims of caps included."""
    pytest.importorskip("gpytoolbox")
    import torch_acs.transforms.remesh as remesh_module
    from torch_acs.geometry.remesh import RemeshError
    from torch_acs.transforms import RemeshTransform
    from torch_acs.transforms.scan import SimulatedScan

    def failing(*args, **kwargs):
        raise RemeshError("test: the remesher failed")

    scan = SimulatedScan(4, seed=2)(body.clone())
    assert scan.face_unlabelled.any()
    monkeypatch.setattr(remesh_module, "isotropic_remesh", failing)
    with pytest.warns(UserWarning, match="the remesher failed"):
        out = RemeshTransform(2000, keep_map=False, on_failure="keep")(scan.clone())
    assert torch.equal(out.y, scan.y)


def test_holes_without_an_ear_triangulation_get_unlabelled_fan_centres(body, monkeypatch):
    import torch_acs.geometry.holes as holes
    from torch_acs.transforms.scan import SimulatedScan

    monkeypatch.setattr(holes, "ear_triangulation", lambda *a, **k: None)
    out = SimulatedScan(4, seed=2)(body.clone())
    n0 = len(body.pos)
    centres = out.y < 0
    assert centres.any()
    pos0 = body.pos.double().numpy()
    np.testing.assert_array_equal(out.pos.double().numpy()[~centres.numpy()],
                                  pos0[out.y[~centres].numpy()])
    # the centres are in cap faces only
    face = out.face.numpy().T
    in_recorded = np.zeros(out.num_nodes, dtype=bool)
    in_recorded[face[~out.face_unlabelled.numpy()].ravel()] = True
    assert not in_recorded[centres.numpy()].any() and out.num_nodes < n0


def test_repaired_surface_leaves_out_small_pieces_and_closes_holes():
    from torch_acs.geometry.holes import repaired_surface

    pos, face = primitives.torus(40, 20, 1.0, 0.4)
    holed = face[~np.isin(face, [5, 300]).any(axis=1)]           # two holes
    small_pos, small_face = primitives.icosphere(1)
    pos2 = np.concatenate([pos, 0.05 * small_pos + [3.0, 0, 0]])
    face2 = np.concatenate([holed, small_face + len(pos)])
    out = repaired_surface(pos2, face2)
    assert (out.pieces, out.small_pieces, out.left_out_vertices) == (2, 1, len(small_pos))
    assert len(out.filled.loops) == 2 and out.filled.skipped == 0
    assert out.capped.sum() == len(out.face) - len(holed) and not out.capped[:len(holed)].any()
    assert boundary_loops(out.face, len(out.pos)) == []
    assert np.isinf(out.limit)
    np.testing.assert_allclose(out.root_area, np.sqrt(face_areas(pos, holed).sum()))
    kept_open = repaired_surface(pos2, face2, max_hole_perimeter=None)
    assert kept_open.filled is None and not kept_open.capped.any()
    assert len(boundary_loops(kept_open.face, len(pos2))) == 2
    every_piece = repaired_surface(pos2, face2, min_piece_area=None, max_hole_perimeter=1e-3)
    assert every_piece.small_pieces == 0 and every_piece.filled.skipped == 2


def test_simulated_scans_are_seeded_and_checked(body):
    from torch_acs.transforms.scan import SimulatedScan

    a, b = SimulatedScan(2, seed=5), SimulatedScan(2, seed=5)
    first = a(body.clone())
    assert torch.equal(first.y, b(body.clone()).y)
    assert not torch.equal(first.y, a(body.clone()).y)  # the next call turns elsewhere
    assert "max_hole_perimeter=inf" in repr(a) and "num_views=2" in repr(a)
    with pytest.raises(ValueError, match="num_views"):
        SimulatedScan(0)
    with pytest.raises(ValueError, match="SimulatedScan needs a triangle mesh, but data.face is empty"):
        SimulatedScan(1)(Data(pos=body.pos, face=torch.zeros(3, 0, dtype=torch.long)))
    inward = Data(pos=body.pos, face=body.face.flip(0))
    with pytest.raises(ValueError, match="wound inward"):
        SimulatedScan(1)(inward)


def test_scan_views_add_training_variants():
    from torch_acs.experiment import RunConfig
    from torch_acs.experiment.data import SCAN_SEED_OFFSET, pre_transform_for
    from torch_acs.transforms import RemeshTransform
    from torch_acs.transforms.scan import SimulatedScan

    cfg = RunConfig(remesh=1000, scan_views="1, 2", scan_hole_limit=2.0)
    assert cfg.scan_view_counts() == (1, 2)
    steps = pre_transform_for(cfg, "train", 3, scan_views=2).transforms
    assert isinstance(steps[0], SimulatedScan) and isinstance(steps[2], RemeshTransform)
    assert steps[0].num_views == 2 and steps[0].max_hole_perimeter == 2.0
    assert steps[0].seed == SCAN_SEED_OFFSET + 3 and steps[2].seed == 3
    assert not isinstance(pre_transform_for(cfg, "test").transforms[0], SimulatedScan)
    assert RunConfig(scan_views="1").hole_limit() == float("inf")
    for bad in ("1,x", "0", "1,,-2"):
        with pytest.raises(ValueError, match="scan_views"):
            RunConfig(scan_views=bad).resolved()
    with pytest.raises(ValueError, match="scan_hole_limit"):
        RunConfig(scan_hole_limit=0.0).resolved()


def test_load_data_appends_one_scan_variant_per_view_count():
    """Every remesh variant, then one variant per view count, numbered on."""
    from torch_acs.experiment import DATASETS, DatasetSpec, RunConfig, register_dataset
    from torch_acs.experiment.data import load_data

    calls = []

    def recorder(cfg, split, pre, root):
        calls.append((split, pre))
        shape = Data(pos=torch.zeros(3, 3), face=torch.tensor([[0], [1], [2]]),
                     y=torch.arange(3), x=torch.ones(3, 3))
        return [shape], Data(pos=torch.zeros(3, 3)), {}

    register_dataset(DatasetSpec("recorder", recorder), replace=True)
    try:
        data = load_data(RunConfig(dataset="recorder", input="xyz", remesh=500,
                                   remesh_variants=2, scan_views="1,4", scan_hole_limit=3.0))
    finally:
        DATASETS.pop("recorder")
    train = [pre for split, pre in calls if split == "train"]
    assert len(data.train) == 4 and len(train) == 4
    scans = [getattr(pre.transforms[0], "num_views", None) for pre in train]
    assert scans == [None, None, 1, 4]
    assert [pre.transforms[2].seed for pre in train[2:]] == [2, 3]


def test_a_network_trained_on_scans_repairs_them_its_way(tmp_path):
    from torch_acs.experiment import RunConfig, build_run_model
    from torch_acs.pretrained import load_weights
    from torch_acs.pretrained.model import export_weights

    for views, limit, expected in (("1,2", 2.0, 2.0), ("", 2.0, float("inf")),
                                   ("1", None, float("inf"))):
        cfg = RunConfig(model="gcn", input="xyz", hidden=4, layers=1, head_hidden=8,
                        scan_views=views, scan_hole_limit=limit)
        path = tmp_path / f"w{len(views)}{limit}.pt"
        export_weights(path, build_run_model(cfg.resolved(), 5), cfg.to_dict(),
                       {"num_classes": 5})
        assert load_weights(path).max_hole_perimeter == expected


def test_fins_on_non_manifold_edges_are_left_out():
    """One triangle hung on an edge of a closed sphere makes that edge carry three
    faces: it is a fin (left out, the sphere intact); a sheet as large as the
    sphere glued along an edge is not; nothing is a fin on a manifold mesh."""
    from torch_acs.geometry.holes import fins, repaired_surface
    from torch_acs.geometry.mesh import mesh_edges

    pos, face = primitives.icosphere(3)
    assert not fins(pos, face, 0.1).any()
    a, b = face[7, 0], face[7, 1]
    fin_pos = np.concatenate([pos, [pos[a] * 1.3]])
    fin_face = np.concatenate([face[:20], [[a, b, len(pos)]], face[20:]])
    assert (mesh_edges(fin_face)[2] > 2).sum() == 1
    found = fins(fin_pos, fin_face, 0.1)
    assert np.flatnonzero(found).tolist() == [20]
    out = repaired_surface(fin_pos, fin_face)
    assert out.fin_faces == 1 and out.small_pieces == 0
    np.testing.assert_array_equal(out.face, face)  # nothing capped: the sphere is closed
    assert (mesh_edges(out.face)[2] == 2).all()
    kept = repaired_surface(fin_pos, fin_face, min_piece_area=None)
    assert kept.fin_faces == 0 and len(kept.face) == len(fin_face)
    # a large sheet on that edge: two triangles spanning 2 x 2, more than 10 % of the
    # sphere's area (4 pi), stays
    far = pos[a] + 2.0 * np.array([[1.0, 0, 0], [0, 1.0, 0]])
    sheet_pos = np.concatenate([pos, far])
    sheet_face = np.concatenate([face, [[a, b, len(pos)], [b, len(pos) + 1, len(pos)]]])
    assert not fins(sheet_pos, sheet_face, 0.1).any()
