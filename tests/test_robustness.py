"""Issue #5: real meshes and bad input (see docs/robustness.md for the behaviour table)."""
import warnings

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torch_geometric.data import Batch, Data

from conftest import bumpy_sphere as bumpy, random_rotation
from dense import cotangent_laplacian, dense_operators, isotropic_albo
from torch_acs import ACSChebConv, ALBOTransform
from torch_acs.transforms import SHOTTransform, SpectralFeatures
from torch_acs.geometry import albo_operators, mesh_edges, primitives, signed_dihedral_angles
from torch_acs.geometry import principal_directions, vertex_masses
from torch_acs.geometry import albo as albo_module
from torch_acs.geometry.albo import face_frames, largest_eigenvalue
from torch_acs.geometry.curvature import PrincipalDirections, direction_confidence
from torch_acs.geometry.validation import (MeshWarning, check_finite_operator, check_mesh,
                                           clean_mesh)

IGNORE_MESH_WARNINGS = pytest.mark.filterwarnings(
    "ignore::torch_acs.geometry.validation.MeshWarning")


# ----------------------------------------------------------------------------- helpers

def compact(pos, face):
    """Drop unreferenced vertices and renumber."""
    used = np.unique(face)
    new = np.full(len(pos), -1)
    new[used] = np.arange(len(used))
    return pos[used], new[face]


def plane_grid(n=12, rng=None):
    g = np.stack(np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float),
                             indexing="ij"), -1).reshape(-1, 2)
    pos = np.c_[g, np.zeros(len(g))]
    r, c = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    v00 = (r * n + c).ravel()
    v01, v10, v11 = v00 + 1, v00 + n, v00 + n + 1
    face = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    return pos, face


def mobius(n=30, width=0.3):
    t = 2 * np.pi * np.arange(n) / n
    pos = []
    for ti in t:
        for w in (-width, width):
            radius = 1 + w * np.cos(ti / 2)
            pos.append([radius * np.cos(ti), radius * np.sin(ti), w * np.sin(ti / 2)])
    face = []
    for i in range(n):
        a0, a1 = 2 * i, 2 * i + 1
        b0, b1 = (2 * i + 2, 2 * i + 3) if i < n - 1 else (1, 0)  # the half twist
        face += [[a0, b0, a1], [a1, b0, b1]]
    return np.array(pos), np.array(face)


def assert_spectrum(op, pos, face, tol=1e-8):
    """Finite, and similar (by the lumped masses) to a symmetric matrix with
    eigenvalues in [-1, 1]. (Symmetric eigenvalues: much faster than general
    ones; the meshes stay below ~170 vertices, where LAPACK runs single-threaded.)"""
    assert np.isfinite(op.weight).all() and np.isfinite(op.lambda_max).all()
    mass = vertex_masses(np.asarray(pos, float), np.asarray(face).reshape(-1, 3), len(pos))
    s = np.sqrt(np.where(mass > 0, mass, 1.0))
    for L in dense_operators(op.index, op.weight, len(pos)):
        sym = s[:, None] * L / s[None, :]
        np.testing.assert_allclose(sym, sym.T, atol=1e-9 * max(1.0, np.abs(sym).max()))
        ev = np.linalg.eigvalsh(0.5 * (sym + sym.T))
        assert ev.min() >= -1 - tol and ev.max() <= 1 + tol, (ev.min(), ev.max())


def messages(record):
    return [str(w.message) for w in record if issubclass(w.category, MeshWarning)]


def mesh_warnings(fn, *args, **kwargs):
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        out = fn(*args, **kwargs)
    return out, messages(record)


def rel_diff(a, b):
    return np.abs(a - b).sum() / np.abs(a).sum()


# ------------------------------------------------------------------- malformed input

@pytest.mark.parametrize("bad, where", [(np.nan, "vertices: [7]"), (np.inf, "vertices: [7]"),
                                        (-np.inf, "vertices: [7]")])
def test_non_finite_positions_raise_naming_vertices(bad, where):
    pos, face = bumpy(1)
    pos[7, 1] = bad
    with pytest.raises(ValueError, match="NaN or infinite") as err:
        albo_operators(pos, face)
    assert where in str(err.value)


def test_out_of_range_and_negative_indices_raise_naming_faces():
    pos, face = bumpy(1)
    high = face.copy()
    high[5, 2] = len(pos)
    with pytest.raises(ValueError, match=r"outside \[0, 42\).*faces: \[5\]"):
        albo_operators(pos, high)
    neg = face.copy()
    neg[[3, 9], 0] = -1
    with pytest.raises(ValueError, match=r"2 faces: \[3, 9\]"):
        albo_operators(pos, neg)
    with pytest.raises(ValueError, match="1-based"):
        albo_operators(pos, face + 1)


def test_float_faces_raise_type_error_with_hint():
    pos, face = bumpy(1)
    with pytest.raises(TypeError, match="integer vertex indices.*astype"):
        albo_operators(pos, face.astype(np.float64))
    with pytest.raises(TypeError, match="integer"):
        albo_operators(pos, face.astype(np.float64) + 0.5)


def test_a_tetrahedron_given_as_f_by_3_is_not_called_quads():
    """A [4, 3] face array is 4 triangles in the wrong layout far more often than
    3 quads: the hint says [F, 3] first."""
    data = as_data(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]),
                   np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]))
    data.face = data.face.t().contiguous()
    with pytest.raises(ValueError, match=r"got \[4, 3\]\); it looks like \[F, 3\]: use "
                                         r"data\.face\.t\(\).*unless these are 3 quads"):
        ALBOTransform(num_angles=4)(data)


