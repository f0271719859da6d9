"""torch_acs.pretrained: the shipped FAUST model on meshes it was never trained on
(a FAUST test shape remeshed to another resolution, shuffled, scaled and moved)."""
import numpy as np
import pytest
import torch
from torch_geometric.data import Data

from conftest import requires_faust, split_at_seam, write_off
from torch_acs.metrics import GeodesicDistances, princeton_curve
from torch_acs.pretrained import faust_correspondence, load_weights

pytestmark = requires_faust


@pytest.fixture(scope="module")
def model():
    return faust_correspondence()


@pytest.fixture(scope="module")
def template():
    from torch_acs.datasets.faust import load_faust_mesh

    return load_faust_mesh(0)


@pytest.fixture(scope="module")
def geodesic(template):
    return GeodesicDistances(template.pos, template.face, progress=False)


def scored(pred, truth, geodesic, label):
    """Princeton curve of ``pred`` (printed as ``label``) and ``{threshold: accuracy}``."""
    res = princeton_curve(pred, truth, geodesic)
    curve = dict(zip(np.round(res["thresholds"], 6), res["curve"]))
    print(f"{label}: acc@0 {curve[0.0]:.4f}, acc@0.05 {curve[0.05]:.4f}, "
          f"acc@0.1 {curve[0.1]:.4f}, mean {res['mean_error']:.4f}")
    return res, curve


@pytest.fixture(scope="module")
def unseen():
    """FAUST tr_reg_085 (a test shape) remeshed to about 3000 vertices (training used
    4000), vertices shuffled, scaled by 1.3 and moved; labels by closest point."""
    from benchmarks.resolution import remeshed_shape
    from torch_acs.datasets.faust import load_faust_mesh

    reg = load_faust_mesh(85)
    return remeshed_shape(reg.pos.double().numpy(), reg.face.numpy().T, 3000, seed=0,
                          scale=1.3, shift=[0.2, -0.1, 0.5])


def test_predicts_a_template_vertex_for_every_vertex(model, unseen):
    mesh, _ = unseen
    pred = model.predict(mesh)
    assert pred.dtype == torch.long and pred.shape == (mesh.num_nodes,)
    assert int(pred.min()) >= 0 and int(pred.max()) < 6890
    assert model.info["num_classes"] == 6890 and model.info["trained_on"]


def test_accuracy_on_an_unseen_remeshed_shape(model, unseen, geodesic):
    mesh, truth = unseen
    res, curve = scored(model.predict(mesh), truth, geodesic, "plain")
    # Bounds below what the shipped weights measured here (README: mean error
    # and acc@0.05 of this very test), far above chance (mean error ~0.5).
    assert res["mean_error"] < MEAN_ERROR_BOUND, res["mean_error"]
    assert curve[0.05] > ACC_005_BOUND, curve[0.05]


def test_zoomout_refinement_on_an_unseen_remeshed_shape(model, unseen, template, geodesic,
                                                        monkeypatch):
    """predict(refine='zoomout') with the FAUST template as the default reference."""
    mesh, truth = unseen
    res, curve = scored(model.predict(mesh, refine="zoomout"), truth, geodesic, "zoomout")
    assert res["mean_error"] < REFINED_MEAN_ERROR_BOUND, res["mean_error"]
    assert curve[0.05] > REFINED_ACC_005_BOUND, curve[0.05]
    assert curve[0.1] > REFINED_ACC_01_BOUND, curve[0.1]
    # the default reference is read and its basis computed once per model
    import torch_acs.datasets.faust as faust_module

    monkeypatch.setattr(faust_module, "load_faust_mesh",
                        lambda *a, **k: pytest.fail("the template was read again"))
    assert model._reference_basis(None) is model._ref_basis[1]
    monkeypatch.undo()
    with pytest.raises(ValueError, match="refine must be"):
        model.predict(mesh, refine="pmf")
    wrong = Data(pos=template.pos[:100], face=template.face[:, :10])
    with pytest.raises(ValueError, match="6890 classes"):
        model.predict(mesh, refine="zoomout", reference=wrong)


def test_symmetric_zoomout_on_an_unseen_remeshed_shape(model, unseen, geodesic):
    """predict(refine='symmetric-zoomout'): a right map stays right (the mirrored-part
    repairs are tested in test_refine_symmetry), the symmetry is computed once."""
    mesh, truth = unseen
    res, curve = scored(model.predict(mesh, refine="symmetric-zoomout"), truth, geodesic,
                        "symmetric-zoomout")
    assert res["mean_error"] < REFINED_MEAN_ERROR_BOUND, res["mean_error"]
    assert curve[0.05] > REFINED_ACC_005_BOUND, curve[0.05]
    assert curve[0.1] > REFINED_ACC_01_BOUND, curve[0.1]
    symmetry = model._reference_symmetry(None)
    assert model._reference_symmetry(None) is symmetry and symmetry.shape == (6890,)


