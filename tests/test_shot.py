"""SHOT descriptors: a loop-by-loop reference, invariances, a closed-form plane, fallbacks,
and the PyG transform."""
import math

import numpy as np
import pytest
import torch
from torch_geometric.data import Data

from torch_acs.geometry import primitives, vertex_normals
from torch_acs.geometry.shot import (SHOT_DIM, VOTE_TOL, mesh_shot, shot_descriptors,
                                     shot_lrf)
from torch_acs.transforms.shot import SHOTTransform


def noisy_torus(seed=0):
    pos, face = primitives.torus(num_major=24, num_minor=12)
    rng = np.random.default_rng(seed)
    return pos + 0.02 * rng.normal(size=pos.shape), face


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


# ---------------------------------------------------------------- reference
def _orient(axis, vectors, tie, tol):
    """Majority vote on the sign of ``axis``; ``tie()`` decides a tie (>= 0: keep)."""
    pos_votes = sum(1 for v in vectors if np.dot(v, axis) > tol)
    neg_votes = sum(1 for v in vectors if np.dot(v, axis) < -tol)
    if pos_votes != neg_votes:
        return axis if pos_votes > neg_votes else -axis
    return axis if tie(axis) >= 0 else -axis


def _hat_weights(u, size):
    """[(bin, weight)] of the clamped linear interpolation, bin k's centre at u = k."""
    u = min(max(u, 0.0), size - 1.0)
    lo = min(math.floor(u), size - 2)
    return [(lo, 1.0 - (u - lo)), (lo + 1, u - lo)]


def reference_shot(pos, normals, radius, min_neighbors=5):
    """One point, one neighbour, one bin at a time."""
    n = len(pos)
    tol = VOTE_TOL * radius
    out = np.zeros((n, SHOT_DIM))
    for p in range(n):
        nbrs = [q for q in range(n)
                if q != p and math.dist(pos[q], pos[p]) <= radius]
        if len(nbrs) < min_neighbors:
            continue
        vectors = [pos[q] - pos[p] for q in nbrs]
        cov = np.zeros((3, 3))
        wsum = 0.0
        for v in vectors:
            w = radius - math.sqrt(float(np.dot(v, v)))
            cov += w * np.outer(v, v)
            wsum += w
        cov /= wsum
        if np.trace(cov) <= 0:
            continue
        _, vec = np.linalg.eigh(cov)

        def x_tie(axis):
            total = sum(float(np.dot(v, axis)) for v in vectors)
            return 0.0 if abs(total) <= tol else total

        x = _orient(vec[:, 2], vectors, x_tie, tol)
        z = _orient(vec[:, 0], vectors, lambda axis: float(np.dot(normals[p], axis)), tol)
        y = np.cross(z, x)
        hist = np.zeros((8, 2, 2, 11))
        for q, v in zip(nbrs, vectors):
            lx, ly, lz = float(np.dot(v, x)), float(np.dot(v, y)), float(np.dot(v, z))
            dist = math.sqrt(float(np.dot(v, v)))
            azimuth = math.atan2(ly, lx) % (2 * math.pi)
            u = azimuth / (2 * math.pi / 8) - 0.5
            lo = math.floor(u)
            sectors = [(lo % 8, 1.0 - (u - lo)), ((lo + 1) % 8, u - lo)]
            elevation = math.atan2(lz, math.hypot(lx, ly))
            halves = _hat_weights(elevation / (math.pi / 2) + 0.5, 2)
            shells = _hat_weights(dist / (radius / 2) - 0.5, 2)
            cos = min(max(float(np.dot(normals[q], z)), -1.0), 1.0)
            bins = _hat_weights((cos + 1) / 2 * 11 - 0.5, 11)
            for a, wa in sectors:
                for e, we in halves:
                    for s, ws in shells:
                        for b, wb in bins:
                            hist[a, e, s, b] += wa * we * ws * wb
        desc = hist.ravel()
        out[p] = desc / np.linalg.norm(desc)
    return out


