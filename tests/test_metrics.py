import warnings

import numpy as np
import pytest
import scipy.sparse as sp
import torch
from scipy.sparse.csgraph import dijkstra

import torch_acs.metrics.geodesic as geodesic_module
from torch_acs.datasets import default_faust_root, load_faust_mesh
from torch_acs.datasets.synthetic import fibonacci_sphere, sphere_triangulation
from torch_acs.metrics import (REPORT_RADII, GeodesicDistances, default_geodesic_cache_dir,
                               geodesic_errors, heat_geodesic_matrix, princeton_curve,
                               princeton_scores, tear_fraction)

FAUST_ROOT = default_faust_root()
needs_faust = pytest.mark.skipif(
    not (FAUST_ROOT / 'training' / 'registrations' / 'tr_reg_000.ply').is_file(),
    reason=f'MPI-FAUST not found at {FAUST_ROOT} (set TORCH_ACS_FAUST)')

RADIUS = 2.0


def plane_grid(n=41):
    xs = np.linspace(0.0, 1.0, n)
    x, y = np.meshgrid(xs, xs, indexing='ij')
    pos = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return pos, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


@pytest.fixture(scope='module')
def sphere(tmp_path_factory):
    directions = fibonacci_sphere(1500)
    face = sphere_triangulation(directions)
    exact = RADIUS * np.arccos(np.clip(directions @ directions.T, -1.0, 1.0))
    np.fill_diagonal(exact, 0.0)
    cache_dir = tmp_path_factory.mktemp('geodesics')
    return RADIUS * directions, face, exact, GeodesicDistances(RADIUS * directions, face,
                                                                cache_dir=cache_dir, progress=False)


@pytest.mark.parametrize('clamp_to_chord', [False, True])
def test_heat_geodesics_on_a_plane_match_euclidean(clamp_to_chord):
    pos, face = plane_grid()
    geo = GeodesicDistances(pos, face, use_cache=False, progress=False,
                            clamp_to_chord=clamp_to_chord)
    euclidean = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    far = euclidean > 0.2
    relative = np.abs(geo.matrix[far] / euclidean[far] - 1)
    assert relative.mean() < 0.03 and np.percentile(relative, 99) < 0.08
    assert geo.area == pytest.approx(1.0)
    assert geo.diameter == pytest.approx(np.sqrt(2), rel=0.05)


def test_chord_clamp_only_brings_distances_closer(sphere):
    pos, face, exact, _ = sphere
    raw, clamped = (heat_geodesic_matrix(pos, face, progress=False, symmetrize=False,
                                         clamp_to_chord=clamp) for clamp in (False, True))
    raw_error, clamped_error = np.abs(raw - exact), np.abs(clamped - exact)
    assert np.all(clamped_error <= raw_error + 1e-5)
    short = (exact > 0) & (exact < 0.25)  # about one ring
    assert np.mean(raw_error[short] / exact[short]) > 0.05  # the heat method's short-range bias
    assert np.mean(clamped_error[short] / exact[short]) < 0.01


def test_heat_geodesics_on_a_sphere_match_great_circles(sphere):
    pos, face, exact, geo = sphere
    far = exact > 0.3
    relative = np.abs(geo.matrix[far] / exact[far] - 1)
    assert relative.mean() < 0.03 and np.percentile(relative, 99) < 0.08
    assert geo.diameter == pytest.approx(np.pi * RADIUS, rel=0.03)
    assert geo.sqrt_area == pytest.approx(np.sqrt(4 * np.pi) * RADIUS, rel=0.01)
    assert geo.matrix.dtype == np.float32 and geo.matrix.shape == (1500, 1500)
    np.testing.assert_array_equal(geo.matrix, geo.matrix.T)
    assert np.all(np.diag(geo.matrix) == 0)
    np.testing.assert_allclose(geo([0, 5], [7, 9]), geo.matrix[[0, 5], [7, 9]])


