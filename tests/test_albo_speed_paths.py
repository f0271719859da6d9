"""The fast paths of the ALBO precompute against simple references.

* ``sym3_eigh`` (closed-form 3x3) against ``np.linalg.eigh``, repeated and
  near-repeated eigenvalues included;
* the plain Lanczos iteration, its warm starts and ARPACK's certification
  against dense ``eigvalsh``;
* the stiffness of all angles from three assemblies against the per-angle
  assembly, and the pattern / CSR helpers against ``np.unique`` and scipy;
* the row-wise 3-vector helpers, the O(F) face pairs and ``log_ramp``'s fast
  path against numpy.
"""
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import eigh_tridiagonal

from dense import anisotropic_albo, dense_operators
from conftest import bumpy_sphere as bumpy
from torch_acs.geometry import albo as albo_module
from torch_acs.geometry import mesh as mesh_module
from torch_acs.geometry import albo_operators, mesh_edges, primitives
from torch_acs.geometry.albo import (LAMBDA_TOL, _lanczos, _lanczos_start, _lanczos_workspace,
                                     _top_eigenpair, _top_ritz, face_frames)
from torch_acs.geometry.curvature import direction_confidence, principal_directions
from torch_acs.geometry.mesh import (cross3, directed_pattern, dot3,
                                     interior_face_pairs, nonzero3, norm3, pattern_csr,
                                     sym3_eigh, sym3_eigh_lower)
from torch_acs.geometry.validation import log_ramp, normalize_scale


def rotations(rng, m):
    q, r = np.linalg.qr(rng.normal(size=(m, 3, 3)))
    return q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]


def with_spectrum(rng, eigenvalues):
    """Symmetric matrices ``Q diag(ev) Q^T`` for random rotations."""
    ev = np.asarray(eigenvalues, dtype=np.float64)
    q = rotations(rng, len(ev))
    a = np.einsum("mij,mj,mkj->mik", q, ev, q)
    return 0.5 * (a + a.transpose(0, 2, 1))


def check_eigh(a, vec_tol=1e-12, gap_min=1e-3):
    """sym3_eigh against LAPACK: values, residuals, orthonormality, vectors up to sign."""
    w, v = sym3_eigh(a)
    w_ref, v_ref = np.linalg.eigh(a)
    scale = np.abs(a).reshape(len(a), -1).max(1)
    scale = np.where(scale > 0, scale, 1.0)
    np.testing.assert_array_less(np.abs(w - w_ref).max(1) / scale, 1e-14)
    residual = np.einsum("mij,mjk->mik", a, v) - v * w[:, None, :]
    assert (np.abs(residual).max((1, 2)) / scale).max() < 1e-14
    np.testing.assert_allclose(np.einsum("mji,mjk->mik", v, v),
                               np.broadcast_to(np.eye(3), a.shape), atol=1e-14)
    assert (np.diff(w, axis=1) >= 0).all()
    # Well separated eigenvalues: the same vectors up to sign.
    gaps = np.diff(w_ref, axis=1) / scale[:, None]
    separated = np.stack([gaps[:, 0], np.minimum(gaps[:, 0], gaps[:, 1]), gaps[:, 1]], 1)
    dots = np.abs(np.einsum("mik,mik->mk", v, v_ref))
    assert (np.where(separated > gap_min, 1 - dots, 0) <= vec_tol).all()
    return w, v


# ------------------------------------------------------------------ sym3_eigh

def test_sym3_eigh_random():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5000, 3, 3))
    check_eigh(0.5 * (a + a.transpose(0, 2, 1)))


@pytest.mark.parametrize("eigenvalues", [
    [1, 1, 3], [1, 3, 3], [2, 2, 2], [0, 0, 1], [0, 1, 2], [0, 0, 0], [-5, -1, 2], [-1, 0, 1],
    [1, 1 + 1e-9, 3], [1, 3 - 1e-9, 3], [2, 2 + 1e-7, 2 + 3e-7], [1, 1 + 1e-4, 3],
    [-1, 1, 0], [-2, 2, 2], [1e-12, 1, 1 + 1e-12]])