def test_quads_and_transposed_faces_raise_with_hints():
    pos, face = bumpy(1)
    quads = np.concatenate([face, face[:, :1]], axis=1)
    with pytest.raises(ValueError, match="triangulate"):
        albo_operators(pos, quads)
    with pytest.raises(ValueError, match=r"\[3, F\]"):
        albo_operators(pos, face.T)


@pytest.mark.parametrize("pos, exc", [(np.zeros((5, 2)), ValueError),
                                      (np.zeros((5, 3, 1)), ValueError),
                                      (np.zeros((5, 3), dtype=complex), TypeError),
                                      (np.zeros((5, 3), dtype=bool), TypeError),
                                      (np.array([["a"] * 3] * 5), TypeError)])
def test_bad_positions_raise(pos, exc):
    with pytest.raises(exc, match="pos"):
        check_mesh(pos, np.array([[0, 1, 2]]))


def test_repeated_vertex_in_face_raises_naming_faces():
    pos, face = bumpy(1)
    face = face.copy()
    face[[4, 11], 1] = face[[4, 11], 0]
    with pytest.raises(ValueError, match=r"repeats a vertex in 2 faces: \[4, 11\]"):
        albo_operators(pos, face)


def test_integer_positions_and_index_dtypes_are_accepted():
    pos, face = bumpy(1)
    ref = albo_operators(np.round(pos * 1000), face)
    for dtype in (np.int32, np.uint32, np.int16):
        op = albo_operators(np.round(pos * 1000).astype(np.int64), face.astype(dtype))
        np.testing.assert_array_equal(op.weight, ref.weight)


@pytest.mark.parametrize("kwargs", [dict(alpha=np.nan), dict(alpha=-1.0), dict(alpha=np.inf),
                                    dict(num_angles=0), dict(theta=[0.0, np.nan])])
def test_bad_hyperparameters_raise(kwargs):
    pos, face = bumpy(1)
    with pytest.raises(ValueError):
        albo_operators(pos, face, **kwargs)


# ------------------------------------------------------------------------ empty mesh

def test_empty_mesh_gives_empty_operator():
    op = albo_operators(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), num_angles=3)
    assert op.index.shape == (2, 0) and op.weight.shape == (0, 3)
    np.testing.assert_array_equal(op.lambda_max, 0.0)
    # also from bare empty lists, or an empty float array for the faces
    for empty_face in ([], np.zeros((0, 3))):
        op = albo_operators([], empty_face, num_angles=3)
        assert op.index.shape == (2, 0) and op.weight.shape == (0, 3)


def test_vertices_without_faces_give_zero_self_loops():
    pos, _ = bumpy(1)
    op, msgs = mesh_warnings(albo_operators, pos, np.zeros((0, 3), dtype=np.int64), num_angles=2)
    np.testing.assert_array_equal(op.index, np.stack([np.arange(42)] * 2))
    np.testing.assert_array_equal(op.weight, 0.0)
    np.testing.assert_array_equal(op.lambda_max, 0.0)
    assert any("42 isolated vertices" in m for m in msgs)


# ------------------------------------------------------------------ isolated vertices

def test_isolated_vertices_have_zero_rows_and_leave_the_rest_unchanged():
    pos, face = bumpy(2)
    n = len(pos)
    extra = np.array([[3.0, 0, 0], [0, 0, 0], [np.pi, 1, 2]])
    big = np.concatenate([pos, extra])
    perm = np.random.default_rng(0).permutation(len(big))  # interleave them
    inv = np.argsort(perm)
    op, msgs = mesh_warnings(albo_operators, big[perm], inv[face])
    assert any(m.startswith("3 isolated vertices") for m in msgs)
    ref = albo_operators(pos, face)
    np.testing.assert_allclose(op.lambda_max, ref.lambda_max, rtol=1e-9)
    dense = dense_operators(op.index, op.weight, len(big))[:, inv][:, :, inv]  # back to old order
    np.testing.assert_allclose(dense[:, :n, :n], dense_operators(ref.index, ref.weight, n),
                               atol=1e-9)
    np.testing.assert_array_equal(dense[:, n:, :], 0.0)
    np.testing.assert_array_equal(dense[:, :, n:], 0.0)
    # their self-loops are in the pattern, with weight 0
    loops = op.index[0] == op.index[1]
    assert loops.sum() == len(big)
    assert_spectrum(op, big[perm], inv[face])


# ------------------------------------------------------------ degenerate and needles

def test_zero_area_faces_are_dropped_and_their_lone_vertices_isolated():
    pos, face = bumpy(2)
    n = len(pos)
    # a copy of vertex 0 (same position) in a face with 0 and a neighbour: zero area
    big = np.concatenate([pos, pos[:1], [0.5 * (pos[0] + pos[face[0, 1]])]])
    degenerate = [[0, n, face[0, 1]], [0, face[0, 1], n + 1]]  # coincident; collinear
    faces = np.concatenate([face[:100], degenerate, face[100:]])
    op, msgs = mesh_warnings(albo_operators, big, faces)
    assert any("2 zero-area faces: [100, 101]" in m for m in msgs)
    assert any("2 isolated vertices: [162, 163]" in m for m in msgs)
    ref = albo_operators(pos, face)
    dense = dense_operators(op.index, op.weight, n + 2)
    np.testing.assert_allclose(dense[:, :n, :n], dense_operators(ref.index, ref.weight, n),
                               atol=1e-9)
    np.testing.assert_array_equal(dense[:, n:], 0.0)


def test_degenerate_threshold_is_relative_to_the_mesh_scale():
    pos, face = bumpy(1)
    tiny, msgs = mesh_warnings(albo_operators, pos * 1e-9, face)
    assert not msgs
    np.testing.assert_allclose(tiny.weight, albo_operators(pos, face).weight, atol=1e-8)