def test_geodesic_cache_is_reused_keyed_and_atomic(sphere, tmp_path, monkeypatch):
    pos, face, _, geo = sphere
    assert geo.cache_path.is_file()
    # Nothing but the cache file itself (no temporary leftovers).
    assert [p.name for p in geo.cache_path.parent.iterdir()] == [geo.cache_path.name]
    monkeypatch.setattr(geodesic_module, 'heat_geodesic_matrix',
                        lambda *a, **k: pytest.fail('recomputed'))
    again = GeodesicDistances(torch.from_numpy(pos), torch.from_numpy(face.T.copy()),  # PyG layout
                              cache_dir=geo.cache_path.parent)
    assert again.cache_path == geo.cache_path
    np.testing.assert_array_equal(again.matrix, geo.matrix)
    moved = pos.copy()
    moved[0] += 1e-3
    assert GeodesicDistances.mesh_hash(moved, face) != GeodesicDistances.mesh_hash(pos, face)


def test_corrupt_geodesic_cache_is_recomputed(tmp_path):
    pos, face = plane_grid(9)
    first = GeodesicDistances(pos, face, cache_dir=tmp_path, progress=False)
    first.cache_path.write_bytes(first.cache_path.read_bytes()[:200])
    with pytest.warns(UserWarning, match='unreadable'):
        second = GeodesicDistances(pos, face, cache_dir=tmp_path, progress=False)
    np.testing.assert_allclose(second.matrix, first.matrix)
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        GeodesicDistances(pos, face, cache_dir=tmp_path, progress=False)


@pytest.mark.parametrize('damage', ['float64', 'wrong shape', 'pickled'])
def test_a_geodesic_cache_file_of_the_wrong_kind_is_recomputed(tmp_path, damage):
    pos, face = plane_grid(9)
    first = GeodesicDistances(pos, face, cache_dir=tmp_path, progress=False)
    matrix = first.matrix
    bad = {'float64': matrix.astype(np.float64), 'wrong shape': matrix[:-1, :-1],
           'pickled': np.array([matrix], dtype=object)}[damage]
    with open(first.cache_path, 'wb') as stream:
        np.save(stream, bad, allow_pickle=True)
    with pytest.warns(UserWarning, match='cache file .* computing the geodesic distances') \
            as caught:
        second = GeodesicDistances(pos, face, cache_dir=tmp_path, progress=False)
    assert caught[0].filename == __file__
    np.testing.assert_allclose(second.matrix, matrix)


def test_an_unwritable_geodesic_cache_folder_warns_and_computes(tmp_path):
    pos, face = plane_grid(9)
    blocker = tmp_path / 'a file'
    blocker.write_text('in the way')
    with pytest.warns(UserWarning, match='could not write the cache file .* geodesic'):
        got = GeodesicDistances(pos, face, cache_dir=blocker / 'geo', progress=False)
    want = GeodesicDistances(pos, face, use_cache=False, progress=False)
    np.testing.assert_array_equal(got.matrix, want.matrix)


def test_default_geodesic_cache_dir(monkeypatch, tmp_path):
    monkeypatch.setenv('TORCH_ACS_CACHE', str(tmp_path))
    assert default_geodesic_cache_dir() == tmp_path / 'geodesics'
    monkeypatch.delenv('TORCH_ACS_CACHE')
    monkeypatch.delenv('XDG_CACHE_HOME', raising=False)
    assert default_geodesic_cache_dir().parts[-3:] == ('.cache', 'torch_acs', 'geodesics')


def test_perfect_prediction(sphere):
    *_, geo = sphere
    target = torch.arange(1500)
    result = princeton_curve(target, target, geo)
    assert result['acc_0'] == 1.0 and result['acc_0.01'] == 1.0
    np.testing.assert_array_equal(result['curve'], np.ones(101))
    np.testing.assert_allclose(result['thresholds'], np.linspace(0, 0.1, 101))