def test_orient_undoes_a_turn_about_the_vertical_axis(model, unseen, geodesic):
    """The unseen mesh turned to face backwards: the plain map breaks down (the
    input includes coordinates), predict(orient=True) finds the turn back and
    scores as well as the plain map of the mesh as it was."""
    import math

    from torch_acs.pretrained.model import rotate_about_y

    mesh, truth = unseen
    turned = Data(pos=rotate_about_y(mesh.pos, math.pi), face=mesh.face)
    plain = princeton_curve(model.predict(turned), truth, geodesic)
    res = princeton_curve(model.predict(turned, orient=True), truth, geodesic)
    curve = dict(zip(np.round(res["thresholds"], 6), res["curve"]))
    print(f"orient on the turned mesh: mean {res['mean_error']:.4f}, acc@0.05 "
          f"{curve[0.05]:.4f}; plain on it: mean {plain['mean_error']:.4f}")
    assert res["mean_error"] < MEAN_ERROR_BOUND, res["mean_error"]
    assert curve[0.05] > ACC_005_BOUND, curve[0.05]
    assert plain["mean_error"] > 3 * res["mean_error"], plain["mean_error"]
    # the turn found is the one applied, undone (the mesh faced like the template)
    back = model.oriented(turned).yaw
    assert abs(math.remainder(back + math.pi, 2 * math.pi)) < math.radians(25), back


def test_a_quarter_turn_is_warned_about_and_orient_turns_it_back(model, unseen, geodesic):
    """The unseen mesh turned by 270 degrees about +y: the network maps it half right,
    so well that the torso residual stays under UPRIGHT_RESIDUAL (README, "Up axis"),
    but the torso fits only turned by most of the quarter turn: predict warns that the
    body faces another way, and without the warning for the mesh as it was; orient=True
    maps it about as well as the mesh as it was."""
    import math
    import warnings

    from torch_acs.pretrained.model import TURNED_DEGREES, rotate_about_y

    def predict_noting_turns(mesh, **options):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            pred = model.predict(mesh, **options)
        return pred, [str(w.message) for w in caught if "turned by" in str(w.message)]

    mesh, truth = unseen
    alone, notes = predict_noting_turns(mesh)
    assert notes == []
    turned = Data(pos=rotate_about_y(mesh.pos, math.radians(270)), face=mesh.face)
    plain, notes = predict_noting_turns(turned)
    assert len(notes) == 1 and "orient=True" in notes[0], notes
    degrees = float(notes[0].split("turned by ")[1].split(" degrees")[0])
    assert TURNED_DEGREES < degrees <= 90.0, degrees
    facing, notes = predict_noting_turns(turned, orient=True)
    assert notes == []
    errors = {name: princeton_curve(pred, truth, geodesic)["mean_error"]
              for name, pred in (("as given", alone), ("turned", plain), ("oriented", facing))}
    print("quarter turn:", errors)
    assert errors["turned"] > 3 * errors["as given"], errors
    assert errors["oriented"] < errors["as given"] + 0.005, errors


def _disguised(mesh, seed=4):
    """``mesh`` split at a seam, its vertices and faces shuffled and wound the other
    way: ``(Data, source)``, ``source`` the vertex of ``mesh`` each vertex copies."""
    pos, face, source = split_at_seam(mesh.pos, mesh.face)
    rng = np.random.default_rng(seed)
    perm = torch.from_numpy(rng.permutation(len(pos)))
    face = torch.argsort(perm)[face][[0, 2, 1]][:, torch.from_numpy(rng.permutation(face.size(1)))]
    return Data(pos=pos[perm], face=face), source[perm]


def test_orient_auto_keeps_the_less_torn_map(model, unseen, template, geodesic):
    """orient='auto' returns whichever of the two maps (as given, turned to face
    like the template) tears fewer edges: on the mesh turned backwards that is
    the turned one, which scores like the plain map of the mesh as it was."""
    import math

    from torch_acs.metrics import tear_fraction
    from torch_acs.pretrained.model import rotate_about_y

    mesh, truth = unseen
    turned = Data(pos=rotate_about_y(mesh.pos, math.pi), face=mesh.face)
    plain, oriented = model.predict(turned), model.predict(turned, orient=True)
    auto = model.predict(turned, orient="auto")
    tears = [tear_fraction(turned.pos, turned.face, template.pos, m) for m in (plain, oriented)]
    print(f"tear fractions: plain {tears[0]:.4f}, oriented {tears[1]:.4f}")
    assert tears[1] < tears[0]
    assert torch.equal(auto, oriented)
    assert princeton_curve(auto, truth, geodesic)["mean_error"] < MEAN_ERROR_BOUND
    # the turn and the choice are made on the canonical mesh: a seam-split, shuffled,
    # inward-wound copy of the file gets the same map
    disguised, source = _disguised(turned)
    assert torch.equal(model.predict(disguised, orient="auto"), auto[source])
    # on the mesh as given both maps agree closely; auto returns one of them
    given = model.predict(mesh, orient="auto")
    assert torch.equal(given, model.predict(mesh)) or torch.equal(
        given, model.predict(mesh, orient=True))
    with pytest.raises(ValueError, match="orient must be"):
        model.predict(mesh, orient="yes")


def test_files_and_data_give_the_same_prediction(model, unseen, tmp_path):
    mesh, _ = unseen
    path = tmp_path / "scan.off"
    write_off(path, mesh.pos, mesh.face.T)
    from_file = model.predict(path)
    from_data = model.predict(Data(pos=torch.tensor(np.loadtxt(path, skiprows=2,
                                                               max_rows=mesh.num_nodes),
                                                    dtype=torch.float32), face=mesh.face))
    assert torch.equal(from_file, from_data)
    # georeferenced (4,200 km from the origin): the file is read in float64, as
    # the positions the mesh had (float32 would round them by 0.25 m, at chance)
    far = mesh.pos.double() + torch.tensor([3e5, 0.0, 4.2e6], dtype=torch.float64)
    write_off(path, far, mesh.face.T)
    assert torch.equal(model.predict(path), model.predict(Data(pos=far, face=mesh.face)))


