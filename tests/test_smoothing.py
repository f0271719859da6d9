"""Taubin smoothing against analytic surfaces: noise on a sphere taken out,
the sphere kept (a plain Laplacian shrinks it), and the filter's invariances."""
import numpy as np
import pytest

from torch_acs.geometry.mesh import vertex_normals
from torch_acs.geometry.primitives import _grid_faces, icosphere
from torch_acs.geometry.smoothing import (AUTO_MAX_STEPS, TAUBIN_LAMBDA, adaptive_smoothed,
                                          roughness, taubin_smoothed)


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


def flat_grid(size=60):
    x, y = np.meshgrid(np.arange(size, dtype=float), np.arange(size, dtype=float))
    return (np.stack([x.ravel(), y.ravel(), np.zeros(size * size)], axis=1),
            _grid_faces(size, size, False, False))


def test_roughness_of_a_noisy_plane_and_a_sphere():
    pos, face = flat_grid()  # unit edges along the axes (the median), valence 6 inside
    assert roughness(pos, face) == 0.0
    # an uneven triangulation of the plane is still flat: only the normal part counts
    uneven = pos + np.c_[np.random.default_rng(1).uniform(-0.3, 0.3, (len(pos), 2)),
                         np.zeros(len(pos))]
    assert roughness(uneven, face) < 1e-12
    # height noise z ~ N(0, s^2): on the regular grid the umbrella's normal part is
    # z_v minus the mean of six neighbours, N(0, 7/6 s^2), whose median modulus is
    # 0.6745 sqrt(7/6) s
    sigma = 0.01
    noisy = pos.copy()
    noisy[:, 2] = np.random.default_rng(0).normal(0.0, sigma, len(pos))
    want = 0.6745 * np.sqrt(7 / 6) * sigma
    assert abs(roughness(noisy, face) - want) < 0.03 * want
    # a clean sphere: the ring's centre lies about h^2 / 2 inside, h the edge length
    for subdivisions in (3, 4, 5):
        sphere, sphere_face = icosphere(subdivisions)
        d = sphere[sphere_face[:, 0]] - sphere[sphere_face[:, 1]]
        h = np.median(np.linalg.norm(d, axis=1))
        assert abs(roughness(sphere, sphere_face) - h / 2) < 0.03 * h / 2
        # scale-free, and blind to where the mesh is
        assert np.isclose(roughness(7.0 * sphere + 3e4, sphere_face),
                          roughness(sphere, sphere_face), rtol=1e-6)
    # boundary vertices are left out; with none inside there is nothing to measure
    assert np.isnan(roughness(pos[:3], np.array([[0, 1, 2]])))


def test_adaptive_smoothing_leaves_clean_meshes_and_follows_the_noise():
    rng = np.random.default_rng(2)
    steps_of = []
    for subdivisions in (3, 4, 5):  # 642, 2562, 10242 vertices: edges 0.15, 0.076, 0.038
        pos, face = icosphere(subdivisions)
        same, steps = adaptive_smoothed(pos, face)
        assert steps == 0
        np.testing.assert_array_equal(same, pos)  # a clean mesh stays as it is
        noisy = pos + rng.normal(0.0, 0.01, len(pos))[:, None] * vertex_normals(pos, face)
        smoothed, steps = adaptive_smoothed(noisy, face)
        steps_of.append(steps)
        np.testing.assert_allclose(smoothed, taubin_smoothed(noisy, face, steps), atol=1e-14)
        if steps:
            assert roughness(smoothed, face) < 0.8 * roughness(noisy, face)
            # the step it did not take would have lowered the roughness by under 10 %
            more = taubin_smoothed(noisy, face, steps + 1)
            assert roughness(more, face) > 0.9 * roughness(smoothed, face)
    # the same noise in metres is more edge lengths on a finer mesh: more steps
    assert steps_of[0] < steps_of[1] < steps_of[2] <= AUTO_MAX_STEPS
    assert steps_of[2] >= 4
    pos, face = flat_grid(30)
    noisy = pos.copy()
    noisy[:, 2] = rng.normal(0.0, 0.2, len(pos))
    _, capped = adaptive_smoothed(noisy, face, max_steps=2)
    assert capped == 2
    for bad in (0.0, 1.0, float("nan")):
        with pytest.raises(ValueError, match="min_drop must lie in"):
            adaptive_smoothed(noisy, face, min_drop=bad)
    with pytest.raises(ValueError, match="max_steps must be a whole number"):
        adaptive_smoothed(noisy, face, max_steps=-1)
    assert adaptive_smoothed(noisy, np.zeros((0, 3), np.int64))[1] == 0


def test_auto_takes_no_step_on_real_clean_meshes(tmp_path):
    """``benchmarks roughness`` on a FAUST registration, a FAUST_r shape and a SCAPE
    pose as they are: no step (one would lower the roughness by well under a tenth)."""
    import json

    from benchmarks.roughness import main
    from torch_acs.geometry.smoothing import AUTO_MIN_DROP

    out = tmp_path / "roughness.json"
    main(["--registrations", "7", "--faust-r", "7", "--scape", "7", "--shapes",
          "--out", str(out)])
    rows = json.loads(out.read_text())["rows"]
    assert set(rows) == {"FAUST registrations", "FAUST_r", "SCAPE"}
    for row in rows.values():
        assert row["meshes"] == 1 and row["steps"] == [0, 0]
        assert 0.03 < row["roughness"][0] < 0.2 and row["drop"][1] < 0.5 * AUTO_MIN_DROP