@pytest.mark.parametrize("scale", [1e-200, 1e-120, 1e120, 1e250])
def test_extreme_coordinate_scales(scale):
    # Areas would under- or overflow; the operator is scale invariant.
    pos, face = bumpy(1)
    op, msgs = mesh_warnings(albo_operators, pos * scale, face)
    assert not msgs
    np.testing.assert_allclose(op.weight, albo_operators(pos, face).weight, atol=1e-10)


def test_principal_directions_ignore_degenerate_faces():
    pos, face = bumpy(2)
    big = np.concatenate([pos, pos[:1]])
    faces = np.concatenate([face, [[0, len(pos), face[0, 1]]]])
    with pytest.warns(MeshWarning):
        dirs = principal_directions(big, faces)
    ref = principal_directions(pos, face)
    np.testing.assert_allclose(np.abs(np.einsum("nd,nd->n", dirs.u_max[:-1], ref.u_max)), 1.0,
                               atol=1e-9)


def split_face(pos, face, f, point):
    """Replace face f by three faces around a new vertex at ``point``."""
    i, j, k = face[f]
    m = len(pos)
    new = [[i, j, m], [j, k, m], [k, i, m]]
    return np.concatenate([pos, [point]]), np.concatenate([np.delete(face, f, 0), new])


@pytest.mark.parametrize("kind", ["cap", "spike"])
@pytest.mark.parametrize("eps", [1e-4, 1e-7])
def test_needle_triangles_stay_finite(kind, eps):
    pos, face = bumpy(2)
    i, j, k = pos[face[0]]
    point = (0.5 * (i + j) + eps * (k - 0.5 * (i + j)) if kind == "cap"  # nearly on edge ij
             else i + eps * ((i + j + k) / 3 - i))                       # nearly on vertex i
    pos2, face2 = split_face(pos, face, 0, point)
    for alpha in (0.0, 10.0):
        op, msgs = mesh_warnings(albo_operators, pos2, face2, alpha=alpha, num_angles=4)
        assert not msgs  # thin but not degenerate: kept
        assert_spectrum(op, pos2, face2)
    # the needle really is extreme: a huge cotangent weight in the stiffness
    S = cotangent_laplacian(pos2, face2)
    assert np.abs(S).max() > 0.1 / eps


def test_near_zero_needle_becomes_degenerate():
    pos, face = bumpy(2)
    i, j, k = pos[face[0]]
    pos2, face2 = split_face(pos, face, 0, 0.5 * (i + j) + 1e-13 * (k - 0.5 * (i + j)))
    op, msgs = mesh_warnings(albo_operators, pos2, face2)
    assert any("1 zero-area faces" in m for m in msgs)
    assert_spectrum(op, pos2, face2)


def sliver_on_edge(pos, face, f=0, t=1.0 / 3.0):
    """``pos``, ``face`` with a vertex inserted on the edge ``a-b`` of face ``f = (a, b, c)``
    at ``a + t (b - a)``: that face split in two, and the zero-area face ``(b, m, a)``
    (last) closing the edge, as exporters leave where they removed a T-junction."""
    a, b, c = face[f]
    m = len(pos)
    point = pos[a] + t * (pos[b] - pos[a])
    faces = np.concatenate([np.delete(face, f, 0), [[a, m, c], [m, b, c], [b, m, a]]])
    return np.concatenate([pos, [point]]), faces


def test_sliver_left_by_rounding_to_float32_is_a_zero_area_face():
    # In float64 the inserted vertex lies on the edge to 1e-16: the closing face is
    # dropped by the relative tolerance. Rounded to float32 it is off the edge by ~1e-8
    # and the face has an area of ~1e-7 of the mean (far above DEGENERATE_AREA_TOL),
    # with cotangent weights of ~1e7 that would swamp the operator; its area is within
    # what the rounding can make of a zero-area face, so it is dropped too.
    pos, face = bumpy(2)
    pos, face = sliver_on_edge(pos, face, f=7)
    low = pos.astype(np.float32)
    from torch_acs.geometry.mesh import face_areas

    area = face_areas(low.astype(np.float64), face)
    assert 1e-9 < area[-1] / area.mean() < 1e-5  # the test's premise
    op, msgs = mesh_warnings(albo_operators, low, face, num_angles=2)
    last = len(face) - 1
    assert any(f"1 zero-area faces: [{last}]" in m and "rounding" in m for m in msgs), msgs
    ref = albo_operators(low.astype(np.float64), face[:-1], num_angles=2)
    np.testing.assert_array_equal(op.lambda_max, ref.lambda_max)
    np.testing.assert_array_equal(op.index, ref.index)
    np.testing.assert_array_equal(op.weight, ref.weight)
    # the same values read as float64 measurements are a (thin) face and stay
    kept, msgs = mesh_warnings(albo_operators, low.astype(np.float64), face, num_angles=2)
    assert not any("zero-area" in m for m in msgs)
    # and so would the float32 sliver without the rounding rule: the operator it spoils
    old = albo_operators(low, face, num_angles=2, roundoff=0.0)
    assert np.abs(old.lambda_max - ref.lambda_max).max() > 0.3
    # principal directions and the transform judge it the same way
    with pytest.warns(MeshWarning, match="rounding"):
        principal_directions(low, face)
    data = ALBOTransform(num_angles=2)(as_data(low, face))
    expected = ALBOTransform(num_angles=2)(as_data(low.astype(np.float64), face[:-1]))
    torch.testing.assert_close(data.albo_weight, expected.albo_weight.float())