def test_vertex_order_winding_and_seams_do_not_change_the_map(model, unseen):
    """The remesher depends on the order of its input and the operators on the winding
    sense: predict works on the canonical representative, so a shuffled vertex and face
    list, triangles wound inward, or the surface split along a seam (its vertices
    duplicated, as exporters do at texture seams) give the same map."""
    mesh, _ = unseen
    pos, face = mesh.pos, mesh.face
    base = model.predict(mesh)
    rng = np.random.default_rng(3)
    perm = torch.from_numpy(rng.permutation(mesh.num_nodes))
    inverse = torch.argsort(perm)
    shuffled = inverse[face][:, torch.from_numpy(rng.permutation(face.size(1)))]
    assert torch.equal(model.predict(Data(pos=pos[perm], face=shuffled)), base[perm])
    assert torch.equal(model.predict(Data(pos=pos, face=face[[0, 2, 1]])), base)
    # seam: the vertices of a thin slab get copies, used by the faces on one side
    split_pos, split, source = split_at_seam(pos, face)
    out = model.predict(Data(pos=split_pos, face=split))
    assert torch.equal(out, base[source])
    # refinement runs on the canonical mesh as well (a cut surface would change ZoomOut's
    # basis); a vertex in no face is named in a warning and keeps the network's map
    refined = model.predict(mesh, refine="zoomout")
    far = torch.tensor([[5.0, 5.0, 5.0]])
    with pytest.warns(UserWarning, match=r"vertices: \[%d\] of the mesh are in no" % len(split_pos)) \
            as record:
        out = model.predict(Data(pos=torch.cat([split_pos, far]), face=split), refine="zoomout")
    assert sum("in no" in str(w.message) for w in record) == 1  # once, about the mesh as given
    assert torch.equal(out[:-1], refined[source])
    with pytest.raises(TypeError, match="bfloat16"):
        model.prepare(Data(pos=pos.to(torch.bfloat16), face=face))


def test_holes_are_closed_before_the_features(model, unseen, geodesic):
    """Three holes of 6 cm radius (7.8 in the mesh's units: it is scaled by 1.3) cut out
    of the unseen shape: its spectral features change over the whole surface, and
    the map with them; closed first (the default), the map is about the whole
    shape's again, on the vertices left."""
    from benchmarks.scan_defects import cut_holes, spaced_vertices
    from torch_acs.geometry.holes import boundary_loops

    mesh, truth = unseen
    pos, face = mesh.pos.double().numpy(), mesh.face.numpy().T
    centres = pos[spaced_vertices(pos, 3, 0.3 * 1.3, seed=0)]
    cut_pos, cut_face, kept = cut_holes(pos, face, centres, 0.06 * 1.3)
    assert len(boundary_loops(cut_face, len(cut_pos))) == 3  # the test's premise
    holed = Data(pos=torch.tensor(cut_pos, dtype=torch.float32),
                 face=torch.from_numpy(cut_face.T.copy()))
    closed = scored(model.predict(mesh)[kept], truth[kept], geodesic, "no holes")[0]
    with pytest.warns(UserWarning, match="3 holes .*: 3 were closed"):
        filled = scored(model.predict(holed), truth[kept], geodesic, "holes filled")[0]
    default, model.max_hole_perimeter = model.max_hole_perimeter, None
    try:
        with pytest.warns(UserWarning, match="left open"):
            left_open = scored(model.predict(holed), truth[kept], geodesic, "holes open")[0]
    finally:
        model.max_hole_perimeter = default
    # measured here (2026-12-22): no holes 0.0178, filled 0.0182 (fans: 0.0179), open 0.0488
    assert filled["mean_error"] < closed["mean_error"] + 0.005, filled["mean_error"]
    assert left_open["mean_error"] > filled["mean_error"] + 0.01, left_open["mean_error"]


def test_predict_repairs_a_holed_mesh_once(model, unseen, monkeypatch):
    """With warnings on, predict needs the repair for the warning text and for the
    network's input: it runs once, and the warning still names the holes; a
    changed hole limit repairs again."""
    import torch_acs.geometry.holes as holes
    from benchmarks.scan_defects import cut_holes, spaced_vertices

    mesh, _ = unseen
    pos, face = mesh.pos.double().numpy(), mesh.face.numpy().T
    centres = pos[spaced_vertices(pos, 2, 0.3 * 1.3, seed=1)]
    cut_pos, cut_face, _ = cut_holes(pos, face, centres, 0.05 * 1.3)
    holed = Data(pos=torch.tensor(cut_pos, dtype=torch.float32),
                 face=torch.from_numpy(cut_face.T.copy()))
    calls = []
    original = holes.repaired_surface

    def counted(*args, **kwargs):
        calls.append(args[3] if len(args) > 3 else kwargs.get("max_hole_perimeter"))
        return original(*args, **kwargs)

    monkeypatch.setattr(holes, "repaired_surface", counted)
    model._last_repair = None
    with pytest.warns(UserWarning, match="2 holes .*: 2 were closed"):
        first = model.predict(holed)
    assert calls == [model.max_hole_perimeter], calls
    assert torch.equal(model.predict(holed), first)  # warnings and all, from the kept repair
    assert len(calls) == 1, calls
    default, model.max_hole_perimeter = model.max_hole_perimeter, None
    try:
        with pytest.warns(UserWarning, match="left open"):
            model.predict(holed)
    finally:
        model.max_hole_perimeter = default
    assert calls[1:] == [None], calls