def test_sym3_eigh_special_spectra(eigenvalues):
    rng = np.random.default_rng(1)
    a = with_spectrum(rng, np.tile(eigenvalues, (300, 1)))
    w, v = check_eigh(a)
    np.testing.assert_allclose(w, np.sort(np.tile(eigenvalues, (300, 1)), axis=1), atol=1e-14)


def test_sym3_eigh_repeated_eigenvalues_match_lapack_exactly():
    # Where two eigenvalues (nearly) coincide any basis of their eigenspace is
    # right; sym3_eigh then returns LAPACK's, which callers may depend on.
    rng = np.random.default_rng(2)
    a = with_spectrum(rng, np.tile([1.0, 1.0 + 1e-9, 3.0], (50, 1)))
    a = np.concatenate([a, np.diag([2.0, 1.0, 1.0])[None], np.zeros((1, 3, 3)),
                        2.5 * np.eye(3)[None]])
    w, v = sym3_eigh(a)
    w_ref, v_ref = np.linalg.eigh(a)
    np.testing.assert_array_equal(w, w_ref)
    np.testing.assert_array_equal(v, v_ref)


@pytest.mark.parametrize("scale", [1e-200, 1e-30, 1.0, 1e30, 1e200])
def test_sym3_eigh_scale_invariant(scale):
    rng = np.random.default_rng(3)
    a = with_spectrum(rng, rng.normal(size=(200, 3)))
    w, v = sym3_eigh(a * scale)
    w1, v1 = sym3_eigh(a)
    np.testing.assert_allclose(w / scale, w1, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(np.abs(np.einsum("mik,mik->mk", v, v1)), 1.0, atol=1e-12)


def test_sym3_eigh_reads_the_lower_triangle_and_handles_odd_input():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(100, 3, 3))  # not symmetric: LAPACK's default reads the lower part
    w, _ = sym3_eigh(a)
    np.testing.assert_allclose(w, np.linalg.eigvalsh(a), atol=1e-13)
    w_lower, v_lower = sym3_eigh_lower(a.reshape(100, 9)[:, [0, 3, 4, 6, 7, 8]])
    np.testing.assert_array_equal(w_lower, w)
    w0, v0 = sym3_eigh(np.zeros((0, 3, 3)))
    assert w0.shape == (0, 3) and v0.shape == (0, 3, 3)
    bad = a[:3].copy()
    bad[0, 1, 0] = np.nan
    with pytest.raises(np.linalg.LinAlgError):  # handed to LAPACK, which refuses, as before
        sym3_eigh(bad)
    with pytest.raises(ValueError, match=r"\[M, 3, 3\]"):
        sym3_eigh(np.zeros((4, 2, 2)))


def test_sym3_eigh_blocks(monkeypatch):
    rng = np.random.default_rng(5)
    a = with_spectrum(rng, rng.normal(size=(1000, 3)))
    ref = sym3_eigh(a)
    monkeypatch.setattr(mesh_module, "SYM3_BLOCK", 7)
    blocked = sym3_eigh(a)
    np.testing.assert_array_equal(ref[0], blocked[0])
    np.testing.assert_array_equal(ref[1], blocked[1])


@settings(max_examples=60, deadline=None, database=None)
@given(st.lists(st.sampled_from([-2.0, -1.0, 0.0, 1e-9, 0.5, 1.0, 1.0 + 1e-8, 3.0]),
                min_size=3, max_size=3),
       st.integers(0, 2 ** 31))
def test_sym3_eigh_property(eigenvalues, seed):
    rng = np.random.default_rng(seed)
    check_eigh(with_spectrum(rng, [eigenvalues] * 4))


# ------------------------------------------------------------------ lambda*

def small_matrices():
    """Normalised operators D^-1/2 S D^-1/2 of small meshes, all angles."""
    out = []
    for pos, face in (bumpy(2), bumpy(3, seed=1), primitives.torus(20, 10),
                      primitives.cylinder(12, 8)):
        captured = []

        def capture(matrix, *args, **kwargs):
            captured.append(matrix.copy())
            return original(matrix, *args, **kwargs)

        original = albo_module._top_eigenpair
        albo_module._top_eigenpair = capture
        try:
            albo_operators(pos, face, num_angles=4)
        finally:
            albo_module._top_eigenpair = original
        out.extend(captured)
    return out


@pytest.fixture(scope="module")
def matrices():
    return small_matrices()