def test_degenerate_faces_bound_rounding_of_exactly_degenerate_faces():
    from torch_acs.geometry.mesh import face_areas
    from torch_acs.geometry.validation import degenerate_faces, unit_roundoff

    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 2000, 3)) * rng.uniform(0.01, 100.0, size=(2, 2000, 1))
    t = rng.uniform(-0.5, 1.5, size=(2000, 1))
    offset = rng.normal(size=(2000, 1, 3)) * 100.0
    exact = np.stack([a, b, a + t * (b - a)], 1) + offset   # collinear up to float64 rounding
    # equilateral triangles of side 1-2 near the origin, turned at random: in float16 as
    # in float32 their areas are far above what rounding can change
    turn = np.linalg.qr(rng.normal(size=(2000, 3, 3)))[0]
    unit = np.array([[1.0, 0, 0], [-0.5, 0.75 ** 0.5, 0], [-0.5, -0.75 ** 0.5, 0]]) / 3 ** 0.5
    proper = (np.einsum("fij,vj->fvi", turn, unit) * rng.uniform(1, 2, size=(2000, 1, 1))
              + offset / 20)
    face = np.arange(6000).reshape(-1, 3)
    for dtype in (np.float16, np.float32):
        u = unit_roundoff(dtype)
        for corners, expected in ((exact, True), (proper, False)):
            pos = corners.astype(dtype).astype(np.float64).reshape(-1, 3)
            flags = degenerate_faces(pos, face, face_areas(pos, face), 0.0, u)
            assert flags.all() if expected else not flags.any(), (dtype, expected, flags.mean())
    assert unit_roundoff(np.int32) == 0.0 and unit_roundoff(torch.float32) == 2.0 ** -24
    assert unit_roundoff(torch.bfloat16) == 2.0 ** -8


def test_faust_registration_in_float32_keeps_every_face(faust0):
    from torch_acs.geometry.mesh import face_areas
    from torch_acs.geometry.validation import degenerate_faces, unit_roundoff

    pos, face = faust0  # the file stores float32 coordinates
    pos64 = pos.astype(np.float32).astype(np.float64)
    flags = degenerate_faces(pos64, face, face_areas(pos64, face), 1e-10,
                             unit_roundoff(np.float32))
    assert not flags.any()


def test_all_faces_degenerate_after_rounding_are_refused():
    pos = np.array([[0.0], [1.3], [2.9], [4.1]]) * [1, 1 / 3, 0.1] + [0.7, -0.2, 0.05]
    face = np.array([[0, 1, 2], [1, 2, 3]])
    low = as_data(pos, face)
    from torch_acs.geometry.mesh import face_areas

    assert face_areas(low.pos.double().numpy(), face).all()  # not exactly zero as stored
    with pytest.raises(ValueError, match="all 2 faces of data.face have zero area.*float32"):
        ALBOTransform(num_angles=2)(low)


# -------------------------------------------------------------------- boundaries

def test_open_cylinder_and_disk_are_finite_with_unit_spectrum():
    cyl = primitives.cylinder(12, 7, radius=1.0, height=3.0)
    sphere_pos, sphere_face = primitives.icosphere(2)
    cap = sphere_face[sphere_pos[sphere_face].mean(1)[:, 2] > 0.3]
    disk = compact(sphere_pos, cap)
    for pos, face in (cyl, disk):
        _, _, count = mesh_edges(face)
        assert (count == 1).any()  # really open
        for alpha in (0.0, 10.0):
            op, msgs = mesh_warnings(albo_operators, pos, face, alpha=alpha)
            assert not msgs
            assert_spectrum(op, pos, face)
            ev = np.linalg.eigvals(dense_operators(op.index, op.weight, len(pos))[0]).real
            assert ev.min() == pytest.approx(-1, abs=1e-8)
            assert ev.max() == pytest.approx(1, abs=1e-8)


def test_boundary_is_natural_neumann_fem():
    # alpha = 0 on an open mesh: exactly the normalised cotangent Laplacian,
    # whose boundary edges just have one cotangent (no boundary condition imposed).
    pos, face = primitives.icosphere(2)
    pos, face = compact(pos, face[pos[face].mean(1)[:, 2] > -0.2])
    op = albo_operators(pos, face, alpha=0.0, num_angles=1)
    ref, lam = isotropic_albo(pos, face, vertex_masses(pos, face))
    np.testing.assert_allclose(dense_operators(op.index, op.weight, len(pos))[0], ref, atol=1e-10)
    constants = cotangent_laplacian(pos, face) @ np.ones(len(pos))
    np.testing.assert_allclose(constants, 0, atol=1e-10)  # constants: no flux


# ---------------------------------------------------------- non-manifold, duplicates

def test_non_manifold_edge_warns_has_no_dihedral_and_stays_finite():
    pos, face = bumpy(2)
    i, j = int(face[0, 0]), int(face[0, 1])
    fin = np.concatenate([pos, [2.0 * (pos[i] + pos[j])]])
    faces = np.concatenate([face, [[i, j, len(pos)]]])
    op, msgs = mesh_warnings(albo_operators, fin, faces)
    assert any("1 non-manifold edges" in m and str([min(i, j), max(i, j)]) in m for m in msgs)
    assert_spectrum(op, fin, faces)
    edges, face_edge, count = mesh_edges(faces)
    beta = signed_dihedral_angles(fin, faces, edges, face_edge, count)
    assert beta[(count == 3)] == pytest.approx(0.0)
    assert np.abs(beta[count == 2]).min() > 0