def test_curve_matches_analytic_errors(sphere):
    """Predictions at known great-circle distances give a known curve."""
    pos, _, exact, geo = sphere
    rng = np.random.default_rng(0)
    target = rng.integers(0, 1500, size=4000)
    pred = np.where(rng.random(4000) < 0.3, target, rng.integers(0, 1500, size=4000))
    # Many wrong matches should be near misses: use a random neighbour within a small radius.
    near = rng.random(4000) < 0.5
    for k in np.flatnonzero(near & (pred != target)):
        candidates = np.flatnonzero(exact[target[k]] < 0.4)
        pred[k] = rng.choice(candidates)
    result = princeton_curve(pred, target, geo)
    true_errors = exact[pred, target] / (np.sqrt(4 * np.pi) * RADIUS)
    thresholds = result['thresholds']
    lower = np.array([np.mean(true_errors <= 0.97 * r - 1e-3) for r in thresholds])
    upper = np.array([np.mean(true_errors <= 1.03 * r + 1e-3) for r in thresholds])
    assert np.all(result['curve'] >= lower - 0.01) and np.all(result['curve'] <= upper + 0.01)
    assert result['acc_0'] == pytest.approx(np.mean(pred == target))
    assert np.all(np.diff(result['curve']) >= 0)
    assert 0 < result['acc_0'] <= result['acc_0.01'] < result['curve'][-1] < 1


def test_diameter_and_raw_normalisation(sphere):
    *_, geo = sphere
    pred, target = np.array([0, 1, 2]), np.array([10, 1, 700])
    raw = geodesic_errors(pred, target, geo, normalise=None)
    np.testing.assert_allclose(raw, geo.matrix[pred, target])
    np.testing.assert_allclose(geodesic_errors(pred, target, geo, 'diameter'), raw / geo.diameter)
    np.testing.assert_allclose(geodesic_errors(pred, target, geo), raw / geo.sqrt_area)
    np.testing.assert_allclose(geodesic_errors(pred, target, geo.matrix, 'diameter'),
                               raw / geo.matrix.max())
    with pytest.raises(TypeError, match='sqrt_area'):
        princeton_curve(pred, target, geo.matrix)
    with pytest.raises(TypeError, match='integers'):
        princeton_curve(pred.astype(float), target, geo)
    with pytest.raises(IndexError):
        princeton_curve(np.array([1500]), np.array([0]), geo)


def test_symmetric_flips_count_as_wrong():
    """On a plane, the mirror map x -> 1 - x is an isometry; it must not score."""
    pos, face = plane_grid(21)
    geo = GeodesicDistances(pos, face, use_cache=False, progress=False)
    lookup = {tuple(np.round(p[:2], 6)): i for i, p in enumerate(pos)}
    mirror = np.array([lookup[(round(1.0 - x, 6), round(y, 6))] for x, y, _ in pos])
    target = np.arange(len(pos))
    result = princeton_curve(mirror, target, geo)
    assert result['acc_0'] == pytest.approx(21 / len(pos))  # only the mirror line itself
    assert result['curve'][-1] < 0.2  # flips are far off, whatever their isometry


@pytest.fixture(scope='module')
def faust_geodesics(tmp_path_factory):
    reference = load_faust_mesh(0)
    return reference, GeodesicDistances(reference.pos, reference.face, progress=False,
                                         cache_dir=tmp_path_factory.mktemp('faust_geodesics'))


