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


def _torus_with_debris():
    """A torus (2400 vertices, jittered: a torus of revolution has degenerate
    eigenvalues, and k could split a cluster) and, 3 units away, a small sphere of 162
    vertices (solved densely) and one of 642 (solved sparsely)."""
    tpos, tface = primitives.torus(60, 40, 1.0, 0.4)
    tpos = tpos + 0.01 * np.random.default_rng(0).normal(size=tpos.shape)
    parts, faces, offset = [tpos], [tface], len(tpos)
    for subdivisions, centre in ((2, [3.0, 0, 0]), (3, [0, 3.0, 0])):
        spos, sface = primitives.icosphere(subdivisions)
        parts.append(0.1 * spos + centre)
        faces.append(sface + offset)
        offset += len(spos)
    return np.concatenate(parts), np.concatenate(faces), len(tpos), len(tface)


def test_component_eigenpairs_are_each_pieces_own_spectrum():
    from torch_acs.geometry.descriptors import DENSE_EIGEN_LIMIT, component_eigenpairs

    pos, face, nt, ft = _torus_with_debris()
    scale = 1.0 / np.sqrt(surface_area(pos, face))
    pieces = list(component_eigenpairs(pos, face, k=24))
    assert sorted(len(v) for v, _, _ in pieces) == [162, 642, nt]
    for verts, evals, evecs in pieces:
        assert len(evals) == 24 and evecs.shape == (len(verts), 24)
        local = np.full(len(pos), -1)
        local[verts] = np.arange(len(verts))
        sub = local[face[np.isin(face[:, 0], verts)]]
        assert len(verts) > DENSE_EIGEN_LIMIT or len(verts) == 162
        ref_vals, ref_vecs = laplacian_eigenpairs(pos[verts] * scale, sub, k=24,
                                                  normalize_area=False)
        np.testing.assert_allclose(evals, ref_vals, rtol=1e-6, atol=1e-8)
        S, M = cotangent_laplacian(pos[verts] * scale, sub)
        np.testing.assert_allclose(evecs.T @ M @ evecs, np.eye(24), atol=1e-8)
        np.testing.assert_allclose(S @ evecs, (M @ evecs) * evals, atol=1e-6)


def test_debris_does_not_change_the_descriptors_of_the_rest():
    # on the torus's vertices, HKS of torus + debris at times t is the torus's own HKS at
    # t / a, minus log a, for a the torus's share of the area (eigenvalues scale by 1/a,
    # squared eigenfunctions by 1/a); the old single solve over the whole mesh (k shared
    # by the pieces, one heat trace) is far from it
    pos, face, nt, ft = _torus_with_debris()
    a = surface_area(pos[:nt], face[:ft]) / surface_area(pos, face)
    times = np.geomspace(0.01, 0.3, 6)
    both = SpectralFeatures(("hks", "wks"), k=32, hks_times=times).compute(pos, face)
    alone = SpectralFeatures(("hks",), k=32, hks_times=times / a).compute(pos[:nt], face[:ft])
    np.testing.assert_allclose(both[:nt, :6], alone - np.log(a), atol=1e-6)
    assert np.isfinite(both).all()
    shared = np.log(heat_kernel_signature(*laplacian_eigenpairs(pos, face, k=32), times=times))
    assert np.abs(shared[:nt] - both[:nt, :6]).max() > 0.1
    # a single piece takes the single solve, as before
    one = SpectralFeatures(("hks",), k=32, hks_times=times).compute(pos[:nt], face[:ft])
    np.testing.assert_array_equal(one, np.log(heat_kernel_signature(
        *laplacian_eigenpairs(pos[:nt], face[:ft], k=32), times=times)))


def test_vertices_in_no_face_are_refused():
    tpos, tface = primitives.torus(20, 10, 1.0, 0.4)
    pos = np.concatenate([tpos, [[5.0, 5.0, 5.0]]])
    with pytest.raises(ValueError, match="1 of the 201 vertices are in no face"):
        SpectralFeatures(("hks", "xyz")).compute(pos, tface)


def test_vertices_only_in_zero_area_faces_are_named():
    """A sliver component of zero area has no mass: a clear error, not a LinAlgError."""
    from torch_acs.geometry import primitives
    from torch_acs.geometry.descriptors import component_eigenpairs

    pos, face = primitives.icosphere(2)
    n = len(pos)
    pos = np.concatenate([pos, [[3.0, 0, 0], [3.0, 0, 0], [3.0, 0, 0]]])
    face = np.concatenate([face, [[n, n + 1, n + 2]]])
    with pytest.raises(ValueError, match="only in faces of zero area"):
        list(component_eigenpairs(pos, face, 8))


def test_bad_meshes_get_the_mesh_checks_message():
    """NaN, out-of-range indices and [F, 3] faces are named (they used to end in
    'Factor is exactly singular', a scipy index error or a zero-area message)."""
    pos, face = primitives.icosphere(2)
    features = SpectralFeatures(("hks", "xyz"), k=8)
    nan = pos.copy()
    nan[5, 2] = np.nan
    with pytest.raises(ValueError, match="pos has NaN or infinite coordinates at .*5"):
        features.compute(nan, face)
    far = face.copy()
    far[3, 1] = 999
    with pytest.raises(ValueError, match=r"outside \[0, 162\) in 1 faces: \[3\]"):
        features.compute(pos, far)
    data = Data(pos=torch.tensor(pos), face=torch.tensor(face))  # [F, 3], not PyG's [3, F]
    with pytest.raises(ValueError, match=r"got \[320, 3\]\); it looks like \[F, 3\]: use "
                                         r"data\.face\.t\(\)"):
        features(data)
    with pytest.raises(ValueError, match="SpectralFeatures needs a triangle mesh.*Laplacian"):
        features(Data(pos=torch.tensor(pos)))
