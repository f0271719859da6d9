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
    seen = scanned_faces(pos, face * 1, view_directions(8) * 1.0, cell=0.01, tolerance=0.02)
    # only the faces near the poles face no horizontal view
    polar = np.abs(face_normals(pos, face)[:, 1]) > 0.95
    assert seen[~polar].all()


@pytest.fixture
def body():
    """An ellipsoid standing along +y, with per-vertex labels."""
    pos, face = primitives.ellipsoid((0.3, 0.9, 0.2), 40, 80)
    pos = pos[:, [0, 2, 1]] * [1, 1, 1]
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


def test_the_remesh_of_a_scan_leaves_its_caps_unlabelled(body):
    pytest.importorskip("gpytoolbox")
    from torch_acs.geometry.remesh import closest_point_map
    from torch_acs.transforms import RemeshTransform
    from torch_acs.transforms.scan import SimulatedScan

    scan = SimulatedScan(1, seed=1)(body.clone())
    pos, face = scan.pos.double().numpy(), scan.face.numpy().T
    caps = scan.face_unlabelled.numpy()
    out = RemeshTransform(2000, keep_map=False)(scan.clone())
    assert "face_unlabelled" not in out
    fi, _ = closest_point_map(pos, face, out.pos.double().numpy())
    np.testing.assert_array_equal(out.y.numpy() < 0, caps[fi])
    assert 0.05 < (out.y < 0).float().mean() < 0.6


def test_simulated_scans_are_seeded_and_checked(body):
    from torch_acs.transforms.scan import SimulatedScan

    a, b = SimulatedScan(2, seed=5), SimulatedScan(2, seed=5)
    first = a(body.clone())
    assert torch.equal(first.y, b(body.clone()).y)
    assert not torch.equal(first.y, a(body.clone()).y)  # the next call turns elsewhere
    assert "max_hole_perimeter=inf" in repr(a) and "num_views=2" in repr(a)
    with pytest.raises(ValueError, match="num_views"):
        SimulatedScan(0)
    with pytest.raises(ValueError, match="non-empty data.face"):
        SimulatedScan(1)(Data(pos=body.pos, face=torch.zeros(3, 0, dtype=torch.long)))
    inward = Data(pos=body.pos, face=body.face.flip(0))
    with pytest.raises(ValueError, match="wound"):
        SimulatedScan(1)(inward)


def test_scan_views_add_training_variants():
    from torch_acs.experiment import RunConfig
    from torch_acs.experiment.data import pre_transform_for
    from torch_acs.transforms.scan import SimulatedScan

    cfg = RunConfig(remesh=1000, scan_views="1, 2", scan_hole_limit=2.0)
    assert cfg.scan_view_counts() == (1, 2)
    steps = pre_transform_for(cfg, "train", 3, scan_views=2).transforms
    assert isinstance(steps[0], SimulatedScan)
    assert steps[0].num_views == 2 and steps[0].max_hole_perimeter == 2.0 and steps[0].seed == 3
    assert not isinstance(pre_transform_for(cfg, "test").transforms[0], SimulatedScan)
    for bad in ("1,x", "0", "1,,-2"):
        with pytest.raises(ValueError, match="scan_views"):
            RunConfig(scan_views=bad).resolved()
