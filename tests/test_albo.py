import numpy as np
import pytest
import torch
from torch_geometric.data import Batch, Data

from conftest import bumpy_sphere, random_rotation
from dense import dense_operators, isotropic_albo
from torch_acs import ALBOTransform
from torch_acs.geometry import albo_operators, principal_directions, vertex_masses
from torch_acs.geometry import primitives

# Reference figures for FAUST tr_reg_000 (alpha=10, 10 smoothing passes, robust directions).
FAUST_LAMBDA = [2.62, 2.66, 2.66, 2.62, 2.48, 2.45, 2.51, 2.54]


def angle_deg(u, v):
    cos = np.abs(np.einsum("nd,nd->n", u, v)) / (
        np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
    return np.degrees(np.arccos(np.clip(cos, 0, 1)))


def test_isotropic_equals_normalised_cotangent_laplacian():
    pos, face = bumpy_sphere(1)
    op = albo_operators(pos, face, alpha=0.0, num_angles=3)
    ref, lam = isotropic_albo(pos, face, vertex_masses(pos, face))
    dense = dense_operators(op.index, op.weight, len(pos))
    for h in range(3):
        np.testing.assert_allclose(dense[h], ref, atol=1e-12)
    np.testing.assert_allclose(op.lambda_max, lam, rtol=1e-9)


def test_isotropic_ignores_curvature_options():
    pos, face = bumpy_sphere(1)
    a = albo_operators(pos, face, alpha=0.0, curvature_smoothing=0, directions="released")
    b = albo_operators(pos, face, alpha=0.0, curvature_smoothing=7, directions="robust")
    np.testing.assert_array_equal(a.weight, b.weight)


@pytest.mark.parametrize("alpha", [0.0, 1.0, 10.0, 100.0])
def test_spectrum_within_unit_interval(alpha):
    pos, face = bumpy_sphere(2)
    op = albo_operators(pos, face, alpha=alpha, num_angles=4)
    for L in dense_operators(op.index, op.weight, len(pos)):
        ev = np.linalg.eigvals(L)
        assert np.abs(ev.imag).max() < 1e-8  # similar to a symmetric matrix
        assert ev.real.max() == pytest.approx(1.0, abs=1e-8)
        assert ev.real.min() >= -1 - 1e-8
        assert ev.real.min() == pytest.approx(-1.0, abs=1e-8)  # constants of N~'s null space


def test_operator_is_not_mass_normalised_laplacian():
    # The degree normalisation must not map constants to constants (issue: constant input).
    pos, face = bumpy_sphere(2)
    op = albo_operators(pos, face)
    L = dense_operators(op.index, op.weight, len(pos))
    out = L[0] @ np.ones(len(pos))
    assert out.std() > 1e-3


def test_anisotropy_differs_between_angles():
    pos, face = bumpy_sphere(2)
    op = albo_operators(pos, face, num_angles=4)
    rel = np.abs(op.weight[:, 0] - op.weight[:, 2]).sum() / np.abs(op.weight[:, 0]).sum()
    assert rel > 0.05


@pytest.mark.parametrize("directions", ["robust", "released", "tangent"])
def test_rigid_motion_and_scale_invariance(directions):
    pos, face = bumpy_sphere(2)
    rng = np.random.default_rng(1)
    moved = 3.7 * pos @ random_rotation(rng).T + rng.normal(size=3)
    a = albo_operators(pos, face, directions=directions)
    b = albo_operators(moved, face, directions=directions)
    np.testing.assert_array_equal(a.index, b.index)
    rel = np.abs(a.weight - b.weight).sum() / np.abs(a.weight).sum()
    assert rel < 1e-9


def test_period_pi_in_theta():
    pos, face = bumpy_sphere(2)
    theta = np.array([0.3, 1.1, 2.0])
    a = albo_operators(pos, face, theta=theta)
    b = albo_operators(pos, face, theta=theta + np.pi)
    np.testing.assert_allclose(a.weight, b.weight, atol=1e-12)
    default = albo_operators(pos, face, num_angles=4)
    np.testing.assert_allclose(default.theta, [0, np.pi / 4, np.pi / 2, 3 * np.pi / 4])


def test_corner_order_does_not_matter():
    pos, face = bumpy_sphere(2)
    rolled = np.roll(face, 1, axis=1)  # same triangles, same orientation
    a = albo_operators(pos, face)
    b = albo_operators(pos, rolled)
    np.testing.assert_allclose(a.weight, b.weight, atol=1e-12)


def test_vertex_relabelling_permutes_operator():
    pos, face = bumpy_sphere(2)
    perm = np.random.default_rng(3).permutation(len(pos))  # new vertex i = old perm[i]
    inv = np.argsort(perm)
    a = dense_operators(*albo_operators(pos, face)[:2], len(pos))
    b = dense_operators(*albo_operators(pos[perm], inv[face])[:2], len(pos))
    np.testing.assert_allclose(b, a[:, perm][:, :, perm], atol=1e-12)


def torus_with_tube_directions():
    """An 80 x 40 torus and, per vertex, the analytic direction around the tube."""
    pos, face = primitives.torus(80, 40)
    u, v = np.meshgrid(np.arange(80) * 2 * np.pi / 80, np.arange(40) * 2 * np.pi / 40,
                       indexing="ij")
    u, v = u.ravel(), v.ravel()
    return pos, face, np.stack([-np.sin(v) * np.cos(u), -np.sin(v) * np.sin(u), np.cos(v)], 1)


def test_torus_directions():
    pos, face, around_tube = torus_with_tube_directions()
    robust = principal_directions(pos, face, 10, "robust")
    released = principal_directions(pos, face, 10, "released")
    err_robust = angle_deg(robust.u_max, around_tube)
    err_released = angle_deg(released.u_max, around_tube)
    assert err_robust.max() < 2.0
    assert err_released.max() > 10 * err_robust.max()  # the released rule is ill-posed here
    assert np.abs(np.einsum("nd,nd->n", robust.u_max, robust.u_min)).max() < 1e-9


def test_cylinder_directions():
    pos, face = primitives.cylinder(48, 60, radius=1.0, height=8.0)
    middle = np.abs(pos[:, 2]) < 2.0  # away from the boundary loops
    around = np.stack([-pos[:, 1], pos[:, 0], np.zeros(len(pos))], 1)
    dirs = principal_directions(pos, face, 10, "robust")
    assert angle_deg(dirs.u_max, around)[middle].max() < 2.0
    assert angle_deg(dirs.u_min, np.tile([0, 0, 1.0], (len(pos), 1)))[middle].max() < 2.0
    assert (dirs.k_max[middle] > 0).all() and np.abs(dirs.k_min[middle]).max() < 0.1 * dirs.k_max[middle].min()


def test_prolate_spheroid_directions():
    pos, face = primitives.ellipsoid((1.0, 1.0, 2.0), 40, 80)
    parallel = np.stack([-pos[:, 1], pos[:, 0], np.zeros(len(pos))], 1)
    away_from_poles = np.abs(pos[:, 2]) < 1.6
    dirs = principal_directions(pos, face, 10, "robust")
    err = angle_deg(dirs.u_max[away_from_poles], parallel[away_from_poles])
    assert err.max() < 3.0


def test_tangent_rule_is_invariant_where_the_3d_rules_are_not():
    """A coarse ellipsoid of revolution: near its poles the smoothed tensor's strong
    axis leans towards the normal; the 3-D rules then take u_min ~ n with full
    confidence and their operator follows round-off (scaling, rotation, vertex
    order); the tangent-plane rule is exact to round-off."""
    pos, face = primitives.ellipsoid(num_lat=16, num_lon=32)
    rot = random_rotation(np.random.default_rng(2))
    perm = np.random.default_rng(3).permutation(len(pos))
    inv = np.argsort(perm)

    def largest_change(directions):
        base = albo_operators(pos, face, directions=directions)
        dense = dense_operators(base.index, base.weight, len(pos))
        changes = []
        for moved, moved_face in ((pos * 1e-3, face), (pos @ rot.T, face)):
            other = albo_operators(moved, moved_face, directions=directions)
            changes.append(np.abs(dense_operators(other.index, other.weight, len(pos))
                                  - dense).max())
        other = albo_operators(pos[perm], inv[face], directions=directions)
        relabelled = dense_operators(other.index, other.weight, len(pos))
        changes.append(np.abs(relabelled - dense[:, perm][:, :, perm]).max())
        return max(changes)

    assert largest_change("tangent") < 1e-8  # measured 1e-9 (the poles: near-umbilic ramps)
    for directions in ("robust", "released"):
        assert largest_change(directions) > 0.05, directions
    tangent = principal_directions(pos, face, 10, "tangent")
    robust = principal_directions(pos, face, 10, "robust")
    from torch_acs.geometry.mesh import vertex_normals

    n = vertex_normals(pos, face, weighting="uniform")
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert np.abs(np.einsum("nd,nd->n", tangent.u_min, n)).max() < 1e-12  # in the plane
    assert np.abs(np.einsum("nd,nd->n", robust.u_min, n)).max() > 0.9  # nearly the normal


def test_tangent_rule_agrees_with_the_analytic_directions():
    """Torus (tube and ring directions) and prolate spheroid (parallels), as the
    robust rule, both directions in the tangent plane of the vertex normal."""
    pos, face, around_tube = torus_with_tube_directions()
    dirs = principal_directions(pos, face, 10, "tangent")
    assert angle_deg(dirs.u_max, around_tube).max() < 2.0
    from torch_acs.geometry.mesh import vertex_normals

    n = vertex_normals(pos, face, weighting="uniform")
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    for u in (dirs.u_max, dirs.u_min):
        assert np.abs(np.einsum("nd,nd->n", u, n)).max() < 1e-12
    robust = principal_directions(pos, face, 10, "robust")
    np.testing.assert_allclose(dirs.k_max, robust.k_max, rtol=1e-3, atol=1e-6)
    pos, face = primitives.ellipsoid((1.0, 1.0, 2.0), 40, 80)
    parallel = np.stack([-pos[:, 1], pos[:, 0], np.zeros(len(pos))], 1)
    away_from_poles = np.abs(pos[:, 2]) < 1.6
    dirs = principal_directions(pos, face, 10, "tangent")
    assert angle_deg(dirs.u_max[away_from_poles], parallel[away_from_poles]).max() < 3.0


def test_concave_regions_swap_directions():
    # Inner side of a torus is a saddle; on a cylinder seen from inside (flipped
    # faces) the only curvature is negative, so u_max must follow the axis.
    pos, face = primitives.cylinder(48, 60)
    inside = face[:, [0, 2, 1]]
    middle = np.abs(pos[:, 2]) < 2.0
    dirs = principal_directions(pos, inside, 10, "robust")
    axis = np.tile([0, 0, 1.0], (len(pos), 1))
    assert angle_deg(dirs.u_max, axis)[middle].max() < 2.0
    assert (dirs.k_min[middle] < 0).all()


def test_transform_contract_and_batching():
    pos, face = bumpy_sphere(1)
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T))
    out = ALBOTransform(num_angles=4)(data.clone())
    assert out.albo_index.dtype == torch.long and out.albo_weight.dtype == torch.float32
    assert out.albo_weight.shape == (out.albo_index.size(1), 4)
    n = len(pos)
    # directed edges + one self-loop each
    assert out.albo_index.size(1) == 3 * len(face) + n
    loops = out.albo_index[0] == out.albo_index[1]
    assert int(loops.sum()) == n
    # sorted by target
    assert (out.albo_index[1][1:] >= out.albo_index[1][:-1]).all()
    # contract: (L x)_i = sum_{e: index[1,e]=i} w[e] x[index[0,e]]
    op = albo_operators(data.pos.double().numpy(), face, num_angles=4)
    x = np.random.default_rng(0).normal(size=n)
    dense = dense_operators(op.index, op.weight, n)
    y = torch.zeros(n, dtype=torch.float64).index_add_(
        0, out.albo_index[1], out.albo_weight[:, 1].double() * torch.tensor(x)[out.albo_index[0]])
    np.testing.assert_allclose(y.numpy(), dense[1] @ x, rtol=1e-5, atol=1e-5)

    batch = Batch.from_data_list([out, out.clone()])
    assert batch.albo_index.shape == (2, 2 * out.albo_index.size(1))
    assert int(batch.albo_index[:, out.albo_index.size(1):].min()) == n
    assert batch.albo_weight.shape == (2 * out.albo_index.size(1), 4)