def test_scans_from_a_few_views_are_closed_like_holes(model, unseen, geodesic):
    """What four horizontal views of the unseen shape record together (front-on,
    unoccluded faces): slits at grazing angles, some touching at vertices.  By
    default they are unpinched and zipped shut (ear clipping) and the map is
    about the closed shape's; fans from each slit's centre span the slits'
    length and cost more."""
    from benchmarks.scan_defects import face_subset
    from torch_acs.geometry.holes import boundary_loops, unpinched
    from torch_acs.geometry.scans import scanned_faces, view_directions

    mesh, truth = unseen
    pos, face = mesh.pos.double().numpy(), mesh.face.numpy().T
    seen = scanned_faces(pos, face, view_directions(4, np.radians(20)),
                         cell=0.0025 * 1.3, tolerance=0.015 * 1.3)
    part_pos, part_face, kept = face_subset(pos, face, seen)
    # the test's premise: several holes, some touching at a vertex
    assert len(boundary_loops(part_face[unpinched(part_pos, part_face)], len(part_pos))) > \
        len(boundary_loops(part_face, len(part_pos))) > 3
    scan = Data(pos=torch.tensor(part_pos, dtype=torch.float32),
                face=torch.from_numpy(part_face.T.copy()))
    closed = scored(model.predict(mesh)[kept], truth[kept], geodesic, "closed")[0]
    with pytest.warns(UserWarning, match="holes of the mesh touch at vertices"):
        zipped = scored(model.predict(scan), truth[kept], geodesic, "4 views, ears")[0]
    default, model.hole_filling = model.hole_filling, "fan"
    try:
        fans = scored(model.predict(scan), truth[kept], geodesic, "4 views, fans")[0]
    finally:
        model.hole_filling = default
    # measured here: the shipped K = 16 network (2026-12-23) zipped 0.0104, fans 0.0131;
    # the earlier K = 8 one (2026-12-22) closed 0.0181, zipped 0.0213, fans 0.0390
    assert zipped["mean_error"] < closed["mean_error"] + 0.006, zipped["mean_error"]
    assert fans["mean_error"] > zipped["mean_error"] + 0.002, fans["mean_error"]


def test_a_single_view_scan_is_closed_and_named_partial(model, unseen):
    """One view of the unseen shape leaves one rim of about 7 sqrt(area): it is
    closed like any hole (the default) and the warning says the scan is partial;
    with a finite max_hole_perimeter below it, it stays open, named as well."""
    from benchmarks.scan_defects import face_subset
    from torch_acs.geometry.holes import boundary_loops
    from torch_acs.geometry.scans import visible_faces
    from torch_acs.pretrained.model import PARTIAL_SCAN_RIM

    mesh, _ = unseen
    pos, face = mesh.pos.double().numpy(), mesh.face.numpy().T
    seen = visible_faces(pos, face, [0.0, 0.0, 1.0], cell=0.0025 * 1.3, tolerance=0.015 * 1.3)
    part_pos, part_face, _ = face_subset(pos, face, seen)
    closed_pos, closed_face, notes = model._repaired(part_pos, part_face)
    assert boundary_loops(closed_face, len(closed_pos)) == []
    assert any(f"longer than {PARTIAL_SCAN_RIM:g} sqrt(area): a large part" in n for n in notes)
    default, model.max_hole_perimeter = model.max_hole_perimeter, PARTIAL_SCAN_RIM
    try:
        open_pos, open_face, notes = model._repaired(part_pos, part_face)
    finally:
        model.max_hole_perimeter = default
    assert len(boundary_loops(open_face, len(open_pos))) >= 1
    assert any("longer stayed open" in n and "a large part" in n for n in notes)


def test_normal_noise_moves_each_vertex_along_its_normal():
    """On a sphere the normals are radial (within the triangulation's 1 %): the
    offsets are the radii minus one, seeded, with the requested spread."""
    from benchmarks.scan_defects import with_normal_noise
    from torch_acs.geometry.primitives import icosphere

    pos, face = icosphere(4)
    noisy = with_normal_noise(pos, face, 0.01, seed=3)
    radial = np.linalg.norm(noisy, axis=1) - 1.0
    tangential = np.linalg.norm(np.cross(noisy, pos), axis=1)
    assert np.all(tangential <= 0.01 * np.abs(radial) + 1e-12)
    assert 0.009 < radial.std() < 0.011 and abs(radial.mean()) < 0.001
    np.testing.assert_array_equal(noisy, with_normal_noise(pos, face, 0.01, seed=3))
    assert not np.array_equal(noisy, with_normal_noise(pos, face, 0.01, seed=4))