@pytest.mark.slow  # about 10-15 s: all-pairs heat geodesics on 6890 vertices, once per module
@needs_faust
def test_faust_geodesics_are_bounded_by_euclid_and_edge_paths(faust_geodesics):
    reference, geo = faust_geodesics
    pos, face = reference.pos.double().numpy(), reference.face.numpy().T
    assert geo.matrix.shape == (6890, 6890)
    edges = np.concatenate([face[:, [0, 1]], face[:, [1, 2]], face[:, [2, 0]]])
    lengths = np.linalg.norm(pos[edges[:, 0]] - pos[edges[:, 1]], axis=1)
    graph = sp.csr_matrix((lengths, (edges[:, 0], edges[:, 1])), shape=(6890, 6890))
    sources = np.arange(0, 6890, 689)
    along_edges = dijkstra(graph, directed=False, indices=sources)
    heat = geo.matrix[sources].astype(np.float64)
    euclid = np.linalg.norm(pos[sources][:, None] - pos[None], axis=2)
    assert np.all(heat >= euclid - 1e-6)  # a surface path is never shorter than a chord
    far = euclid > 0.05
    ratio = heat[far] / along_edges[far]  # nor longer than an edge path
    assert np.percentile(ratio, 99) < 1.05 and ratio.max() < 1.12
    assert np.median(ratio) > 0.9  # edge paths overshoot only mildly
    assert geo.sqrt_area == pytest.approx(np.sqrt(0.5 * np.linalg.norm(np.cross(
        pos[face[:, 1]] - pos[face[:, 0]], pos[face[:, 2]] - pos[face[:, 0]]), axis=1).sum()))


@pytest.mark.slow
@needs_faust
def test_faust_left_right_flip_is_penalised(faust_geodesics):
    """Mirror the reference across its own plane of symmetry: a nearly
    isometric self-map that the protocol must not forgive."""
    reference, geo = faust_geodesics
    pos = reference.pos.double().numpy()
    from scipy.spatial import cKDTree
    centred = pos - pos.mean(0)
    # FAUST's x axis is the body's left-right axis.
    mirrored = centred * np.array([-1.0, 1.0, 1.0])
    flip = cKDTree(centred).query(mirrored)[1]
    result = princeton_curve(flip, np.arange(6890), geo)
    assert result['acc_0'] < 0.05
    assert result['curve'][-1] < 0.5


def test_unlabelled_targets_are_left_out():
    """target == -1 (no ground truth) counts in no rate and no mean, whatever pred says."""
    rng = np.random.default_rng(1)
    points = rng.normal(size=(30, 3))
    matrix = np.linalg.norm(points[:, None] - points[None], axis=2)  # a metric, zero diagonal
    target = rng.integers(0, 30, size=(2, 50))
    pred = np.where(rng.random((2, 50)) < 0.4, target, rng.integers(0, 30, size=(2, 50)))
    target[:, ::3] = -1
    pred[0, ::6] = -1  # predictions at unlabelled vertices may be anything
    labelled = target != -1
    expected = matrix[pred[labelled], target[labelled]] / 2.0
    errors = geodesic_errors(pred, target, matrix, normalise=2.0)
    np.testing.assert_allclose(errors, expected)
    thresholds = np.linspace(0, 1.5, 7)
    result = princeton_curve(torch.from_numpy(pred), torch.from_numpy(target), matrix,
                             normalise=2.0, thresholds=thresholds)
    np.testing.assert_allclose(result['curve'], [np.mean(expected <= r) for r in thresholds])
    assert result['num_labelled'] == labelled.sum() == expected.size
    assert result['acc_0'] == pytest.approx(np.mean(pred[labelled] == target[labelled]))
    assert result['acc_0.01'] == pytest.approx(np.mean(expected <= 0.01))
    assert result['mean_error'] == pytest.approx(expected.mean())
    with pytest.raises(ValueError, match='no labelled'):
        princeton_curve(pred, np.full_like(target, -1), matrix, normalise=None)
    with pytest.raises(IndexError):  # -1 is the only marker; other negatives are errors
        princeton_curve(pred, np.where(labelled, target, -2), matrix, normalise=None)
    with pytest.raises(IndexError):  # a labelled vertex needs a real prediction
        princeton_curve(np.where(labelled, -1, pred), target, matrix, normalise=None)


