"""Intrinsic descriptors (HKS, WKS, normalised xyz) and SpectralFeatures (issue 12)."""
import numpy as np
import pytest
import torch
from torch_geometric.data import Data

from torch_acs.geometry import primitives
from torch_acs.geometry.descriptors import (cotangent_laplacian, heat_kernel_signature,
                                            laplacian_eigenpairs, normalized_xyz, surface_area,
                                            wave_kernel_signature)
from torch_acs.geometry.remesh import closest_point_map, interpolate_values
from torch_acs.transforms.features import SpectralFeatures


def rotation(seed):
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


@pytest.fixture(scope="module")
def sphere():
    return primitives.icosphere(4)  # 2562 vertices


def test_cotangent_laplacian_basics(sphere):
    pos, face = sphere
    S, M = cotangent_laplacian(pos, face)
    assert abs(S - S.T).max() < 1e-12
    np.testing.assert_allclose(np.asarray(S.sum(axis=1)).ravel(), 0, atol=1e-10)
    assert np.isclose(M.diagonal().sum(), surface_area(pos, face))
    # x^T S x = integral of |grad_S x|^2 = integral of (1 - x^2) = (2/3) area on the unit sphere
    x = pos[:, 0]
    assert abs(x @ (S @ x) / surface_area(pos, face) - 2 / 3) < 0.01


def test_sphere_eigenvalues_and_multiplicities(sphere):
    pos, face = sphere
    evals, evecs = laplacian_eigenpairs(pos, face, k=25, normalize_area=False)
    # unit sphere: l (l + 1) with multiplicity 2 l + 1 (inscribed mesh: slightly off)
    want = np.concatenate([[l * (l + 1)] * (2 * l + 1) for l in range(5)])
    assert abs(evals[0]) < 1e-6
    np.testing.assert_allclose(evals[1:], want[1:], rtol=0.01)
    # M-orthonormal
    _, M = cotangent_laplacian(pos, face)
    np.testing.assert_allclose(evecs.T @ (M @ evecs), np.eye(25), atol=1e-6)
    # unit area scaling: eigenvalues times the area are scale free
    ev2, _ = laplacian_eigenpairs(5 * pos, face, k=10)
    np.testing.assert_allclose(ev2[1:], evals[1:10] * surface_area(pos, face), rtol=1e-6)


def _hks_on(pos, face, k=36, times=np.geomspace(5e-3, 5e-2, 6)):
    # k = 36 = complete sphere clusters l <= 5, so the truncated sum is exactly
    # constant on a round sphere (addition theorem)
    evals, evecs = laplacian_eigenpairs(pos, face, k=k)
    return heat_kernel_signature(evals, evecs, times=times)


def test_hks_sphere_constant_and_two_triangulations():
    # on a sphere the HKS is the same at every point: a UV sphere (poles, slivers) and an
    # icosphere must agree, and with the trace normalisation both equal 1/area = 1
    ico = primitives.icosphere(4)
    uv = primitives.uv_sphere(48, 96)
    for pos, face in (ico, uv):
        hks = _hks_on(pos, face)
        np.testing.assert_allclose(hks, 1.0, rtol=0.03)


def test_hks_torus_two_triangulations():
    # a coarse and a fine torus grid, rotated, compared at the coarse vertices
    a = primitives.torus(60, 30, major_radius=1.0, minor_radius=0.4)
    b = primitives.torus(97, 43, major_radius=1.0, minor_radius=0.4)
    rot = rotation(3)
    pos_b = b[0] @ rot.T * 2.5
    times = np.geomspace(1e-2, 1e-1, 5)
    ha, hb = _hks_on(*a, k=80, times=times), _hks_on(pos_b, b[1], k=80, times=times)
    fi, bary = closest_point_map(pos_b, b[1], a[0] @ rot.T * 2.5)
    hb_at_a = interpolate_values(hb, b[1], fi, bary)
    rel = np.abs(hb_at_a - ha) / np.abs(ha)
    assert rel.max() < 0.05
    # and the HKS does vary on a torus (outer vs inner ring), so the test has teeth
    assert (ha.max(0) / ha.min(0)).max() > 1.2


def test_permutation_rigid_motion_and_scale_invariance():
    # a bumpy, non-symmetric surface: no degenerate eigenvalues, so the truncated
    # HKS / WKS do not depend on the solver's basis of an eigenspace
    pos, face = primitives.icosphere(3)
    rng = np.random.default_rng(0)
    pos = pos * (1 + 0.15 * np.sin(3 * pos[:, :1]) * np.cos(2 * pos[:, 1:2])
                 + 0.02 * rng.normal(size=(len(pos), 1))) * np.array([1.0, 0.8, 1.3])
    perm = rng.permutation(len(pos))
    inv = np.argsort(perm)
    moved = 3.0 * pos[perm] @ rotation(1).T + np.array([5.0, -2.0, 1.0])
    face2 = inv[face]
    t = SpectralFeatures(("hks", "wks", "xyz"), k=30)
    x = t.compute(pos, face)
    x2 = t.compute(moved, face2)
    spectral = slice(0, x.shape[1] - 3)
    np.testing.assert_allclose(x2[:, spectral], x[perm, spectral], atol=1e-5)
    # xyz: centred and scaled, so equal to the rotated original
    np.testing.assert_allclose(x2[:, -3:], x[perm, -3:] @ rotation(1).T, atol=1e-10)


def test_normalized_xyz():
    pos, face = primitives.ellipsoid((1.0, 1.5, 2.0), 24, 48)
    x = normalized_xyz(7.0 * pos + 3.0, face)
    np.testing.assert_allclose(x, normalized_xyz(pos, face), atol=1e-12)
    # unit area after scaling; area-weighted centroid at 0 (independent of vertex density)
    assert np.isclose(surface_area(x, face), 1.0)
    from torch_acs.geometry.mesh import face_areas
    a = face_areas(x, face)
    np.testing.assert_allclose((a[:, None] * x[face].mean(1)).sum(0), 0, atol=1e-12)


def test_wks_normalised_and_transform():
    pos, face = primitives.icosphere(4)
    evals, evecs = laplacian_eigenpairs(pos, face, k=36)  # complete clusters l <= 5
    w = wave_kernel_signature(evals, evecs, energies=np.linspace(np.log(20), np.log(300), 5))
    assert w.shape == (len(pos), 5) and (w > 0).all()
    # sphere: constant, equal to 1 / area = 1 (each energy band averages phi_k^2)
    np.testing.assert_allclose(w, 1.0, rtol=0.03)
    d = Data(pos=torch.from_numpy(pos).float(), face=torch.from_numpy(face.T.copy()).long(),
             x=torch.ones(len(pos), 1))
    t = SpectralFeatures(("xyz", "hks"), k=20, cat=True)
    out = t(d)
    assert out.x.shape == (len(pos), 1 + t.num_features) and out.x.dtype == torch.float32
    assert "features=('xyz', 'hks')" in repr(t) and "k=20" in repr(t) and "cat=True" in repr(t)
    with pytest.raises(ValueError):
        SpectralFeatures(("curvature",))