def test_spikes_are_moved_before_the_features(model, unseen, geodesic):
    """1 % of the vertices lifted along their normals by 13 cm (10 cm before the
    fixture's scaling by 1.3): moved back to their neighbours' mean, with a
    warning, the map stays that of the clean mesh; kept, it is several times
    worse (measured: clean 0.0100, moved 0.0103, kept 0.0968)."""
    import warnings

    from benchmarks.scan_defects import with_spikes
    from torch_acs.geometry.spikes import SPIKE_SCORE

    mesh, labels = unseen
    spiked, lifted = with_spikes(mesh.pos.double().numpy(), mesh.face.numpy().T, 0.01, 0.13,
                                 seed=0)
    spiked = Data(pos=torch.tensor(spiked, dtype=torch.float32), face=mesh.face)
    with pytest.warns(UserWarning, match=r"%d vertices.* stand out of the surface as spikes"
                      % len(lifted)):
        moved = scored(model.predict(spiked), labels, geodesic, "spikes moved")[0]
    clean = scored(model.predict(mesh), labels, geodesic, "clean")[0]
    model.max_spike_score = None
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            kept = scored(model.predict(spiked), labels, geodesic, "spikes kept")[0]
    finally:
        model.max_spike_score = SPIKE_SCORE
    assert not any("spikes" in str(w.message) for w in caught)
    assert moved["mean_error"] < clean["mean_error"] + 0.004
    assert kept["mean_error"] > moved["mean_error"] + 0.02
    with pytest.raises(ValueError, match="max_spike_score must be positive"):
        type(model)(model.net, model.config.to_dict(), max_spike_score=0)
    shape, _ = model._canonical_shape(spiked, warn=False)
    keep, pos, _ = model._refinable(shape)  # a refinement's basis sees the moved positions
    from torch_acs.geometry.spikes import despiked

    expected = despiked(shape.pos.double().numpy(), shape.face.numpy().T)
    assert len(expected.moved) == len(lifted) and keep.all()
    np.testing.assert_allclose(pos, expected.pos)


def test_smoothing_takes_out_noise_of_an_edge_length(model, unseen, geodesic):
    """Normal noise of σ = 2.6 cm on the unseen shape (3.4 cm edges after the
    fixture's scaling) spoils the map unsmoothed; 5 Taubin steps of the input
    positions bring it back near the clean map, and so does the default
    ``smoothing="auto"``, which leaves the clean mesh as it is (measured: clean
    0.0100, noisy 0.1258, 5 steps 0.0186, auto 0.0186; smoothing the clean mesh
    by 5 steps gives 0.0124)."""
    import warnings

    from benchmarks.scan_defects import with_normal_noise
    from torch_acs.geometry.smoothing import taubin_smoothed
    from torch_acs.geometry.spikes import despiked

    mesh, labels = unseen
    pos, face = mesh.pos.double().numpy(), mesh.face.numpy().T
    noisy = Data(pos=torch.tensor(with_normal_noise(pos, face, 0.026, seed=0),
                                  dtype=torch.float32), face=mesh.face)
    assert model.smoothing == "auto" and "smoothing='auto'" in repr(model)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            auto = scored(model.predict(noisy), labels, geodesic, "noisy, auto")[0]
            auto_clean = model.predict(mesh)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.smoothing = 0
            assert "smoothing=0" in repr(model)
            plain = scored(model.predict(noisy), labels, geodesic, "noisy")[0]
            clean_pred = model.predict(mesh)
            clean = scored(clean_pred, labels, geodesic, "clean")[0]
            model.smoothing = 5
            assert "smoothing=5" in repr(model)
            smoothed = scored(model.predict(noisy), labels, geodesic, "noisy, smoothed")[0]
            shape, _ = model._canonical_shape(noisy, warn=False)
            keep, refined_pos, _ = model._refinable(shape)  # a refinement's basis too
    finally:
        model.smoothing = "auto"
    notes = [str(w.message) for w in caught if "Taubin steps" in str(w.message)]
    assert len(notes) == 1, notes  # said once, for the noisy mesh only
    assert plain["mean_error"] > 0.06 and keep.all()
    assert smoothed["mean_error"] < min(0.3 * plain["mean_error"], clean["mean_error"] + 0.015)
    assert auto["mean_error"] < min(0.3 * plain["mean_error"], clean["mean_error"] + 0.015)
    assert torch.equal(auto_clean, clean_pred)  # the clean mesh is mapped as given
    shape_face = shape.face.numpy().T  # smoothed after the spikes are moved (noise this
    despiked_pos = despiked(shape.pos.double().numpy(), shape_face).pos  # large has some)
    np.testing.assert_allclose(refined_pos, taubin_smoothed(despiked_pos, shape_face, 5))
    for bad in (-1, 2.5, True, "Auto"):
        with pytest.raises(ValueError, match="smoothing must be a whole number"):
            model.smoothing = bad
        with pytest.raises(ValueError, match="smoothing must be a whole number"):
            type(model)(model.net, model.config.to_dict(), smoothing=bad)
    assert model.smoothing == "auto"


def test_small_pieces_are_left_out_and_mapped_to_the_closest_body_point(model, unseen,
                                                                       geodesic):
    """A 3.9 cm sphere of debris (a scanned prop) beside the unseen shape: it is left
    out of the network's input, the body's map stays about what it is without it,
    and the sphere's vertices get the map of the body point closest to them."""
    from benchmarks.scan_defects import with_debris

    mesh, truth = unseen
    pos, face = mesh.pos.double().numpy(), mesh.face.numpy().T
    debris_pos, debris_face = with_debris(pos, face, 0.03 * 1.3, seed=0)
    scan = Data(pos=torch.tensor(debris_pos, dtype=torch.float32),
                face=torch.from_numpy(debris_face.T.copy()))
    body = mesh.num_nodes
    alone = scored(model.predict(mesh), truth, geodesic, "body alone")[0]
    with pytest.warns(UserWarning, match="1 of the mesh's 2 connected pieces .* left out"):
        pred = model.predict(scan)
    with_prop = scored(pred[:body], truth, geodesic, "body beside debris")[0]
    assert with_prop["mean_error"] < alone["mean_error"] + 0.004, with_prop["mean_error"]
    nearest = np.linalg.norm(debris_pos[body:, None] - pos[None], axis=2).argmin(axis=1)
    apart = geodesic(pred[body:], truth[torch.from_numpy(nearest)])
    assert float(apart.max()) < 0.15, float(apart.max())  # ~ the error of a body vertex
    # measured here (2026-12-22): body alone 0.0181, beside the debris 0.0181 (the
    # debris kept in the input, min_piece_area=None: 0.0217)
    # ZoomOut's basis leaves the debris out as well (kept in it: 0.0186 against 0.0169)
    refined_alone = model.predict(mesh, refine="symmetric-zoomout")
    refined = model.predict(scan, refine="symmetric-zoomout")
    a = scored(refined_alone, truth, geodesic, "refined alone")[0]["mean_error"]
    b = scored(refined[:body], truth, geodesic, "refined beside debris")[0]["mean_error"]
    assert b < a + 0.0005, (a, b)