def test_princeton_scores_count_errors_at_each_radius():
    rng = np.random.default_rng(4)
    points = rng.normal(size=(40, 3))
    matrix = np.linalg.norm(points[:, None] - points[None], axis=2)
    target = rng.integers(0, 40, size=300)
    pred = np.where(rng.random(300) < 0.3, target, rng.integers(0, 40, size=300))
    target[::7] = -1  # unlabelled: left out
    keep = target >= 0
    errors = matrix[pred[keep], target[keep]] / 8.0
    radii = (0.0, 0.1, 0.25, 0.5)
    scores = princeton_scores(pred, target, matrix, normalise=8.0, radii=radii)
    assert list(scores) == ['mean_error', 'acc_0', 'acc_0.1', 'acc_0.25', 'acc_0.5']
    assert scores['mean_error'] == pytest.approx(errors.mean())
    for r in radii:
        assert scores[f'acc_{r:g}'] == pytest.approx(np.mean(errors <= r))
    assert 0 < scores['acc_0'] < scores['acc_0.25'] < scores['acc_0.5'] < 1
    # The default radii are the tables' columns, and agree with the curve.
    curve = princeton_curve(pred, target, matrix, normalise=8.0,
                            thresholds=np.asarray(REPORT_RADII))
    default = princeton_scores(pred, target, matrix, normalise=8.0)
    np.testing.assert_allclose([default[f'acc_{r:g}'] for r in REPORT_RADII], curve['curve'])


def _unit_sphere(n=800):
    directions = fibonacci_sphere(n)
    return directions, sphere_triangulation(directions)


def test_tear_fraction_zero_for_the_identity_and_scale_free():
    pos, face = _unit_sphere()
    identity = np.arange(len(pos))
    assert tear_fraction(pos, face, pos, identity) == 0.0
    # the same mesh as the reference at another scale, faces as PyG stores them
    assert tear_fraction(3.0 * pos, torch.from_numpy(face.T), 0.01 * pos,
                         torch.from_numpy(identity)) == 0.0


def test_tear_fraction_counts_the_edges_along_a_swapped_seam():
    pos, face = _unit_sphere()
    # A map that is the identity on x < 0 and the mirror x -> -x on x > 0:
    # both halves map smoothly onto the same half, and the edges crossing
    # x = 0 stay short, so nothing tears.  Rotating the mirrored half by
    # 180 degrees about x instead tears every edge crossing x = 0 away from
    # the x axis.
    mirror = np.argmin(np.linalg.norm(pos[:, None] * [-1, 1, 1] - pos[None], axis=2), axis=1)
    turned = np.argmin(np.linalg.norm(pos[:, None] * [-1, -1, -1] - pos[None], axis=2), axis=1)
    right = pos[:, 0] > 0
    folded = np.where(right, mirror, np.arange(len(pos)))
    torn = np.where(right, turned, np.arange(len(pos)))
    assert tear_fraction(pos, face, pos, folded) < 0.01
    edges = np.unique(np.sort(np.concatenate([face[:, [0, 1]], face[:, [1, 2]],
                                              face[:, [2, 0]]]), axis=1), axis=0)
    crossing = right[edges[:, 0]] != right[edges[:, 1]]
    # on the seam the two ends land about 2 |y, z| apart, i.e. far for most of it
    far = crossing & (np.linalg.norm(pos[edges[:, 0], 1:], axis=1) > 0.3)
    fraction = tear_fraction(pos, face, pos, torn)
    assert far.mean() * 0.9 <= fraction <= crossing.mean() + 1e-12
    assert fraction > 0.02


def test_tear_fraction_rejects_bad_input():
    pos, face = _unit_sphere(200)
    identity = np.arange(len(pos))
    with pytest.raises(ValueError, match='entries for'):
        tear_fraction(pos, face, pos, identity[:-1])
    with pytest.raises(ValueError, match='outside the reference'):
        tear_fraction(pos, face, pos[:10], identity)
    with pytest.raises(ValueError, match='non-empty'):
        tear_fraction(pos, np.zeros((0, 3), np.int64), pos, identity)
    with pytest.raises(ValueError, match='factor'):
        tear_fraction(pos, face, pos, identity, factor=0)