# ---------------------------------------------------------------- tests
def test_matches_loop_reference():
    pos, face = noisy_torus()
    normals = vertex_normals(pos, face)
    radius = 0.6
    got = shot_descriptors(pos, normals, radius)
    ref = reference_shot(pos, normals, radius)
    assert np.abs(ref).sum(1).min() > 0  # every point has a descriptor here
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10)
    # and a radius where some points fall back (few neighbours)
    got = shot_descriptors(pos, normals, 0.3, min_neighbors=4)
    ref = reference_shot(pos, normals, 0.3, min_neighbors=4)
    assert 0 < (np.abs(ref).sum(1) == 0).sum() < len(pos)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10)


def test_unit_norm_and_finite():
    pos, face = noisy_torus(1)
    desc = mesh_shot(pos, face, radius=0.12)  # relative: 0.12 * sqrt(area) ~ 0.48
    assert desc.shape == (len(pos), SHOT_DIM) and np.isfinite(desc).all()
    np.testing.assert_allclose(np.linalg.norm(desc, axis=1), 1.0, atol=1e-12)
    assert (desc >= 0).all()


def test_rigid_motion_and_relabelling_invariance():
    pos, face = noisy_torus(2)
    rng = np.random.default_rng(3)
    desc = mesh_shot(pos, face, radius=0.12)
    rot = random_rotation(rng)
    moved = mesh_shot(pos @ rot.T + rng.normal(size=3) * 5, face, radius=0.12)
    np.testing.assert_allclose(moved, desc, rtol=0, atol=1e-9)
    perm = rng.permutation(len(pos))
    inv = np.argsort(perm)  # new vertex k is old vertex perm[k]; faces keep their order
    relabelled = mesh_shot(pos[perm], inv[face], radius=0.12)
    np.testing.assert_allclose(relabelled, desc[perm], rtol=0, atol=1e-9)


def test_flat_plane_closed_form():
    rng = np.random.default_rng(4)
    xy = rng.uniform(-1, 1, size=(600, 2))
    pos = np.column_stack([xy, np.zeros(len(xy))])
    normals = np.tile([0.0, 0.0, 1.0], (len(pos), 1))
    radius = 0.35
    desc, (lrf, count, valid) = shot_descriptors(pos, normals, radius, return_lrf=True)
    interior = np.flatnonzero(np.abs(xy).max(1) < 1 - radius)
    assert len(interior) > 100 and valid[interior].all()
    # z is the normal: every neighbour normal has cos = 1, all mass in bin 10
    np.testing.assert_allclose(lrf[interior, 2], np.tile([0, 0, 1.0], (len(interior), 1)),
                               atol=1e-12)
    h = desc.reshape(-1, 8, 2, 2, 11)[interior]
    assert np.abs(h[..., :10]).max() < 1e-12 and h[..., 10].sum(axis=(1, 2, 3)).min() > 0
    # the same with the normals flipped: z follows them (the vote on z ties)
    flipped, (lrf_f, _, _) = shot_descriptors(pos, -normals, radius, return_lrf=True)
    np.testing.assert_allclose(lrf_f[interior, 2], -lrf[interior, 2], atol=1e-12)
    assert np.abs(flipped.reshape(-1, 8, 2, 2, 11)[interior][..., :10]).max() < 1e-12
    # every neighbour lies at elevation 0: equal halves
    np.testing.assert_allclose(h[:, :, 0], h[:, :, 1], atol=1e-12)
    # shell masses from the distances alone: inner weight 1 - clip(2 d / R - 1/2, 0, 1)
    for p, hp in zip(interior, h):
        d = np.linalg.norm(pos - pos[p], axis=1)
        d = d[(d > 0) & (d <= radius)]
        outer = np.clip(2 * d / radius - 0.5, 0, 1)
        shell = hp[..., 10].sum(axis=(0, 1))
        np.testing.assert_allclose(shell[0] / shell[1], (1 - outer).sum() / outer.sum(),
                                   rtol=1e-10)