def test_test_time_remeshes_average_probabilities(model, unseen, geodesic):
    """predict(remeshes=R) averages the class probabilities of the deterministic remesh
    and R - 1 jittered ones: the first equals the plain map, the average is a
    distribution, reproducible, and on the unseen shape no worse than one remesh."""
    mesh, truth = unseen
    one = model.scores(mesh)
    assert torch.equal(model.scores(mesh, remeshes=1), one)
    three = model.scores(mesh, remeshes=3)
    assert three.shape == one.shape
    np.testing.assert_allclose(three.exp().sum(dim=1).numpy(), 1.0, rtol=1e-4)
    pred = model.predict(mesh, remeshes=3)
    assert torch.equal(pred, three.argmax(dim=1))
    assert torch.equal(pred, model.predict(mesh, remeshes=3))  # seeded
    single = scored(one.argmax(dim=1), truth, geodesic, "one remesh")[0]
    averaged = scored(pred, truth, geodesic, "three remeshes")[0]
    # measured here (2026-12-22): 0.0181 with one remesh, 0.0168 with three
    assert averaged["mean_error"] < single["mean_error"] + 0.001, averaged["mean_error"]
    # a jittered remesh alone gives another map (else the average would be no average)
    jittered = model.prepare(mesh, _variant=1)
    assert jittered.num_nodes != model.prepare(mesh).num_nodes
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="remeshes must be a positive int"):
            model.predict(mesh, remeshes=bad)


def test_weights_round_trip(model, tmp_path):
    from torch_acs.pretrained import export_weights

    path = tmp_path / "w.pt"
    export_weights(path, model.net, model.config.to_dict(), model.info)
    again = load_weights(path)
    for (k, a), b in zip(model.net.state_dict().items(), again.net.state_dict().values()):
        assert torch.equal(a, b), k
    with pytest.raises(ValueError, match="not a torch_acs-pretrained"):
        torch.save({"format": "other"}, tmp_path / "bad.pt")
        load_weights(tmp_path / "bad.pt")


# Measured with the shipped weights (the 20-epoch 3a run) on this very mesh (2026-12-20,
# torch 2.13 CPU, predict on the canonical mesh): mean error 0.0181, acc@0 34.6 %, acc@0.05
# 95.0 %, acc@0.1 99.4 %; the bounds leave room for round-off differences between machines
# (remesher, eigen-solver, BLAS). The same mesh turned by 180 degrees: plain map mean error
# 0.293, orient=True 0.0182.
MEAN_ERROR_BOUND = 0.025
ACC_005_BOUND = 0.91
# predict(refine="zoomout") measured on the same mesh: mean error 0.0168, acc@0.05 96.4 %,
# acc@0.1 99.9 % (the acc bounds lie above the plain map's figures, so the refinement must
# help to pass).
REFINED_MEAN_ERROR_BOUND = 0.021
REFINED_ACC_005_BOUND = 0.955
REFINED_ACC_01_BOUND = 0.995


def test_benchmark_commands_score_what_predict_returns(model, geodesic, tmp_path):
    """``benchmarks predict`` and ``benchmarks scan-defects`` on one shape: the rows
    are the Princeton scores of the model's own predict on it."""
    import json

    from benchmarks import predict as predict_cli
    from benchmarks import scan_defects
    from torch_acs.datasets.faust import load_faust_mesh
    from torch_acs.metrics import princeton_scores

    out = tmp_path / "predict.json"
    predict_cli.main(["--dataset", "faust", "--limit", "1", "--remeshes", "1",
                      "--out", str(out)])
    row = json.loads(out.read_text())["rows"]["remeshes=1 refine=none"]
    shape = load_faust_mesh(80)
    direct = princeton_scores(model.predict(shape), torch.arange(6890), geodesic)
    assert row["mean_error"] == pytest.approx(direct["mean_error"], abs=1e-9)
    out = tmp_path / "defects.json"
    scan_defects.main(["--shapes", "85", "--hole-radius", "0.06", "--views", "4",
                       "--noise", "0.003", "--jitter", "0.003", "--spikes", "0.01",
                       "--spike-height", "0.1", "--out", str(out)])
    result = json.loads(out.read_text())
    errors = result["per_shape"][0]["mean_error"]
    assert set(errors) == {"closed", "holes r=0.06 filled", "holes r=0.06 open",
                           "partial 4 views", "partial 4 views, rims over 2 sqrt(area) open",
                           "debris left out", "debris kept", "fin left out", "fin kept",
                           "soup welded", "soup exact weld", "noise s=0.003", "jitter s=0.003",
                           "spikes h=0.1 p=0.01 moved", "spikes h=0.1 p=0.01 kept"}
    assert errors["holes r=0.06 filled"] < errors["holes r=0.06 open"]
    assert errors["fin left out"] == pytest.approx(errors["closed"], abs=1e-9)
    assert errors["soup welded"] < errors["closed"] + 0.003 < errors["soup exact weld"] - 0.2
    assert errors["partial 4 views"] < errors["closed"] + 0.01
    assert errors["noise s=0.003"] < errors["closed"] + 0.005  # measured 0.0115 vs 0.0100
    assert errors["jitter s=0.003"] < errors["closed"] + 0.005  # measured 0.0103
    assert (errors["spikes h=0.1 p=0.01 moved"] + 0.02 < errors["spikes h=0.1 p=0.01 kept"])
    assert result["rows"]["closed"]["mean_error"] == pytest.approx(errors["closed"])