def test_transform_is_deterministic_and_leaves_mesh_alone():
    pos, face = bumpy_sphere(1)
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T))
    a = ALBOTransform()(data.clone())
    b = ALBOTransform()(data.clone())
    assert torch.equal(a.albo_weight, b.albo_weight) and torch.equal(a.albo_index, b.albo_index)
    assert torch.equal(a.pos, data.pos) and torch.equal(a.face, data.face)


def test_transform_repr_lists_hyperparameters():
    text = repr(ALBOTransform(alpha=3.0, num_angles=5, curvature_smoothing=2,
                              directions="released"))
    for part in ("alpha=3.0", "num_angles=5", "curvature_smoothing=2", "directions='released'"):
        assert part in text
    assert repr(ALBOTransform()) != repr(ALBOTransform(alpha=1.0))


@pytest.mark.parametrize("kwargs", [dict(alpha=-1.0), dict(alpha=float("nan")),
                                    dict(num_angles=0), dict(curvature_smoothing=-1),
                                    dict(directions="sideways")])
def test_transform_rejects_bad_hyperparameters(kwargs):
    with pytest.raises(ValueError):
        ALBOTransform(**kwargs)


def test_transform_cache(tmp_path):
    pos, face = bumpy_sphere(1)
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T))
    t = ALBOTransform(cache_dir=str(tmp_path))
    a = t(data.clone())
    assert len(list(tmp_path.glob("*.npz"))) == 1
    b = t(data.clone())
    assert torch.equal(a.albo_weight, b.albo_weight)
    ALBOTransform(alpha=2.0, cache_dir=str(tmp_path))(data.clone())
    assert len(list(tmp_path.glob("*.npz"))) == 2