def test_duplicate_vertices_are_disconnected_copies():
    # A cylinder cut open along a seam whose vertices are duplicated (as in UV-mapped meshes).
    around, along = 12, 6
    phi = 2 * np.pi * np.arange(around + 1) / around
    z = np.linspace(-1, 1, along)
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    pos = np.stack([np.cos(pp), np.sin(pp), zz], -1).reshape(-1, 3)
    pos[:, :2] = np.where(np.abs(pos[:, :2]) < 1e-12, 0.0, pos[:, :2])
    cols = around + 1
    r, c = np.meshgrid(np.arange(along - 1), np.arange(around), indexing="ij")
    v00 = (r * cols + c).ravel()
    face = np.concatenate([np.stack([v00, v00 + 1, v00 + cols + 1], 1),
                           np.stack([v00, v00 + cols + 1, v00 + cols], 1)])
    pos[around::cols] = pos[0::cols]  # exact copies of the first column
    op, msgs = mesh_warnings(albo_operators, pos, face)
    assert any(f"{along} pairs of distinct boundary vertices share a position" in m for m in msgs)
    assert_spectrum(op, pos, face)
    first, last = set(range(0, len(pos), cols)), set(range(around, len(pos), cols))
    assert not any((s in first and t in last) or (s in last and t in first) for s, t in op.index.T)


def test_bow_tie_vertex_stays_finite():
    # Two spheres touching at one shared vertex (a non-manifold vertex, manifold edges).
    a_pos, a_face = bumpy(1)
    b_pos = 2 * a_pos[0] - a_pos  # a copy mirrored through a's vertex 0 (reversed faces)
    n = len(a_pos)
    relabel = np.arange(n) + n - 1
    relabel[0] = 0                               # glue vertex 0
    pos = np.concatenate([a_pos, b_pos[1:]])
    face = np.concatenate([a_face, relabel[a_face][:, [0, 2, 1]]])
    op, msgs = mesh_warnings(albo_operators, pos, face)
    assert not msgs
    assert_spectrum(op, pos, face)


# --------------------------------------------------------------------- components

def test_components_share_a_global_lambda():
    a_pos, a_face = bumpy(1)
    b_pos, b_face = primitives.torus(12, 8)
    b_pos = 0.3 * b_pos + [5.0, 0, 0]
    pos = np.concatenate([a_pos, b_pos])
    face = np.concatenate([a_face, b_face + len(a_pos)])
    op = albo_operators(pos, face, num_angles=4)
    A, B = albo_operators(a_pos, a_face, num_angles=4), albo_operators(b_pos, b_face, num_angles=4)
    lam = np.maximum(A.lambda_max, B.lambda_max)
    np.testing.assert_allclose(op.lambda_max, lam, rtol=1e-9)
    dense = dense_operators(op.index, op.weight, len(pos))
    na = len(a_pos)
    np.testing.assert_array_equal(dense[:, :na, na:], 0.0)
    for part, sl in ((A, slice(0, na)), (B, slice(na, None))):
        n = len(dense[0, sl, sl])
        ref = dense_operators(part.index, part.weight, n)
        # the component's own operator, rescaled to the global lambda*
        expect = (part.lambda_max / lam)[:, None, None] * (ref + np.eye(n)) - np.eye(n)
        np.testing.assert_allclose(dense[:, sl, sl], expect, atol=1e-9)
    assert_spectrum(op, pos, face)


# ------------------------------------------------------------- undefined directions

def test_direction_confidence():
    def dirs(k_max, k_min):
        n = len(k_max)
        u = np.tile([1.0, 0, 0], (n, 1))
        return PrincipalDirections(u, np.tile([0, 1.0, 0], (n, 1)), np.asarray(k_max, float),
                                   np.asarray(k_min, float))
    w = direction_confidence(dirs([0.1, 0.1, 0.1, 0.0, 1e-9, 0.1, -0.1],
                                  [0.1, 0.0, 0.1 - 1e-12, 0.0, 0.0, 0.1 - 1e-6, -0.1 - 1e-3]))
    np.testing.assert_array_equal(w[[0, 2, 3, 4]], 0.0)  # umbilic, near umbilic, flat, flat
    np.testing.assert_array_equal(w[[1, 6]], 1.0)
    assert 0 < w[5] < 1  # inside the ramp: continuous, not a jump
    zero = dirs([0.1], [0.0])._replace(u_max=np.zeros((1, 3)))
    assert direction_confidence(zero)[0] == 0.0


def test_face_frames_fall_back_where_directions_cancel():
    pos = np.array([[0, 0, 0], [1.0, 0, 0], [0.3, 1, 0]])
    face = np.array([[0, 1, 2]])
    deg = np.radians([0, 60, 120])
    lines = np.stack([np.cos(deg), np.sin(deg), np.zeros(3)], 1)  # three lines 60 degrees apart
    u, v, n, w = face_frames(pos, face, lines)
    assert w[0] == 0.0
    np.testing.assert_allclose(u[0], [1, 0, 0], atol=1e-15)  # the first edge: still a frame
    np.testing.assert_allclose(v[0], [0, 1, 0], atol=1e-15)
    aligned = np.tile([np.cos(0.2), np.sin(0.2), 0], (3, 1)) * [[1], [-1], [1]]  # signs arbitrary
    u, _, _, w = face_frames(pos, face, aligned)
    assert w[0] == 1.0 and abs(abs(u[0] @ aligned[0]) - 1) < 1e-12
    perpendicular = np.array([[1.0, 0, 0], [0, 1, 0], [0.6, 0.8, 0]])
    _, _, _, w = face_frames(pos, face, perpendicular, np.array([1.0, 1.0, 0.0]))
    assert w[0] == 0.0  # two perpendicular lines and a corner without direction
    _, _, _, w = face_frames(pos, face, aligned, np.array([1.0, 1.0, 0.5]))
    assert w[0] == pytest.approx(2.5 / 3)
    normal_dirs = np.tile([0, 0, 1.0], (3, 1))  # along the normal: nothing in the plane
    assert face_frames(pos, face, normal_dirs)[3][0] == 0.0


