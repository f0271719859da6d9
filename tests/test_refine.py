"""ZoomOut refinement of point-to-point maps (torch_acs.refine)."""
import numpy as np
import pytest

from torch_acs.geometry.mesh import mesh_edges
from torch_acs.geometry.primitives import icosphere
from torch_acs.refine import (SpectralBasis, cotangent_stiffness, functional_map,
                              laplacian_basis, zoomout)

K = 40


def _bumpy_sphere():
    """Icosphere (642 vertices) with an asymmetric radial bump: simple spectrum."""
    pos, face = icosphere(3)
    x, y, z = pos.T
    return pos * (1 + 0.25 * x * y + 0.15 * z ** 3 + 0.1 * x)[:, None], face


@pytest.fixture(scope='module')
def pair():
    """Reference mesh and an isometric copy (vertices permuted, rigidly rotated).

    Shape vertex ``i`` corresponds to reference vertex ``perm[i]``.
    """
    pos, face = _bumpy_sphere()
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(pos))
    inverse = np.argsort(perm)
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    pos_s, face_s = pos[perm] @ rot.T + 0.3, inverse[face]
    ref = laplacian_basis(pos, face, K)
    shape = laplacian_basis(pos_s, face_s, K)
    return dict(pos=pos, face=face, perm=perm, ref=ref, shape=shape)


def test_stiffness_is_cotangent_laplacian():
    pos, face = _bumpy_sphere()
    stiff = cotangent_stiffness(pos, face)
    assert abs(stiff - stiff.T).max() < 1e-12
    np.testing.assert_allclose(stiff @ np.ones(len(pos)), 0, atol=1e-10)
    # off-diagonal = -(cot a + cot b) / 2 for one edge, checked directly
    edges = mesh_edges(face)[0]
    i, j = edges[0]
    expect = 0.0
    for f in face:
        if i in f and j in f:
            o = pos[[v for v in f if v not in (i, j)][0]]
            u, v = pos[i] - o, pos[j] - o
            expect -= 0.5 * np.dot(u, v) / np.linalg.norm(np.cross(u, v))
    assert stiff[i, j] == pytest.approx(expect, rel=1e-10)
    # PyG [3, F] layout gives the same matrix
    assert abs(cotangent_stiffness(pos, face.T) - stiff).max() == 0


def test_basis_is_mass_orthonormal(pair):
    ref = pair['ref']
    assert isinstance(ref, SpectralBasis)
    assert ref.evecs.shape == (len(pair['pos']), K)
    gram = ref.evecs.T @ (ref.mass[:, None] * ref.evecs)
    np.testing.assert_allclose(gram, np.eye(K), atol=1e-10)
    assert abs(ref.evals[0]) < 1e-8 and np.all(np.diff(ref.evals) >= -1e-12)
    # really eigenpairs of S phi = lambda M phi
    stiff = cotangent_stiffness(pair['pos'], pair['face'])
    resid = stiff @ ref.evecs - ref.mass[:, None] * ref.evecs * ref.evals
    assert np.abs(resid).max() < 1e-8 * max(1.0, ref.evals.max())
    # torch inputs work
    torch = pytest.importorskip('torch')
    again = laplacian_basis(torch.from_numpy(pair['pos']).float(),
                            torch.from_numpy(pair['face']).T, 5)
    np.testing.assert_allclose(again.evals, ref.evals[:5], rtol=1e-4, atol=1e-6)


def test_true_map_gives_orthogonal_functional_map(pair):
    C = functional_map(pair['perm'], pair['shape'], pair['ref'], 20)
    np.testing.assert_allclose(C.T @ C, np.eye(20), atol=1e-6)


def test_identity_map_is_kept(pair):
    perm = pair['perm']
    out = zoomout(perm, pair['shape'], pair['ref'], k_start=10, k_end=K, step=5)
    np.testing.assert_array_equal(out, perm)
    # the mesh onto itself: identity stays identity
    n = len(perm)
    out = zoomout(np.arange(n), pair['ref'], pair['ref'], k_start=10, k_end=K, step=10)
    np.testing.assert_array_equal(out, np.arange(n))