@pytest.fixture
def cached_sphere(tmp_path):
    pos, face = bumpy_sphere(1)
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T))
    t = ALBOTransform(num_angles=4, cache_dir=str(tmp_path))
    first = t(data.clone())
    (path,) = tmp_path.glob("*.npz")
    return data, t, first, path


@pytest.mark.parametrize("damage", ["truncated", "not npz", "pickled", "wrong angles",
                                    "float index", "float32 weight", "index out of range",
                                    "nan weight"])
def test_a_damaged_operator_cache_file_is_recomputed(cached_sphere, damage):
    import warnings

    from torch_acs.geometry.validation import MeshWarning

    data, t, first, path = cached_sphere
    with np.load(path) as stored:  # the arrays as written: int64 / float64
        index, weight = stored["index"], stored["weight"]
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[:300])
    elif damage == "not npz":
        path.write_bytes(b"not an npz file")
    elif damage == "pickled":
        with open(path, "wb") as stream:
            np.savez(stream, index=np.array([index], dtype=object), weight=weight)
    else:
        index, weight = index.copy(), weight.copy()
        if damage == "wrong angles":
            weight = weight[:, :3]
        elif damage == "float index":
            index = index.astype(np.float64)
        elif damage == "float32 weight":
            weight = weight.astype(np.float32)
        elif damage == "index out of range":
            index[1, -1] = data.num_nodes
        else:
            weight[5, 2] = np.nan
        with open(path, "wb") as stream:
            np.savez(stream, index=index, weight=weight)
    with pytest.warns(MeshWarning, match="cache file .* computing the ALBO operators again") \
            as caught:
        again = t(data.clone())
    assert caught[0].filename == __file__  # the warning points at the user's line
    assert torch.equal(again.albo_index, first.albo_index)
    assert torch.equal(again.albo_weight, first.albo_weight)
    with warnings.catch_warnings():  # the file was replaced by a good one
        warnings.simplefilter("error")
        third = t(data.clone())
    assert torch.equal(third.albo_weight, first.albo_weight)


