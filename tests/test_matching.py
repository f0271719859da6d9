"""torch_acs.pretrained.matching: maps between two meshes through the shipped model's
reference classes (``CorrespondenceModel.match``), against closest-point ground truth
on FAUST test shapes at another resolution and of another person."""
import numpy as np
import pytest
import torch
from torch_geometric.data import Data

from conftest import requires_faust, split_at_seam, write_off
from torch_acs.pretrained.matching import class_peaks


def test_class_peaks_are_the_argmax_of_each_column_of_a_dense_softmax():
    rng = np.random.default_rng(0)
    scores = rng.normal(scale=3.0, size=(40, 7))
    prob = np.exp(scores - scores.max(axis=1, keepdims=True))
    prob /= prob.sum(axis=1, keepdims=True)
    assert np.array_equal(class_peaks(torch.from_numpy(scores)), prob.argmax(axis=0))
    allowed = rng.random(40) < 0.5
    rows = np.flatnonzero(allowed)
    expected = rows[prob[rows].argmax(axis=0)]
    assert np.array_equal(class_peaks(torch.from_numpy(scores), allowed), expected)
    # the peak is of the probability, not of the raw score: a row with large scores for
    # every class is not every class's peak
    scores = torch.tensor([[10.0, 10.0], [0.0, -5.0], [-5.0, 0.0]])
    assert class_peaks(scores).tolist() == [1, 2]
    # ties go to the lowest row
    assert class_peaks(torch.zeros(3, 2)).tolist() == [0, 0]


def test_class_peaks_refuse_empty_input():
    with pytest.raises(ValueError, match=r"\[N, C\] with N > 0"):
        class_peaks(torch.zeros(0, 4))
    with pytest.raises(ValueError, match="no vertex is allowed"):
        class_peaks(torch.zeros(3, 4), np.zeros(3, dtype=bool))


@pytest.fixture(scope="module")
def model():
    from torch_acs.pretrained import faust_correspondence

    return faust_correspondence()


@pytest.fixture(scope="module")
def source():
    """FAUST tr_reg_085 (a test shape: person 8) remeshed to about 3000 vertices,
    shuffled, scaled by 1.3 and moved; ``truth``: the registration vertex (= template
    vertex) closest to each vertex."""
    from benchmarks.resolution import remeshed_shape
    from torch_acs.datasets.faust import load_faust_mesh

    reg = load_faust_mesh(85)
    return remeshed_shape(reg.pos.double().numpy(), reg.face.numpy().T, 3000, seed=0,
                          scale=1.3, shift=[0.2, -0.1, 0.5])


def _error(pred, truth, target):
    from torch_acs.metrics import GeodesicDistances, princeton_scores

    return princeton_scores(pred, truth, GeodesicDistances(target.pos, target.face,
                                                           progress=False))


# Bounds above what the shipped weights measured here (2026-12-24: same person
# 0.0091 / 0.0080, person 9 0.0137 / 0.0162 without / with ZoomOut; acc@0.05 97-99.8 %),
# far below chance (about 0.5).
@requires_faust
@pytest.mark.parametrize("person, refine, bound", [
    (85, None, 0.015), (85, "zoomout", 0.015), (90, None, 0.02), (90, "zoomout", 0.025)])
def test_maps_another_resolution_and_another_person(model, source, person, refine, bound):
    """Source: person 8 at 3000 vertices; target: the registration of the same pose
    (6890 vertices, another triangulation) or of person 9 (tr_reg_090), whose vertex
    i is the same body point as the source's truth vertex i."""
    from torch_acs.datasets.faust import load_faust_mesh

    mesh, truth = source
    target = load_faust_mesh(person)
    pred = model.match(mesh, target, refine=refine)
    assert pred.dtype == torch.long and pred.shape == (mesh.num_nodes,)
    assert 0 <= int(pred.min()) and int(pred.max()) < target.num_nodes
    scores = _error(pred, truth, target)
    print(person, refine, scores["mean_error"], scores["acc_0.05"])
    assert scores["mean_error"] < bound and scores["acc_0.05"] > 0.95