def test_noisy_map_is_improved(pair):
    perm, face = pair['perm'], pair['face']
    n = len(perm)
    edges = mesh_edges(face)[0]
    neighbours = [[] for _ in range(n)]
    for a, b in edges:
        neighbours[a].append(b)
        neighbours[b].append(a)
    rng = np.random.default_rng(1)
    noisy = perm.copy()
    wrong = rng.choice(n, size=n // 5, replace=False)
    noisy[wrong] = [rng.choice(neighbours[perm[i]]) for i in wrong]
    before = np.mean(noisy == perm)
    assert before == pytest.approx(0.8, abs=0.01)
    out, history = zoomout(noisy, pair['shape'], pair['ref'], k_start=10, k_end=K, step=5,
                           return_history=True)
    after = np.mean(out == perm)
    assert after > 0.98, (before, after)
    assert len(history) == 7 and np.array_equal(history[-1], out)
    assert out.dtype == np.int64 and out.shape == (n,)


def test_plain_array_bases_use_least_squares(pair):
    out = zoomout(pair['perm'], pair['shape'].evecs, pair['ref'].evecs, 10, 20, 10)
    np.testing.assert_array_equal(out, pair['perm'])


def test_argument_checks(pair):
    perm = pair['perm']
    with pytest.raises(ValueError, match='k_end'):
        zoomout(perm, pair['shape'], pair['ref'], 10, K + 5)
    with pytest.raises(ValueError, match='k_start'):
        zoomout(perm, pair['shape'], pair['ref'], 30, 20)
    with pytest.raises(ValueError, match='entries'):
        zoomout(perm[:-1], pair['shape'], pair['ref'], 10, 20)
    with pytest.raises(ValueError, match='outside'):
        zoomout(perm + 1, pair['shape'], pair['ref'], 10, 20)
    with pytest.raises(ValueError, match='k must'):
        laplacian_basis(pair['pos'], pair['face'], len(perm))


def _noisy(perm, face, fraction, seed):
    n = len(perm)
    neighbours = [[] for _ in range(n)]
    for a, b in mesh_edges(face)[0]:
        neighbours[a].append(b)
        neighbours[b].append(a)
    rng = np.random.default_rng(seed)
    noisy = perm.copy()
    wrong = rng.choice(n, size=int(fraction * n), replace=False)
    noisy[wrong] = [rng.choice(neighbours[perm[i]]) for i in wrong]
    return noisy


def test_unit_area_bases_make_zoomout_scale_invariant(pair):
    """A copy at 5 times the size: raw bases disagree by the scale (the map
    degrades), unit-area bases give the same result as the unscaled copy."""
    perm = pair['perm']
    inverse = np.argsort(perm)
    pos_s, face_s = 5.0 * pair['pos'][perm], inverse[pair['face']]
    noisy = _noisy(perm, pair['face'], 0.2, 2)
    raw = zoomout(noisy, laplacian_basis(pos_s, face_s, K), pair['ref'], 10, K, 5)
    ref_unit = laplacian_basis(pair['pos'], pair['face'], K, unit_area=True)
    unit = laplacian_basis(pos_s, face_s, K, unit_area=True)
    scaled = zoomout(noisy, unit, ref_unit, 10, K, 5)
    same_size = zoomout(noisy, laplacian_basis(pair['pos'][perm], face_s, K, unit_area=True),
                        ref_unit, 10, K, 5)
    assert np.mean(scaled == perm) > 0.98
    np.testing.assert_array_equal(scaled, same_size)
    assert np.mean(raw == perm) < np.mean(scaled == perm) - 0.1
    assert unit.mass.sum() == pytest.approx(1.0, rel=1e-12)