def test_an_unwritable_operator_cache_folder_warns_and_computes(tmp_path):
    from torch_acs.geometry.validation import MeshWarning

    pos, face = bumpy_sphere(1)
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T))
    blocker = tmp_path / "a file"
    blocker.write_text("in the way")
    with pytest.warns(MeshWarning, match="could not write the cache file .* ALBO operators"):
        got = ALBOTransform(num_angles=4, cache_dir=str(blocker / "albo"))(data.clone())
    want = ALBOTransform(num_angles=4)(data.clone())
    assert torch.equal(got.albo_index, want.albo_index)
    assert torch.equal(got.albo_weight, want.albo_weight)


def test_faust_reference_figures(faust0):
    pos, face = faust0
    op = albo_operators(pos, face, alpha=10.0, num_angles=8, curvature_smoothing=10)
    np.testing.assert_allclose(op.lambda_max, FAUST_LAMBDA, atol=0.02)
    assert op.index.shape == (2, 48218)
    loops = op.index[0] == op.index[1]
    np.testing.assert_allclose(op.weight[loops], np.broadcast_to(2 / op.lambda_max - 1,
                                                                 (6890, 8)), atol=1e-12)
    iso = albo_operators(pos, face, alpha=0.0)
    np.testing.assert_allclose(iso.lambda_max, 2.55, atol=0.02)
    assert np.ptp(iso.lambda_max) < 1e-9
    # more than 2: the bound 2 would not do
    assert (op.lambda_max > 2.2).all()


def test_faust_rotation_invariance(faust0):
    pos, face = faust0
    rot = random_rotation(np.random.default_rng(5))
    for directions in ("robust", "released", "tangent"):
        a = albo_operators(pos, face, directions=directions)
        b = albo_operators(pos @ rot.T + 0.3, face, directions=directions)
        rel = np.abs(a.weight - b.weight).sum() / np.abs(a.weight).sum()
        assert rel < 1e-10, (directions, rel)