@requires_faust
def test_the_answer_follows_both_meshes_vertex_order_and_seams(model, source):
    """Shuffling the target's vertices permutes the answer's values, shuffling the
    source's permutes its entries, exactly (both are made canonical first); a target
    cut along a seam (duplicated vertices) gives vertices at the same positions."""
    from torch_acs.datasets.faust import load_faust_mesh

    mesh, _ = source
    target = load_faust_mesh(90)
    base = model.match(mesh, target)
    rng = np.random.default_rng(5)
    perm = torch.from_numpy(rng.permutation(target.num_nodes))
    shuffled = Data(pos=target.pos[perm], face=torch.argsort(perm)[target.face])
    assert torch.equal(perm[model.match(mesh, shuffled)], base)
    perm_s = torch.from_numpy(rng.permutation(mesh.num_nodes))
    shuffled_s = Data(pos=mesh.pos[perm_s], face=torch.argsort(perm_s)[mesh.face])
    assert torch.equal(model.match(shuffled_s, target), base[perm_s])
    split_pos, split, _ = split_at_seam(target.pos, target.face)
    out = model.match(mesh, Data(pos=split_pos, face=split))
    assert torch.equal(split_pos[out], target.pos[base])


@requires_faust
def test_the_target_runs_through_the_network_once(model, source, monkeypatch, tmp_path):
    """Matching many meshes to one target reuses its network pass (the same answer
    as computed afresh); another target, or other options, compute theirs. A file
    and the Data it holds are the same target."""
    from torch_acs.datasets.faust import load_faust_mesh

    mesh, _ = source
    target32 = load_faust_mesh(90)
    target = Data(pos=target32.pos.double(), face=target32.face)
    model._match_target = None
    calls = []
    original = type(model)._oriented_scores

    def counted(self, shape, *args):
        calls.append(shape.num_nodes)
        return original(self, shape, *args)

    monkeypatch.setattr(type(model), "_oriented_scores", counted)
    first = model.match(mesh, target, refine=None)
    assert len(calls) == 2
    path = tmp_path / "target.off"
    write_off(path, target.pos, target.face.t())
    assert torch.equal(model.match(mesh, path, refine=None), first)  # read as float64
    assert len(calls) == 3
    model.match(mesh, target32, refine=None)  # other positions (float32): computed
    assert len(calls) == 5 and calls.count(target.num_nodes) == 2
    model.match(mesh, target, refine=None, remeshes=2)
    assert len(calls) == 7
    limit = model.max_hole_perimeter
    try:  # another repair setting: computed again
        model.max_hole_perimeter = 3.0
        model.match(mesh, target, refine=None, remeshes=2)
        assert len(calls) == 9
    finally:
        model.max_hole_perimeter = limit


@requires_faust
def test_bad_options_are_refused(model, source):
    mesh, _ = source
    with pytest.raises(ValueError, match="refine must be None, 'zoomout'"):
        model.match(mesh, mesh, refine="pmf")
    with pytest.raises(ValueError, match="orient must be"):
        model.match(mesh, mesh, orient="sideways")
    with pytest.raises(ValueError, match="remeshes must be a positive int"):
        model.match(mesh, mesh, remeshes=0)


@requires_faust
def test_benchmark_scores_what_match_returns(model, tmp_path):
    """``benchmarks match`` on one FAUST test registration: its row is the Princeton
    score of ``model.match(shape, template)`` on the template."""
    import json

    from benchmarks import match as match_cli
    from torch_acs.datasets.faust import load_faust_mesh
    from torch_acs.metrics import GeodesicDistances, princeton_scores

    out = tmp_path / "match.json"
    match_cli.main(["--dataset", "faust", "--limit", "1", "--refine", "none",
                    "--out", str(out)])
    result = json.loads(out.read_text())
    template, shape = load_faust_mesh(0), load_faust_mesh(80)
    pred = model.match(Data(pos=shape.pos.double(), face=shape.face),
                       Data(pos=template.pos.double(), face=template.face), refine=None)
    direct = princeton_scores(pred, torch.arange(6890),
                              GeodesicDistances(template.pos, template.face, progress=False))
    assert result["rows"]["none"]["mean_error"] == pytest.approx(direct["mean_error"], abs=1e-9)
    assert result["shapes"] == ["tr_reg_080"] and result["per_shape"][0]["vertices"] == 6890


def test_same_label_vertex_against_a_loop():
    from benchmarks.match import same_label_vertex

    rng = np.random.default_rng(2)
    source = torch.from_numpy(rng.integers(-1, 30, size=200))
    target = torch.from_numpy(rng.integers(-1, 30, size=150))
    expected = []
    for label in source.tolist():
        hits = [w for w, t in enumerate(target.tolist()) if t == label and label >= 0]
        expected.append(hits[0] if hits else -1)
    assert same_label_vertex(source, target).tolist() == expected
    assert same_label_vertex(source, torch.full((5,), -1)).tolist() == [-1] * 200