@pytest.mark.parametrize("directions", ["robust", "released"])
def test_flat_plane_is_isotropic_and_rotation_invariant(directions):
    pos, face = plane_grid(12)
    rng = np.random.default_rng(4)
    moved = 2.7 * pos @ random_rotation(rng).T + rng.normal(size=3)
    a = albo_operators(moved, face, alpha=10.0, directions=directions)
    b = albo_operators(1.3 * pos @ random_rotation(rng).T - 4.0, face, alpha=10.0,
                       directions=directions)
    iso = albo_operators(pos, face, alpha=0.0)
    assert np.abs(a.weight - b.weight).max() < 1e-6
    assert np.abs(a.weight - iso.weight).max() < 1e-9  # D = I everywhere
    assert_spectrum(a, pos, face)


def test_plane_with_bump_is_anisotropic_only_on_the_bump():
    pos, face = plane_grid(16)
    centre = pos[:, :2].mean(0)
    r2 = ((pos[:, :2] - centre) ** 2).sum(1)
    pos[:, 2] = 2.0 * np.exp(-r2 / 4.0) * (r2 < 9)  # exactly flat away from the bump
    rng = np.random.default_rng(7)
    moved = pos @ random_rotation(rng).T + rng.normal(size=3)
    a = albo_operators(pos, face, num_angles=4)
    b = albo_operators(moved, face, num_angles=4)
    assert np.abs(a.weight - b.weight).max() < 1e-6
    # Smoothing spreads the curvature by one ring per pass: 2 passes keep the rim flat.
    dirs = principal_directions(pos, face, smoothing=2)
    w = face_frames(pos, face, dirs.u_max, direction_confidence(dirs))[3]
    far = (r2[face] > 60).all(1)
    near = (r2[face] < 2).all(1)
    assert far.sum() > 30 and (w[far] == 0).all() and (w[near] == 1).all()
    assert rel_diff(a.weight[:, 0], a.weight[:, 2]) > 1e-3  # anisotropy survives on the bump


@pytest.mark.parametrize("mesh", ["icosphere", "uv_sphere"])
def test_spheres_are_rotation_invariant(mesh):
    # Symmetric points of a tessellated sphere (the 12 icosahedron vertices, the
    # poles, the 20 face centres) have round-off directions; they fall back.
    pos, face = primitives.icosphere(2) if mesh == "icosphere" else primitives.uv_sphere(10, 20)
    rng = np.random.default_rng(11)
    a = albo_operators(pos, face)
    b = albo_operators(3.0 * pos @ random_rotation(rng).T + 1.0, face)
    assert np.abs(a.weight - b.weight).max() < 1e-6
    assert_spectrum(a, pos, face)


# -------------------------------------------------------------------- orientation

def test_flipped_faces_are_reoriented():
    pos, face = bumpy(2)
    rng = np.random.default_rng(2)
    flip = rng.random(len(face)) < 0.3
    bad = face.copy()
    bad[flip] = bad[flip][:, [0, 2, 1]]
    op, msgs = mesh_warnings(albo_operators, pos, bad)
    assert any(m.startswith(f"reversed {flip.sum()} faces") for m in msgs)
    np.testing.assert_allclose(op.weight, albo_operators(pos, face).weight, atol=1e-12)
    # Mostly flipped: the majority (by area) wins, i.e. the mesh seen from inside.
    op, _ = mesh_warnings(albo_operators, pos, np.where(flip[:, None], face, face[:, [0, 2, 1]]))
    np.testing.assert_allclose(op.weight, albo_operators(pos, face[:, [0, 2, 1]]).weight,
                               atol=1e-12)


def test_reorientation_on_open_mesh_and_consistent_inward_component_kept():
    pos, face = primitives.cylinder(12, 8, height=3.0)
    bad = face.copy()
    bad[::5] = bad[::5][:, [0, 2, 1]]
    op, msgs = mesh_warnings(albo_operators, pos, bad)
    assert any("reversed" in m for m in msgs)
    np.testing.assert_allclose(op.weight, albo_operators(pos, face).weight, atol=1e-12)
    # A coherently inward-facing component is not an inconsistency.
    s_pos, s_face = bumpy(1)
    both_pos = np.concatenate([s_pos, s_pos + 5.0])
    both_face = np.concatenate([s_face, s_face[:, [0, 2, 1]] + len(s_pos)])
    _, msgs = mesh_warnings(albo_operators, both_pos, both_face)
    assert not msgs


def test_non_orientable_mesh_is_cut_along_a_seam():
    pos, face = mobius()
    bad = face.copy()
    bad[::3] = bad[::3][:, [0, 2, 1]]
    op, msgs = mesh_warnings(albo_operators, pos, bad)
    assert any("not orientable" in m for m in msgs)
    assert_spectrum(op, pos, face)
    clean = clean_mesh(pos, bad, warn=False)
    edges, face_edge, count = clean.topology
    beta = signed_dihedral_angles(pos, clean.face, edges, face_edge, count)
    # exactly one seam edge remains where neighbours disagree; it has no dihedral angle
    start = clean.face[:, [1, 2, 0]].ravel()
    end = clean.face[:, [2, 0, 1]].ravel()
    forward = np.bincount(face_edge.ravel(), weights=start < end, minlength=len(edges))
    seam = (count == 2) & (forward != 1)
    assert seam.sum() == 1 and beta[seam] == 0.0


def test_repeated_faces_are_dropped():
    pos, face = bumpy(2)
    faces = np.concatenate([face, face[:4, [0, 2, 1]], face[7:8, [1, 2, 0]]])
    op, msgs = mesh_warnings(albo_operators, pos, faces)
    assert any("5 repeated faces" in m for m in msgs)
    np.testing.assert_allclose(op.weight, albo_operators(pos, face).weight, atol=1e-12)