def test_a_reference_file_is_read_once_and_again_when_it_changes(model, template, unseen,
                                                                 tmp_path, monkeypatch):
    """``predict(..., reference=path, refine=...)`` asks for the reference several
    times (basis, warnings, the map's target): the file is read once, gives the
    map of the same mesh passed as ``Data``, and is read again once rewritten."""
    import os

    from torch_acs.io import read_mesh
    from torch_acs.pretrained import model as model_module

    path = tmp_path / "template.off"
    write_off(path, template.pos.double(), template.face.t())
    reads = []
    real_read = model_module._read

    def counted(p):
        reads.append(p)
        return real_read(p)

    monkeypatch.setattr(model_module, "_read", counted)
    mesh, _ = unseen
    by_path = model.predict(mesh, refine="zoomout", reference=path)
    assert len(reads) == 1
    given = read_mesh(path, dtype=torch.float64)
    assert torch.equal(by_path, model.predict(mesh, refine="zoomout", reference=given))
    model._reference(path)
    assert len(reads) == 1
    stat = os.stat(path)
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10 ** 9))
    model._reference(path)
    assert len(reads) == 2


def test_layout_type_and_batch_errors_name_the_fix(model, template):
    from torch_geometric.data import Batch

    with pytest.raises(ValueError, match=r"got \[13776, 3\]; it looks like \[F, 3\]: pass "
                                         r"data.face.t\(\)"):
        model.predict(Data(pos=template.pos, face=template.face.t()))
    with pytest.raises(TypeError, match="data.pos must be a torch.Tensor, got ndarray; wrap it"):
        model.predict(Data(pos=template.pos.numpy(), face=template.face))
    two = Batch.from_data_list([Data(pos=template.pos, face=template.face)] * 2)
    with pytest.raises(ValueError, match="this Batch holds 2: call it on each"):
        model.predict(two)


def test_warnings_for_two_bodies_coarse_meshes_and_float16(model, template):
    """Named before any network pass (the checks of the canonical mesh)."""
    from torch_acs.geometry import MeshWarning

    pos, face = template.pos, template.face
    two = Data(pos=torch.cat([pos, pos + torch.tensor([1.5, 0.0, 0.0])]),
               face=torch.cat([face, face + pos.size(0)], dim=1))
    with pytest.warns(MeshWarning, match="2 connected pieces of at least 0.1 .* one pass"):
        model._canonical(two)
    default, model.min_piece_area = model.min_piece_area, None
    try:  # counted whatever the small-piece setting
        notes = model._repaired(two.pos.double().numpy(), two.face.numpy().T)[2]
        assert any("2 connected pieces" in note for note in notes), notes
    finally:
        model.min_piece_area = default
    with pytest.warns(MeshWarning, match="float16"):
        model._canonical(Data(pos=pos.half(), face=face))
    from benchmarks.resolution import remeshed_shape

    coarse, _ = remeshed_shape(pos.double().numpy(), face.numpy().T, 600, seed=0)
    with pytest.warns(MeshWarning, match=f"only {coarse.num_nodes} vertices"):
        model._canonical(coarse)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the registration itself: none of these
        model._canonical(Data(pos=pos, face=face))


def test_a_mesh_far_from_the_origin_is_centred_in_float64(model, template):
    """Georeferenced float64 positions 100 km from the origin: centred before the
    float32 network input rounds their detail away (it rounded them to about 8 mm
    and collapsed faces); near the origin nothing changes."""
    from torch_acs.pretrained.model import far_offset

    pos = template.pos.double() + torch.tensor([1e5, 2e3, -5e4], dtype=torch.float64)
    assert far_offset(template.pos.numpy()) is None
    canon = model._canonical(Data(pos=pos, face=template.face), warn=False)
    near = model._canonical(Data(pos=template.pos.double(), face=template.face), warn=False)
    assert np.abs(canon.pos.mean(axis=0)).max() < 1e-9
    np.testing.assert_allclose(canon.pos - canon.pos.mean(axis=0),
                               near.pos - near.pos.mean(axis=0), atol=1e-9)
    data = model.prepare(Data(pos=pos, face=template.face))
    here = model.prepare(Data(pos=template.pos.double(), face=template.face))
    # the network's input of the far mesh is that of the mesh near the origin
    # (the remesh sees the same surface up to a translation and float64 rounding)
    assert data.num_nodes == here.num_nodes
    np.testing.assert_allclose(data.x.numpy(), here.x.numpy(), atol=1e-3)
    shape, _ = model._canonical_shape(Data(pos=pos.float(), face=template.face), warn=False)
    assert shape.pos.dtype == torch.float64  # the centring's precision is kept