def test_pair_jobs_cover_each_pair_once_grouped_by_target():
    from benchmarks.match import pair_jobs

    jobs = pair_jobs(20, "all")
    assert len(jobs) == 190 and len({frozenset(j) for j in jobs}) == 190
    assert all(i < j for i, j in jobs)
    targets = [j for _, j in jobs]
    assert targets == sorted(targets)  # each target's sources in one run
    assert pair_jobs(3, "consecutive") == [(0, 1), (1, 2), (2, 0)]
    with pytest.raises(ValueError, match="consecutive"):
        pair_jobs(3, "random")


def test_the_refinement_basis_is_of_the_capped_surface(model, monkeypatch):
    """A sphere with a hole: the refinement's mesh is closed by caps that add no
    vertex, and keeps every face of the input; with ``max_hole_perimeter=None``
    it is the holed input itself."""
    from torch_acs.geometry.holes import boundary_loops
    from torch_acs.geometry.primitives import icosphere

    pos, face = icosphere(3)
    centre = np.argmax(pos[:, 2])
    near = np.linalg.norm(pos - pos[centre], axis=1) < 0.35
    holed = face[~near[face].any(axis=1)]
    used = np.unique(holed)
    remap = np.full(len(pos), -1)
    remap[used] = np.arange(len(used))
    shape = Data(pos=torch.from_numpy(pos[used]), face=torch.from_numpy(remap[holed].T.copy()))
    assert len(boundary_loops(remap[holed], len(used))) == 1
    keep, part_pos, part_face = model._refinable(shape)
    assert keep.all() and np.array_equal(part_pos, pos[used])
    assert boundary_loops(part_face, len(used)) == []  # closed, no vertex added
    rows = {tuple(sorted(f)) for f in part_face.tolist()}
    assert {tuple(sorted(f)) for f in remap[holed].tolist()} <= rows
    assert len(part_face) > len(holed)
    monkeypatch.setattr(model, "max_hole_perimeter", None)
    keep, _, part_face = model._refinable(shape)
    assert keep.all() and np.array_equal(part_face, remap[holed])


# Bounds above what the shipped weights measured here (2026-12-24: 0.0128 / 0.0114 mean
# error, acc@0.05 96.1 / 93.9 % without / with ZoomOut), far below chance (about 0.5).
@requires_faust
def test_scans_of_two_people_are_matched_and_scored_on_the_closed_bodies(model, tmp_path):
    """``benchmarks match --pairs --scan-views 4`` on FAUST tr_reg_080 -> tr_reg_081
    (registrations: vertex i is the same body point on both, an independent truth):
    the scans are parts of the bodies, the row is the Princeton score of
    ``model.match`` between the two scans over the source vertices whose counterpart
    the target's scan recorded, and it is far below chance."""
    import json

    from benchmarks import match as match_cli
    from benchmarks.match import scanned
    from torch_acs.datasets.faust import load_faust_mesh
    from torch_acs.metrics import GeodesicDistances, princeton_scores

    source, target = load_faust_mesh(80), load_faust_mesh(81)
    scan_s, rec_s = scanned(source, 4, seed=0)
    scan_t, rec_t = scanned(target, 4, seed=1)
    assert torch.equal(scan_s.pos, source.pos.double()[rec_s])
    assert 0.5 * source.num_nodes < scan_s.num_nodes < source.num_nodes  # a part, not all
    again, rec_again = scanned(source, 4, seed=0)
    assert torch.equal(again.face, scan_s.face) and torch.equal(rec_again, rec_s)
    out = tmp_path / "pairs.json"
    match_cli.main(["--dataset", "faust", "--limit", "2", "--pairs", "all", "--scan-views", "4",
                    "--refine", "none", "zoomout", "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["shapes"] == ["tr_reg_080 -> tr_reg_081"] and result["scan_views"] == 4
    seen = torch.zeros(target.num_nodes, dtype=torch.bool)
    seen[rec_t] = True
    truth = torch.where(seen[rec_s], rec_s, torch.full_like(rec_s, -1))
    geodesic = GeodesicDistances(target.pos, target.face, progress=False)
    assert result["per_shape"][0]["scored"] == pytest.approx(float(seen[rec_s].float().mean()))
    for refine in ("none", "zoomout"):
        pred = rec_t[model.match(scan_s, scan_t, refine=None if refine == "none" else refine)]
        direct = princeton_scores(pred, truth, geodesic)
        row = result["rows"][refine]
        assert row["mean_error"] == pytest.approx(direct["mean_error"], abs=1e-9)
        print(refine, row["mean_error"], row["acc_0.05"])
        assert row["mean_error"] < 0.05 and row["acc_0.05"] > 0.8