def test_sphere_frame_points_inward():
    pos, face = primitives.icosphere(3)
    normals = pos.copy()  # exact unit normals
    lrf, count, valid = shot_lrf(pos, 0.4, normals)
    assert valid.all()
    # a cap curves away from the tangent plane: every neighbour lies below it, so the
    # majority turns z inward (up to the sampling's asymmetry), and neighbour normals then
    # have cos(n_q, z) < 0
    np.testing.assert_allclose(np.einsum("nd,nd->n", lrf[:, 2], normals), -1.0, atol=2e-3)
    desc = shot_descriptors(pos, normals, 0.4).reshape(-1, 32, 11).sum(1)
    # the farthest neighbour: n_q . n_p = 1 - d^2 / 2 = 0.92, below the centre of bin 1
    # (-1 + 3 / 11): only bins 0, 1 (and a little of 2, as z is not exactly -n_p) get mass
    assert 1 - 0.4 ** 2 / 2 > 1 - 3 / 11
    assert np.abs(desc[:, 3:]).max() < 1e-12 and desc[:, :2].sum(1).min() > 0


def test_degenerate_inputs_fall_back_to_zero():
    pos, face = noisy_torus()
    normals = vertex_normals(pos, face)
    # tiny radius: nobody has neighbours
    desc = shot_descriptors(pos, normals, 1e-6)
    assert np.isfinite(desc).all() and not desc.any()
    # isolated points, coincident copies, a collinear run
    far = np.array([[50.0, 0, 0], [0, 60.0, 0]])
    copies = np.tile([[0, 0, 40.0]], (8, 1))
    line = np.column_stack([np.linspace(0, 0.5, 9), np.zeros(9), np.full(9, -40.0)])
    allpos = np.concatenate([pos, far, copies, line])
    alln = np.concatenate([normals, np.zeros((len(far) + len(copies) + len(line), 3))])
    desc, (lrf, count, valid) = shot_descriptors(allpos, alln, 0.3, return_lrf=True)
    assert np.isfinite(desc).all() and np.isfinite(lrf).all()
    k = len(pos)
    assert not desc[k:k + 10].any() and not valid[k:k + 10].any()  # isolated, coincident
    assert (count[k:k + 2] == 0).all() and (count[k + 2:k + 10] == 7).all()
    # the line (spacing R / 4.8): its two ends have 4 < 5 neighbours and fall back, the
    # others have a (non-unique, but finite) frame
    assert count[k + 10] == count[k + 18] == 4 and not desc[[k + 10, k + 18]].any()
    np.testing.assert_allclose(np.linalg.norm(desc[k + 11:k + 18], axis=1), 1.0)
    with pytest.raises(ValueError):
        shot_descriptors(pos, normals, 0.0)
    empty = shot_descriptors(np.zeros((0, 3)), np.zeros((0, 3)), 1.0)
    assert empty.shape == (0, SHOT_DIM)


def test_transform_shape_dtype_repr_and_radius():
    pos, face = noisy_torus()
    data = Data(pos=torch.tensor(pos, dtype=torch.float32), face=torch.tensor(face.T.copy()))
    t = SHOTTransform(radius=0.1)
    assert repr(t) == "SHOTTransform(radius=0.1, relative=True, min_neighbors=5, cat=False)"
    out = t(data.clone())
    assert out.x.shape == (len(pos), 352) and out.x.dtype == torch.float32
    # relative radius: 0.1 * sqrt(area); the same as that absolute radius
    area_radius = t.support_radius(pos.astype(np.float32).astype(np.float64), face)
    absolute = SHOTTransform(radius=area_radius, relative=False)
    assert "relative=False" in repr(absolute)
    torch.testing.assert_close(absolute(data.clone()).x, out.x, rtol=0, atol=1e-6)
    # scale invariance of the relative radius
    big = SHOTTransform(radius=0.1)(Data(pos=data.pos * 3, face=data.face)).x
    torch.testing.assert_close(big, out.x, rtol=0, atol=1e-5)
    # cat appends
    data.x = torch.ones(len(pos), 2)
    cat = SHOTTransform(radius=0.1, cat=True)(data.clone())
    assert cat.x.shape == (len(pos), 354) and torch.equal(cat.x[:, :2], torch.ones(len(pos), 2))
    with pytest.raises(ValueError):
        SHOTTransform(radius=-1)
    with pytest.raises(ValueError):
        t(Data(pos=data.pos))