def test_a_fin_and_corners_a_roundoff_apart_are_repaired(model, unseen, geodesic):
    """A triangle hung on an edge of the unseen shape (a non-manifold edge, which
    the remesher refuses) is left out with a warning; the same shape written as
    a triangle soup whose corners differ by up to 1e-7 of the body's size (as an
    STL exporter can leave them) is welded back. Both maps stay those of the shape
    as given; welding identical positions only maps the soup at chance."""
    mesh, truth = unseen
    pos, face = mesh.pos.double().numpy(), mesh.face.numpy().T
    alone = scored(model.predict(mesh), truth, geodesic, "as given")[0]["mean_error"]
    a, b, c = face[100]
    normal = np.cross(pos[b] - pos[a], pos[c] - pos[a])
    tip = (pos[a] + pos[b]) / 2 + 0.04 * normal / np.linalg.norm(normal)
    finned = Data(pos=torch.tensor(np.concatenate([pos, [tip]]), dtype=torch.float32),
                  face=torch.from_numpy(np.concatenate([face, [[a, b, len(pos)]]]).T.copy()))
    with pytest.warns(UserWarning, match="1 faces of the mesh hang on non-manifold edges"):
        pred = model.predict(finned)
    fin = scored(pred[:len(pos)], truth, geodesic, "with a fin")[0]["mean_error"]
    assert fin < alone + 0.002, (alone, fin)
    rng = np.random.default_rng(0)
    size = np.linalg.norm(pos.max(axis=0) - pos.min(axis=0))
    corners = pos[face.ravel()] + rng.uniform(-1e-7, 1e-7, (face.size, 3)) * size
    soup = Data(pos=torch.from_numpy(corners), face=torch.arange(face.size).reshape(-1, 3).T)
    corner_truth = truth[torch.from_numpy(face.ravel())]
    welded = scored(model.predict(soup), corner_truth, geodesic, "soup")[0]["mean_error"]
    assert welded < alone + 0.003, (alone, welded)
    exact_only = load_weights_like(model, weld_tolerance=0.0)
    with pytest.warns(UserWarning):  # every face its own piece: many small ones left out
        apart = scored(exact_only.predict(soup), corner_truth, geodesic, "soup unwelded")[0]
    assert apart["mean_error"] > 0.3, apart["mean_error"]
    # measured here (2026-12-23): as given 0.0181, with the fin 0.0181, soup welded 0.0181,
    # unwelded 0.5145 (tr_reg_080 / 084 / 088, soups of 1e-7 m: within 0.0006 of as given)


def load_weights_like(model, **options):
    from torch_acs.pretrained.model import CorrespondenceModel

    return CorrespondenceModel(model.net, model.config.to_dict(), model.info,
                               max_hole_perimeter=model.max_hole_perimeter,
                               min_piece_area=model.min_piece_area,
                               hole_filling=model.hole_filling, **options)


def test_a_mesh_not_upright_is_warned_about_and_orient_upright_finds_its_up(model, unseen,
                                                                           geodesic):
    """The unseen shape written +z up (as many scanners write bodies): the plain map
    is poor and predict says why; orient="upright" (24 rotations tried) maps it about
    as well as the shape as given, and does not warn."""
    import warnings

    from torch_acs.pretrained.model import UP_TURNS, turned_about_centroid

    mesh, truth = unseen
    alone = scored(model.predict(mesh), truth, geodesic, "as given")[0]["mean_error"]
    z_up = Data(pos=turned_about_centroid(mesh.pos, torch.tensor(UP_TURNS["+z"]).T),
                face=mesh.face)
    with pytest.warns(UserWarning, match="torso fits the reference's torso badly"):
        plain = scored(model.predict(z_up), truth, geodesic, "+z up")[0]["mean_error"]
    assert plain > 0.1, plain
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = model.predict(z_up, orient="upright")
    assert not [w for w in caught if "torso fits" in str(w.message)]
    upright = scored(found, truth, geodesic, "+z up, orient='upright'")[0]["mean_error"]
    assert upright < alone + 0.005, (alone, upright)
    # measured here (2026-12-23): as given 0.0181, +z up 0.1817 plain, 0.0184 upright


def test_a_remesh_cache_folder_keeps_every_map(model, unseen, tmp_path, monkeypatch):
    """``remesh_cache``: each remesh (the deterministic one, and each jittered one of
    ``remeshes > 1``) is stored once and read back; the maps are the uncached ones."""
    import torch_acs.geometry.remesh as remesh_module

    mesh, _ = unseen
    base, averaged = model.predict(mesh), model.predict(mesh, remeshes=2)
    cached = load_weights_like(model)
    assert cached.remesh_cache is None
    cached.remesh_cache = tmp_path / "remesh"
    assert cached.remesh_cache == tmp_path / "remesh"
    assert torch.equal(cached.predict(mesh), base)
    assert len(list((tmp_path / "remesh").glob("*.npz"))) == 1
    computed = []
    original = remesh_module._remesh_without_jitter
    monkeypatch.setattr(remesh_module, "_remesh_without_jitter",
                        lambda *a: computed.append(1) or original(*a))
    assert torch.equal(cached.predict(mesh), base) and not computed
    assert torch.equal(cached.predict(mesh, remeshes=2), averaged) and len(computed) == 1
    assert len(list((tmp_path / "remesh").glob("*.npz"))) == 2
    cached.remesh_cache = None
    assert torch.equal(cached.predict(mesh), base) and len(computed) == 2
