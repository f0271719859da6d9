"""Mirrored maps to a symmetric reference (torch_acs.refine.symmetry).

The reference is an icosphere deformed by a radial factor that is even in x
and nothing else: the vertex set is mapped onto itself by x -> -x exactly (the
icosahedron and its subdivisions are), so the true left-right symmetry is a
known permutation, and no other reflection or rotation maps the shape to itself.
"""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from conftest import REPO
from torch_acs.datasets import default_faust_remeshed_root, default_faust_root
from torch_acs.geometry.primitives import icosphere
from torch_acs.refine import (consistently_oriented, laplacian_basis, map_dirichlet_energy,
                              orientation_reversed, reflective_symmetry, reversed_fraction,
                              refine_point_map, symmetric_zoomout, zoomout)


requires_faust_r = pytest.mark.skipif(
    not (default_faust_remeshed_root() / 'vtx_5k' / 'corres' / 'sampleID.vts').is_file()
    or not (default_faust_root() / 'training' / 'registrations' / 'tr_reg_000.ply').is_file(),
    reason='FAUST_r or the FAUST template not found (set TORCH_ACS_FAUST_R, TORCH_ACS_FAUST)')


def _mirror_symmetric_blob():
    pos, face = icosphere(3)
    x, y, z = pos.T
    radius = 1 + 0.3 * x ** 2 + 0.2 * y + 0.15 * z ** 3 + 0.25 * y * z
    return pos * radius[:, None], face


@pytest.fixture(scope='module')
def blob():
    pos, face = _mirror_symmetric_blob()
    reflected = pos * np.array([-1.0, 1.0, 1.0])
    dist, mirror = cKDTree(pos).query(reflected)
    assert dist.max() < 1e-9  # the triangulation is exactly symmetric
    basis = laplacian_basis(pos, face, 60, unit_area=True)
    edge = np.median(np.linalg.norm(pos[face[:, 0]] - pos[face[:, 1]], axis=1))
    return dict(pos=pos, face=face, mirror=mirror, basis=basis, edge=edge)