def test_lanczos_against_dense(matrices):
    for m in matrices:
        ref = np.linalg.eigvalsh(m.toarray())[-1]
        start = _lanczos_start(m.shape[0])
        theta, x, converged = _lanczos(m, start, LAMBDA_TOL)
        assert converged
        assert abs(theta - ref) <= LAMBDA_TOL * ref
        assert np.linalg.norm(m @ x - theta * x) <= 1.01 * LAMBDA_TOL * theta
        lam, vec = _top_eigenpair(m, start, LAMBDA_TOL, 500)
        assert abs(lam - ref) <= 1e-12 * ref  # the actual error: ~tol^2 / gap
        assert abs(abs(vec @ np.linalg.eigh(m.toarray())[1][:, -1]) - 1) < 1e-6


def test_lanczos_warm_starts(matrices):
    """From the exact eigenvector, or another eigenvector mixed with the fixed
    random start (what albo_operators passes): lambda*. From another exact
    eigenvector alone Krylov methods cannot leave it, hence the mixture."""
    m = matrices[0]
    w, v = np.linalg.eigh(m.toarray())
    start = _lanczos_start(m.shape[0])
    start /= np.linalg.norm(start)
    for v0 in (v[:, -1], v[:, -1] + 0.1 * start, v[:, -2] + 0.1 * start, v[:, 0] + 0.1 * start,
               v[:, -2] + 1e-3 * start):
        lam, _ = _top_eigenpair(m, v0, LAMBDA_TOL, 500)
        assert lam == pytest.approx(w[-1], rel=1e-11)
    lam, _ = _top_eigenpair(m, v[:, -2], LAMBDA_TOL, 500)
    assert lam == pytest.approx(w[-2], rel=1e-11)


def test_lanczos_restarts_with_a_small_basis(matrices):
    m = matrices[1]
    ref = np.linalg.eigvalsh(m.toarray())[-1]
    start = _lanczos_start(m.shape[0])
    theta, x, converged = _lanczos(m, start, LAMBDA_TOL, basis=np.empty((6, m.shape[0])))
    assert converged and abs(theta - ref) <= LAMBDA_TOL * ref
    theta, x, converged = _lanczos(m, start, LAMBDA_TOL, maxiter=5)
    assert not converged and np.isfinite(x).all()
    lam, _ = _top_eigenpair(m, x, LAMBDA_TOL, 500)  # ARPACK finishes the job
    assert lam == pytest.approx(ref, rel=1e-11)
    assert _lanczos_workspace(m.shape[0]).shape[1] == m.shape[0]


def test_lanczos_invariant_subspace():
    # A start in an invariant subspace (beta = 0 at once): exact, no division by zero.
    m = sp.diags(np.linspace(0.0, 2.0, 100), format="csr")
    v0 = np.zeros(100)
    v0[-1] = 1.0
    theta, x, converged = _lanczos(m, v0, LAMBDA_TOL)
    assert converged and theta == 2.0 and abs(x[-1]) == 1.0


def test_top_ritz_against_eigh_tridiagonal():
    rng = np.random.default_rng(6)
    for m in (2, 3, 17, 128):
        a, b = rng.normal(size=m), rng.random(m - 1)
        w, z = eigh_tridiagonal(a, b, select="i", select_range=(m - 1, m - 1))
        theta, s = _top_ritz(a, b)
        assert theta == pytest.approx(w[0], abs=1e-14)
        assert abs(abs(s @ z[:, 0]) - 1) < 1e-12


def test_albo_lambda_warm_started_equals_dense_and_cold():
    """Every angle's lambda* (warm started from the previous angle) against dense
    eigvalsh of D^-1/2 S D^-1/2 rebuilt from the returned operator."""
    pos, face = bumpy(3)
    op = albo_operators(pos, face, num_angles=8)
    dense = dense_operators(op.index, op.weight, len(pos))
    for h in range(8):
        # L~ + I = (2 / lambda) A^-1/2 N A^1/2: same spectrum as (2 / lambda) N.
        top = np.linalg.eigvals(dense[h] + np.eye(len(pos))).real.max()
        assert top == pytest.approx(2.0, abs=1e-9)
    cold = [albo_operators(pos, face, theta=[t]).lambda_max[0] for t in op.theta]
    np.testing.assert_allclose(op.lambda_max, cold, rtol=1e-10)