# ------------------------------------------------------------------- last defences

def test_lanczos_failure_falls_back_to_an_upper_bound(monkeypatch):
    import scipy.sparse.linalg as spla

    pos, face = bumpy(2)
    ref = albo_operators(pos, face, num_angles=2)

    def fail(*args, **kwargs):
        raise spla.ArpackNoConvergence("no convergence", np.array([]), np.array([]))

    monkeypatch.setattr(albo_module.spla, "eigsh", fail)
    with pytest.warns(MeshWarning, match="Gershgorin"):
        op = albo_operators(pos, face, num_angles=2)
    assert (op.lambda_max >= ref.lambda_max).all()
    assert_spectrum(op, pos, face)


def test_largest_eigenvalue_on_symmetric_mesh():
    # A smooth Lanczos start can miss the top eigenvector of a symmetric mesh.
    pos, face = primitives.cylinder(12, 6)
    op = albo_operators(pos, face)
    for h, L in enumerate(dense_operators(op.index, op.weight, len(pos))):
        assert np.linalg.eigvals(L).real.max() == pytest.approx(1.0, abs=1e-8), h
    import scipy.sparse as sp
    m = sp.random(150, 150, density=0.05, random_state=1)
    m = m + m.T
    assert largest_eigenvalue(m) == pytest.approx(np.linalg.eigvalsh(m.toarray())[-1], rel=1e-9)


def test_non_finite_operator_is_an_error_not_a_result():
    index = np.array([[0, 1, 2], [0, 0, 2]])
    weight = np.ones((3, 2))
    check_finite_operator(weight, index)
    weight[2, 1] = np.nan
    with pytest.raises(FloatingPointError, match=r"vertices: \[2\]"):
        check_finite_operator(weight, index)


# -------------------------------------------------------------------- transform

def as_data(pos, face):
    return Data(pos=torch.as_tensor(np.asarray(pos), dtype=torch.float32),
                face=torch.as_tensor(np.asarray(face).T.copy(), dtype=torch.long))


@pytest.mark.parametrize("make, exc, match", [
    (lambda d: Data(pos=d.pos), ValueError, "needs a triangle mesh.*missing: data.face.*mesh it"),
    (lambda d: Data(pos=d.pos, face=d.face[:, :0]), ValueError, r"triangle mesh.*\[3, 0\].*mesh it"),
    (lambda d: Data(pos=d.pos, face=d.face.t()[:0]), ValueError, r"triangle mesh.*\[0, 3\].*mesh it"),
    (lambda d: Data(face=d.face), ValueError, "missing: data.pos"),
    (lambda d: Data(pos=d.pos, face=d.face.float()), TypeError, "integer tensor"),
    (lambda d: Data(pos=d.pos, face=d.face.t().contiguous()), ValueError, r"\[F, 3\]"),
    (lambda d: Data(pos=d.pos, face=torch.cat([d.face, d.face[:1]])), ValueError, "quads"),
    (lambda d: Data(pos=d.pos.long(), face=d.face), TypeError, "floating point"),
    (lambda d: Data(pos=d.pos[:, :2], face=d.face), ValueError, r"\[N, 3\]"),
    (lambda d: Data(pos=d.pos.numpy(), face=d.face), TypeError, "torch.Tensor"),
    (lambda d: Data(pos=d.pos.index_fill(0, torch.tensor([3]), float("nan")), face=d.face),
     ValueError, r"NaN.*\[3\]"),
    (lambda d: Data(pos=d.pos, face=d.face.index_fill(1, torch.tensor([2]), 99)), ValueError,
     r"outside \[0, 42\).*faces: \[2\]"),
])
def test_transform_errors(make, exc, match):
    data = as_data(*bumpy(1))
    with pytest.raises(exc, match=match):
        ALBOTransform(num_angles=2)(make(data))


def test_transform_accepts_int32_faces_and_float64_positions():
    pos, face = bumpy(1)
    a = ALBOTransform(num_angles=2)(as_data(pos, face))
    b = ALBOTransform(num_angles=2)(Data(pos=torch.tensor(pos, dtype=torch.float32).double(),
                                         face=torch.tensor(face.T, dtype=torch.int32)))
    assert torch.equal(a.albo_index, b.albo_index)
    assert b.albo_weight.dtype == torch.float64  # the weights follow pos's dtype
    torch.testing.assert_close(a.albo_weight, b.albo_weight.float())


@IGNORE_MESH_WARNINGS
@pytest.mark.parametrize("case", ["isolated", "no_faces", "empty"])
def test_edge_case_meshes_flow_through_acs_cheb_conv(case):
    pos, face = bumpy(1)
    if case == "isolated":
        pos = np.concatenate([pos, [[4.0, 0, 0], [0, 4.0, 0]]])
    elif case == "no_faces":
        face = np.zeros((0, 3), dtype=np.int64)
    else:
        pos, face = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    data = as_data(pos, face)
    if case == "isolated":
        data = ALBOTransform(num_angles=4)(data)
    else:
        # The transform refuses point clouds; the low-level operators still handle them.
        with pytest.raises(ValueError, match="needs a triangle mesh"):
            ALBOTransform(num_angles=4)(data)
        op = albo_operators(pos, face, num_angles=4)
        data.albo_index = torch.from_numpy(op.index).long()
        data.albo_weight = torch.from_numpy(op.weight).float()
    n = len(pos)
    assert data.albo_index.shape[1] == data.albo_weight.shape[0] >= n
    assert torch.isfinite(data.albo_weight).all()
    torch.manual_seed(0)
    conv = ACSChebConv(3, 5, K=6, num_angles=4)
    x = torch.randn(n, 3)
    out = conv(x, data.albo_index, data.albo_weight)
    assert out.shape == (n, 5) and torch.isfinite(out).all()
    if case != "empty":
        # An isolated vertex has L~ = 0 there: T_k(0) = cos(k pi / 2), its own features only.
        iso = torch.arange(n) >= (n - 2 if case == "isolated" else 0)
        cos = torch.tensor([np.cos(k * np.pi / 2) for k in range(1, 6)], dtype=torch.float32)
        w = conv.weight_0 + torch.einsum("k,khio->io", cos, conv.weight)
        torch.testing.assert_close(out[iso], x[iso] @ w + conv.bias, rtol=1e-5, atol=1e-5)
    # in a batch next to a normal mesh
    normal = ALBOTransform(num_angles=4)(as_data(*bumpy(1)))
    batch = Batch.from_data_list([data, normal])
    x = torch.randn(batch.num_nodes, 3)
    out = conv(x, batch.albo_index, batch.albo_weight)
    torch.testing.assert_close(out[n:], conv(x[n:], normal.albo_index, normal.albo_weight))


