"""Taubin smoothing against analytic surfaces: noise on a sphere taken out,
the sphere kept (a plain Laplacian shrinks it), and the filter's invariances."""
import numpy as np
import pytest

from torch_acs.geometry.mesh import vertex_normals
from torch_acs.geometry.primitives import icosphere
from torch_acs.geometry.smoothing import TAUBIN_LAMBDA, taubin_smoothed


@pytest.fixture(scope="module")
def noisy_sphere():
    pos, face = icosphere(4)  # 2562 vertices on the unit sphere
    rng = np.random.default_rng(0)
    noisy = pos + rng.normal(0.0, 0.01, len(pos))[:, None] * vertex_normals(pos, face)
    return pos, face, noisy


def radial_error(pos):
    return np.linalg.norm(pos, axis=1) - 1.0


def test_noise_out_radius_kept(noisy_sphere):
    pos, face, noisy = noisy_sphere
    smoothed = taubin_smoothed(noisy, face, 10)
    before, after = radial_error(noisy), radial_error(smoothed)
    assert 0.009 < before.std() < 0.011
    assert after.std() < 0.45 * before.std()  # the noise, seen as the spread of the radius
    assert abs(after.mean()) < 0.002  # the sphere keeps its size
    # as many plain shrinking steps (Laplacian smoothing) pull the sphere in far more
    plain = noisy.copy()
    ring = _ring_means(plain, face)
    for _ in range(20):
        plain = plain + TAUBIN_LAMBDA * (ring(plain) - plain)
    assert -radial_error(plain).mean() > 5 * abs(after.mean())
    # a clean sphere hardly moves: tangentially it is already the neighbours' mean
    assert np.abs(taubin_smoothed(pos, face, 10) - pos).max() < 0.01


def _ring_means(pos, face):
    n = len(pos)
    edges = np.unique(np.sort(np.concatenate([face[:, [0, 1]], face[:, [1, 2]],
                                              face[:, [2, 0]]]), axis=1), axis=0)

    def mean(p):
        total, count = np.zeros_like(p), np.zeros(n)
        for a, b in edges:
            total[a] += p[b]
            total[b] += p[a]
            count[a] += 1
            count[b] += 1
        return total / count[:, None]
    return mean


def test_matches_an_unvectorised_step(noisy_sphere):
    _, face, noisy = noisy_sphere
    ring = _ring_means(noisy, face)
    want = noisy.copy()
    for _ in range(2):
        want = want + 0.4 * (ring(want) - want)
        want = want + -0.45 * (ring(want) - want)
    np.testing.assert_allclose(taubin_smoothed(noisy, face, 2, lam=0.4, mu=-0.45), want,
                               atol=1e-13)


def test_invariances(noisy_sphere):
    _, face, noisy = noisy_sphere
    base = taubin_smoothed(noisy, face, 3)
    # scale and far-off translation: measured in edge hops, not metres
    np.testing.assert_allclose(taubin_smoothed(3.0 * noisy, face, 3), 3.0 * base, atol=1e-12)
    shift = np.array([4.0e5, -2.0e5, 1.0e5])
    np.testing.assert_allclose(taubin_smoothed(noisy + shift, face, 3) - shift, base, atol=1e-8)
    # relabelled vertices and reordered, rotated-corner faces
    perm = np.random.default_rng(1).permutation(len(noisy))
    inverse = np.argsort(perm)
    moved = taubin_smoothed(noisy[perm], inverse[face][::-1][:, [1, 2, 0]], 3)
    np.testing.assert_allclose(moved, base[perm], atol=1e-12)


def test_edge_cases(noisy_sphere):
    _, face, noisy = noisy_sphere
    np.testing.assert_array_equal(taubin_smoothed(noisy, face, 0), noisy)
    assert taubin_smoothed(noisy, face, 0) is not noisy
    # a vertex in no face stays where it is
    extra = np.vstack([noisy, [[5.0, 5.0, 5.0]]])
    out = taubin_smoothed(extra, face, 4)
    np.testing.assert_array_equal(out[-1], [5.0, 5.0, 5.0])
    np.testing.assert_allclose(out[:-1], taubin_smoothed(noisy, face, 4), atol=1e-14)
    assert np.isfinite(taubin_smoothed(extra, np.zeros((0, 3), np.int64), 3)).all()
    for bad in (-1, 1.5, True, "3"):
        with pytest.raises(ValueError, match="iterations must be a whole number"):
            taubin_smoothed(noisy, face, bad)
    with pytest.raises(ValueError, match="lam must lie in"):
        taubin_smoothed(noisy, face, 1, lam=1.2)
    with pytest.raises(ValueError, match="mu must be below -lam"):
        taubin_smoothed(noisy, face, 1, mu=-0.4)
    with pytest.raises(ValueError, match="mu must be below -lam"):
        taubin_smoothed(noisy, face, 1, mu=float("nan"))