def test_gershgorin_bounds_passed_to_the_fallback(monkeypatch):
    pos, face = bumpy(2)
    seen = []

    def spy(matrix, v0, tol, maxiter, stacklevel=3, bound=None, workspace=None):
        seen.append((float(np.asarray(abs(matrix).sum(axis=1)).max()), bound))
        return original(matrix, v0, tol, maxiter, stacklevel, bound, workspace)

    original = albo_module._top_eigenpair
    monkeypatch.setattr(albo_module, "_top_eigenpair", spy)
    albo_operators(pos, face, num_angles=3)
    albo_operators(np.concatenate([pos, [[9.0, 9, 9]]]), face, num_angles=2)  # isolated vertex
    for ref, bound in seen:
        assert bound == pytest.approx(ref, rel=1e-13)


# ------------------------------------------------------------------ assembly

def reference_pattern(face, num_nodes):
    """The pattern from np.unique over all (target, source) pairs of the faces."""
    tgt = np.repeat(face, 3, axis=1).reshape(-1, 3, 3)
    src = np.tile(face, (1, 3)).reshape(-1, 3, 3)
    key = tgt.astype(np.int64) * num_nodes + src
    loops = np.arange(num_nodes, dtype=np.int64) * (num_nodes + 1)
    unique = np.unique(np.concatenate([key.ravel(), loops]))
    return np.stack([unique % num_nodes, unique // num_nodes]), np.searchsorted(unique, key)


@pytest.mark.parametrize("mesh", ["bumpy", "cylinder", "isolated", "empty"])
def test_pattern_against_unique(mesh):
    pos, face = bumpy(2) if mesh != "cylinder" else primitives.cylinder(12, 6)
    num_nodes = len(pos) + (3 if mesh == "isolated" else 0)
    if mesh == "empty":
        face = face[:0]
    ref_index, _ = reference_pattern(face, num_nodes)
    edges = mesh_edges(face, num_nodes)[0]
    full, to_small, to_large, loop = directed_pattern(edges, num_nodes)
    np.testing.assert_array_equal(full, ref_index)
    np.testing.assert_array_equal(full[:, to_small], edges[:, ::-1].T)  # target = small end
    np.testing.assert_array_equal(full[:, to_large], edges.T)
    np.testing.assert_array_equal(full[:, loop], np.stack([np.arange(num_nodes)] * 2))
    # As CSR: A + I with sorted column indices.
    ring = pattern_csr(full, num_nodes, np.arange(full.shape[1], dtype=np.float64))
    adj = sp.coo_matrix((np.ones(2 * len(edges)), (np.r_[edges[:, 0], edges[:, 1]],
                                                   np.r_[edges[:, 1], edges[:, 0]])),
                        shape=(num_nodes, num_nodes)).tocsr() + sp.identity(num_nodes)
    adj = adj.tocsr()
    adj.sort_indices()
    np.testing.assert_array_equal(ring.indptr, adj.indptr)
    np.testing.assert_array_equal(ring.indices, adj.indices)


@pytest.mark.parametrize("per_face_alpha", [False, True])
def test_operators_against_dense_per_angle_assembly(per_face_alpha, monkeypatch):
    """albo_operators (stiffness of all angles from three assembled parts) equals
    the operator assembled face by face at each angle (tests/dense.py)."""
    pos, face = bumpy(2)
    pos = normalize_scale(pos)
    dirs = principal_directions(pos, face)
    u, v, _, aniso = face_frames(pos, face, dirs.u_max, direction_confidence(dirs))
    alpha = 10.0
    if per_face_alpha:  # confidences below one: alpha varies across faces
        aniso = np.random.default_rng(7).random(len(face))
        monkeypatch.setattr(albo_module, "face_frames", lambda *a: (u, v, None, aniso))
    theta = np.r_[np.arange(8) * np.pi / 8, 0.3, 2.9]
    op = albo_operators(pos, face, alpha=alpha, theta=theta)
    got = dense_operators(op.index, op.weight, len(pos))
    for h, t in enumerate(theta):
        ref, lam = anisotropic_albo(pos, face, u, v, alpha * aniso, t)
        assert op.lambda_max[h] == pytest.approx(lam, rel=1e-9)
        np.testing.assert_allclose(got[h], ref, atol=1e-10)


def test_interior_face_pairs_against_sort(monkeypatch):
    for pos, face in (bumpy(2), primitives.cylinder(12, 6)):
        face = np.concatenate([face, face[:2, [0, 2, 1]] + 0])  # two non-manifold edges
        _, face_edge, count = mesh_edges(face)
        flat = face_edge.ravel()
        interior = np.flatnonzero(count[flat] == 2)
        order = interior[np.argsort(flat[interior], kind="stable")].reshape(-1, 2)
        e_id, f_pair, c_pair = interior_face_pairs(face_edge, count)
        np.testing.assert_array_equal(e_id, flat[order[:, 0]])
        np.testing.assert_array_equal(f_pair, order // 3)
        np.testing.assert_array_equal(c_pair, order % 3)
        monkeypatch.setattr(mesh_module, "EXACT_PAIRS_MAX", 0)  # the sort branch
        for got, want in zip(interior_face_pairs(face_edge, count), (e_id, f_pair, c_pair)):
            np.testing.assert_array_equal(got, want)
        monkeypatch.undo()


# ------------------------------------------------------------------ small helpers

def test_row_vector_helpers_match_numpy():
    rng = np.random.default_rng(8)
    a, b = rng.normal(size=(2, 500, 3))
    b[:5] = 0.0
    np.testing.assert_array_equal(cross3(a, b), np.cross(a, b))
    np.testing.assert_allclose(dot3(a, b), np.einsum("ij,ij->i", a, b), rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(norm3(a), np.linalg.norm(a, axis=1), rtol=1e-15)
    np.testing.assert_array_equal(nonzero3(b), np.abs(b).sum(1) > 0)
    c = rng.normal(size=(50, 3, 3))  # broadcasting over leading axes
    np.testing.assert_allclose(dot3(c, a[:50, None, :]), np.einsum("fcd,fd->fc", c, a[:50]),
                               rtol=1e-14, atol=1e-15)


def test_log_ramp_fast_path():
    x = np.array([1e-5, 1e-3, 1.0, np.inf])
    np.testing.assert_array_equal(log_ramp(x, 1e-7, 1e-5), np.ones(4))
    y = np.array([1e-5, 1e-6, 1e-8, np.nan, 0.0, -1.0])
    np.testing.assert_allclose(log_ramp(y, 1e-7, 1e-5), [1.0, 0.5, 0.0, 0.0, 0.0, 0.0])


def test_certification_falls_back_to_arpack_alone(monkeypatch):
    """Should the two-vector certification not settle, ARPACK iterates on its own
    (no Gershgorin fallback, no warning)."""
    import warnings

    import scipy.sparse.linalg as spla

    pos, face = bumpy(2)
    ref = albo_operators(pos, face, num_angles=2)
    real = spla.eigsh
    calls = []

    def picky(*args, **kwargs):
        calls.append(kwargs.get("ncv"))
        if kwargs.get("ncv") == 2:
            raise spla.ArpackNoConvergence("not yet", np.array([]), np.array([]))
        return real(*args, **kwargs)

    monkeypatch.setattr(albo_module.spla, "eigsh", picky)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        op = albo_operators(pos, face, num_angles=2)
    assert calls == [2, albo_module.LANCZOS_NCV] * 2
    np.testing.assert_allclose(op.lambda_max, ref.lambda_max, rtol=1e-11)


def test_deterministic_and_isotropic_shortcut():
    pos, face = bumpy(3)
    a, b = albo_operators(pos, face), albo_operators(pos, face)
    np.testing.assert_array_equal(a.weight, b.weight)
    np.testing.assert_array_equal(a.lambda_max, b.lambda_max)
    iso = albo_operators(pos, face, alpha=0.0, num_angles=5)
    assert (iso.lambda_max == iso.lambda_max[0]).all()
    np.testing.assert_array_equal(iso.weight, np.repeat(iso.weight[:, :1], 5, axis=1))
    one = albo_operators(pos, face, alpha=0.0, num_angles=1)
    np.testing.assert_allclose(one.lambda_max[0], iso.lambda_max[0], rtol=1e-12)