# ------------------------------------------------------------- property-based

BASES = {
    "ico1": lambda: primitives.icosphere(1),
    "ico2": lambda: primitives.icosphere(2),
    "torus": lambda: primitives.torus(12, 8),
    "cylinder": lambda: primitives.cylinder(10, 6, height=2.0),
}


@st.composite
def random_meshes(draw):
    """Perturbed primitives with random faces deleted (boundaries, isolated vertices,
    bow-ties, small components)."""
    base = draw(st.sampled_from(sorted(BASES)))
    seed = draw(st.integers(0, 2 ** 32 - 1))
    noise = draw(st.sampled_from([0.0, 0.01, 0.1, 0.3]))
    drop = draw(st.sampled_from([0.0, 0.05, 0.3]))
    pos, face = BASES[base]()
    rng = np.random.default_rng(seed)
    edges, _, _ = mesh_edges(face)
    h = np.linalg.norm(pos[edges[:, 0]] - pos[edges[:, 1]], axis=1).mean()
    pos = pos + noise * h * rng.normal(size=pos.shape)
    face = face[rng.random(len(face)) >= drop]
    return pos, face, rng


PROPERTY = settings(max_examples=20, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


@IGNORE_MESH_WARNINGS
@PROPERTY
@given(random_meshes())
def test_property_finite_with_unit_spectrum(mesh):
    pos, face, _ = mesh
    op = albo_operators(pos, face, num_angles=3)
    assert_spectrum(op, pos, face, tol=1e-7)
    isolated = ~np.isin(np.arange(len(pos)), face)
    touches = isolated[op.index[0]] | isolated[op.index[1]]
    assert (op.weight[touches] == 0).all()


@IGNORE_MESH_WARNINGS
@PROPERTY
@given(random_meshes())
def test_property_relabelling_permutes_the_operator(mesh):
    pos, face, rng = mesh
    perm = rng.permutation(len(pos))  # new vertex i = old perm[i]
    inv = np.argsort(perm)
    a = dense_operators(*albo_operators(pos, face, num_angles=3)[:2], len(pos))
    b = dense_operators(*albo_operators(pos[perm], inv[face], num_angles=3)[:2], len(pos))
    np.testing.assert_allclose(b, a[:, perm][:, :, perm], atol=1e-8)


@IGNORE_MESH_WARNINGS
@PROPERTY
@given(random_meshes(), st.floats(-3, 3))
def test_property_rigid_motion_and_scale_invariance(mesh, log_scale):
    pos, face, rng = mesh
    moved = 10.0 ** log_scale * pos @ random_rotation(rng).T + rng.normal(size=3)
    a = albo_operators(pos, face, num_angles=3)
    b = albo_operators(moved, face, num_angles=3)
    np.testing.assert_array_equal(a.index, b.index)
    assert np.abs(a.weight - b.weight).max() < 1e-5


@pytest.mark.parametrize("make", [lambda: SpectralFeatures(k=24, cat=True),
                                  lambda: SHOTTransform(radius=0.5, relative=False, cat=True)])
def test_feature_transforms_read_bfloat16_positions_as_their_values(make):
    """NumPy has no bfloat16: the feature transforms read such positions as the
    float64 numbers they stand for (once a TypeError from ``.numpy()``)."""
    pos, face = bumpy(1)
    low = as_data(pos, face)
    low.pos = low.pos.to(torch.bfloat16)
    low.x = torch.ones(low.num_nodes, 1, dtype=torch.bfloat16)
    out = make()(low)
    ref = make()(Data(pos=low.pos.double(), face=low.face))  # no data.x: features only
    assert out.x.dtype == torch.float32 and out.x.shape == (low.num_nodes, ref.x.size(1) + 1)
    torch.testing.assert_close(out.x[:, 1:], ref.x, rtol=0, atol=0)
    assert torch.equal(out.x[:, 0], torch.ones(low.num_nodes))


def test_faces_all_of_zero_area_are_refused():
    pos = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], dtype=np.float64)
    face = np.array([[0, 1, 2], [1, 2, 3]])
    with pytest.raises(ValueError, match="all 2 faces of data.face have zero area"):
        ALBOTransform(num_angles=2)(as_data(pos, face))


def test_bfloat16_positions_are_read_as_their_values():
    pos, face = bumpy(1)
    low = as_data(pos, face)
    low.pos = low.pos.to(torch.bfloat16)
    out = ALBOTransform(num_angles=2)(low)
    ref = as_data(low.pos.double().numpy(), face)
    ref = ALBOTransform(num_angles=2)(ref)
    assert out.albo_weight.dtype == torch.bfloat16
    torch.testing.assert_close(out.albo_weight.double(), ref.albo_weight.to(torch.bfloat16).double())