def _shuffled_copy(pos, face, seed=0):
    """The mesh with its vertices permuted and rigidly moved; query vertex i is
    reference vertex perm[i]."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(pos))
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(rot) < 0:
        rot[:, 0] *= -1  # a rotation, not a reflection
    return pos[perm] @ rot.T + 0.5, np.argsort(perm)[face], perm


def test_reflective_symmetry_finds_the_mirror(blob):
    sigma, info = reflective_symmetry(blob['pos'], blob['face'], k=60, return_info=True)
    assert abs(info['axis'][0]) > 0.999
    assert np.mean(sigma == blob['mirror']) > 0.95
    miss = np.linalg.norm(blob['pos'][sigma] - blob['pos'][blob['mirror']], axis=1)
    assert miss.max() < 2 * blob['edge']
    assert info['involution'] > 0.95 and info['reflection_distance'] < 1e-6
    # a rotated copy: the same permutation, found along the rotated axis
    rng = np.random.default_rng(3)
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    turned, info_t = reflective_symmetry(blob['pos'] @ rot.T, blob['face'], k=60,
                                         return_info=True)
    assert abs(np.dot(info_t['axis'], rot[:, 0])) > 0.999
    assert np.mean(turned == blob['mirror']) > 0.95


def test_reflective_symmetry_with_a_wrong_axis_is_not_the_mirror(blob):
    sigma, info = reflective_symmetry(blob['pos'], blob['face'], axis=2, k=60, return_info=True)
    assert info['axis'] == [0.0, 0.0, 1.0]
    assert info['reflection_distance'] > 10 * 1e-6
    assert np.mean(sigma == blob['mirror']) < 0.5
    with pytest.raises(ValueError, match='axis'):
        reflective_symmetry(blob['pos'], blob['face'], axis=3)
    with pytest.raises(ValueError, match='non-zero'):
        reflective_symmetry(blob['pos'], blob['face'], axis=[0, 0, 0])


def test_orientation_tells_the_mirror_from_the_identity(blob):
    pos, face, mirror = blob['pos'], blob['face'], blob['mirror']
    q_pos, q_face, perm = _shuffled_copy(pos, face)
    assert reversed_fraction(q_pos, q_face, pos, face, perm) == 0.0
    assert not orientation_reversed(q_pos, q_face, pos, face, perm).any()
    mirrored = mirror[perm]
    assert reversed_fraction(q_pos, q_face, pos, face, mirrored) > 0.99
    assert orientation_reversed(q_pos, q_face, pos, face, mirrored).all()
    # either winding sense of either mesh gives the same answer
    flipped = q_face[:, ::-1]
    assert reversed_fraction(q_pos, flipped, pos, face[:, ::-1], mirrored) > 0.99
    assert reversed_fraction(q_pos, flipped, pos, face, perm) == 0.0
    # PyG's [3, F] layout too
    assert orientation_reversed(q_pos, q_face.T, pos, face.T, mirrored).all()


def test_orientation_marks_a_mirrored_part_only(blob):
    pos, face, mirror = blob['pos'], blob['face'], blob['mirror']
    cap = np.abs(pos[:, 0]) > 0.45  # both caps swap (the analogue of swapped legs)
    pred = np.where(cap, mirror, np.arange(len(pos)))
    marked = orientation_reversed(pos, face, pos, face, pred, rings=0)
    middle = np.abs(pos[:, 0]) < 0.15  # the seam's torn triangles blur the band near it
    assert marked[cap].all() and not marked[middle].any()
    assert orientation_reversed(pos, face, pos, face, pred, rings=3)[cap].all()


def test_dirichlet_energy(blob):
    pos, face, mirror = blob['pos'], blob['face'], blob['mirror']
    q_pos, q_face, perm = _shuffled_copy(pos, face)
    assert map_dirichlet_energy(q_pos, q_face, pos, perm) == pytest.approx(1.0, rel=1e-12)
    assert map_dirichlet_energy(2 * q_pos, q_face, pos, perm) == pytest.approx(0.25, rel=1e-12)
    # a mirror image is as smooth as the right map; swapping the caps tears
    assert map_dirichlet_energy(q_pos, q_face, pos, mirror[perm]) == pytest.approx(1.0, rel=1e-9)
    cap = np.abs(pos[perm, 0]) > 0.45
    torn = np.where(cap, mirror[perm], perm)
    assert map_dirichlet_energy(q_pos, q_face, pos, torn) > 1.5


def test_symmetric_zoomout_undoes_a_whole_mirror_image(blob):
    pos, face, mirror, basis = blob['pos'], blob['face'], blob['mirror'], blob['basis']
    q_pos, q_face, perm = _shuffled_copy(pos, face, seed=1)
    q_basis = laplacian_basis(q_pos, q_face, 60, unit_area=True)
    pred = mirror[perm]
    plain = zoomout(pred, q_basis, basis, 10, 60, 5)
    assert np.mean(plain == perm) < 0.1  # ZoomOut keeps the mirror image: it is an isometry
    sym = reflective_symmetry(pos, face, k=60)
    out, info = symmetric_zoomout(pred, q_pos, q_face, pos, face, sym, q_basis, basis, 10, 60,
                                  5, return_info=True)
    assert np.mean(out == perm) > 0.9
    assert info['zoomout_reversed_fraction'] > 0.9 and 'mirrored as a whole' in info['kept']
    assert info['reversed_fraction'] < 0.1


def test_refine_point_map_dispatches_and_computes_the_symmetry_only_when_needed(blob):
    pos, face, mirror, basis = blob['pos'], blob['face'], blob['mirror'], blob['basis']
    q_pos, q_face, perm = _shuffled_copy(pos, face, seed=1)
    q_basis = laplacian_basis(q_pos, q_face, 60, unit_area=True)
    pred = mirror[perm]
    calls = []

    def symmetry():
        calls.append(1)
        return reflective_symmetry(pos, face, k=60)

    shape, target = (q_pos, q_face, q_basis), (pos, face, basis)
    plain = refine_point_map('zoomout', pred, shape, target, symmetry, 10, 60, 5)
    assert not calls
    np.testing.assert_array_equal(plain, zoomout(pred, q_basis, basis, 10, 60, 5))
    sym = refine_point_map('symmetric-zoomout', pred, shape, target, symmetry, 10, 60, 5)
    assert len(calls) == 1 and np.mean(sym == perm) > 0.9
    with pytest.raises(ValueError, match="refine must be None, 'zoomout' or "
                                         "'symmetric-zoomout', got 'pmf'"):
        refine_point_map('pmf', pred, shape, target, symmetry, 10, 60, 5)
    with pytest.raises(ValueError, match='needs a method'):
        refine_point_map(None, pred, shape, target, symmetry, 10, 60, 5)


def test_symmetric_zoomout_from_a_half_mirrored_map(blob):
    # the caps |x| > 0.45 (57 % of the vertices) mirrored: plain ZoomOut settles on the
    # mirror image of the whole shape, which is smooth; the orientation test undoes it
    pos, face, mirror, basis = blob['pos'], blob['face'], blob['mirror'], blob['basis']
    q_pos, q_face, perm = _shuffled_copy(pos, face, seed=2)
    q_basis = laplacian_basis(q_pos, q_face, 60, unit_area=True)
    cap = np.abs(pos[perm, 0]) > 0.45
    pred = np.where(cap, mirror[perm], perm)
    assert np.mean(zoomout(pred, q_basis, basis, 10, 60, 5) == perm) < 0.1
    sym = reflective_symmetry(pos, face, k=60)
    out, info = symmetric_zoomout(pred, q_pos, q_face, pos, face, sym, q_basis, basis, 10, 60,
                                  5, return_info=True)
    assert np.mean(out == perm) > 0.9
    assert map_dirichlet_energy(q_pos, q_face, pos, out) < 1.2


def test_symmetric_zoomout_keeps_a_right_map_and_checks_input(blob):
    pos, face, basis = blob['pos'], blob['face'], blob['basis']
    q_pos, q_face, perm = _shuffled_copy(pos, face, seed=4)
    q_basis = laplacian_basis(q_pos, q_face, 60, unit_area=True)
    sym = reflective_symmetry(pos, face, k=60)
    out, info = symmetric_zoomout(perm, q_pos, q_face, pos, face, sym, q_basis, basis, 10, 60,
                                  5, return_info=True)
    assert np.mean(out == perm) > 0.95 and info['kept'] == 'zoomout'
    with pytest.raises(ValueError, match='symmetry'):
        symmetric_zoomout(perm, q_pos, q_face, pos, face, sym[:-1], q_basis, basis, 10, 60, 5)
    with pytest.raises(ValueError, match='entries'):
        symmetric_zoomout(perm[:-1], q_pos, q_face, pos, face, sym, q_basis, basis, 10, 60, 5)
    # an inconsistently wound mesh gets plain ZoomOut, and says so
    bad = q_face.copy()
    bad[0] = bad[0, ::-1]
    assert not consistently_oriented(bad) and consistently_oriented(q_face)
    out, info = symmetric_zoomout(perm, q_pos, bad, pos, face, sym, q_basis, basis, 10, 60, 5,
                                  return_info=True)
    assert 'inconsistent winding' in info['fallback']


@pytest.fixture(scope='module')
def faust_r_3b():
    """The FAUST_r template with its geodesics, basis and symmetry, and a loader of the
    committed maps of the 3b network (README, remeshing table) for named test shapes."""
    from benchmarks.refine import _split_predictions, load_shapes
    from torch_acs.metrics import GeodesicDistances, princeton_scores

    names, preds, targets = _split_predictions(np.load(
        REPO / 'results' / 'remesh' / 'r3b_30_hks_s0_predictions.npz'))
    _, ref = load_shapes('faust_r', 'test', names[:1])
    geodesic = GeodesicDistances(ref.pos, ref.face, progress=False)
    ref_basis = laplacian_basis(ref.pos, ref.face, 80, unit_area=True)
    sym = reflective_symmetry(ref.pos, ref.face, k=80)

    def shape(name):
        k = names.index(name)
        (mesh,), _ = load_shapes('faust_r', 'test', [name])
        keep = targets[k] >= 0

        def error(p):
            return princeton_scores(p[keep], targets[k][keep], geodesic)['mean_error']

        basis = laplacian_basis(mesh.pos, mesh.face, 80, unit_area=True)
        return mesh, preds[k], basis, error

    return {'ref': ref, 'ref_basis': ref_basis, 'sym': sym, 'shape': shape}


@requires_faust_r
def test_swapped_legs_of_a_sideways_faust_r_pose_are_undone(faust_r_3b):
    """FAUST_r tr_reg_088 (turned sideways) and the committed map of the 3b network:
    plain ZoomOut keeps its legs swapped; the symmetric version finds the right map."""
    ref, ref_basis, sym = faust_r_3b['ref'], faust_r_3b['ref_basis'], faust_r_3b['sym']
    mesh, pred, basis, error = faust_r_3b['shape']('tr_reg_088')
    plain = zoomout(pred, basis, ref_basis)
    out, info = symmetric_zoomout(pred, mesh.pos, mesh.face, ref.pos, ref.face, sym, basis,
                                  ref_basis, return_info=True)
    # measured: raw 0.226, ZoomOut 0.146, symmetric ZoomOut 0.020 (2026-12-18)
    assert error(plain) > 0.1
    assert error(out) < 0.03, info
    assert info['kept'].startswith('repair')
    assert map_dirichlet_energy(mesh.pos, mesh.face, ref.pos, out) < \
        map_dirichlet_energy(mesh.pos, mesh.face, ref.pos, plain)


@requires_faust_r
def test_a_whole_body_mirror_image_of_a_real_map_is_undone(faust_r_3b):
    """The committed 3b map of FAUST_r tr_reg_083 sent through the template's symmetry
    (left and right swapped everywhere, a smooth map): plain ZoomOut keeps it; the
    symmetric version mirrors it back and ends where it ends from the network's map."""
    ref, ref_basis, sym = faust_r_3b['ref'], faust_r_3b['ref_basis'], faust_r_3b['sym']
    mesh, pred, basis, error = faust_r_3b['shape']('tr_reg_083')
    mirrored = sym[pred]
    plain = zoomout(mirrored, basis, ref_basis)
    out, info = symmetric_zoomout(mirrored, mesh.pos, mesh.face, ref.pos, ref.face, sym, basis,
                                  ref_basis, return_info=True)
    # measured (2026-12-20): plain ZoomOut 0.567, symmetric 0.0188 (0.0185 from the
    # network's map itself); before the whole mirror was undone ahead of the repairs
    # (without a ZoomOut after it), 0.025 in Euclidean terms against 0.023
    assert error(plain) > 0.2
    assert info['zoomout_reversed_fraction'] > 0.5 and 'mirrored as a whole' in info['kept']
    assert info['reversed_fraction'] < 0.2
    assert error(out) < 0.03, info
