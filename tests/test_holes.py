"""Boundary loops and hole filling (torch_acs.geometry.holes), on closed surfaces
with holes cut out."""
import numpy as np
import pytest

from torch_acs.geometry import primitives
from torch_acs.geometry.holes import boundary_loops, fill_holes, loop_length
from torch_acs.geometry.mesh import face_normals, mesh_edges


def cut(face, centres, rings=1):
    """``face`` without the faces that touch a vertex within ``rings`` edges of a centre
    (on the regular torus grid each hole is bounded by one simple loop)."""
    near = np.zeros(face.max() + 1, dtype=bool)
    near[list(centres)] = True
    for _ in range(rings):
        near[face[near[face].any(axis=1)].ravel()] = True
    return face[~near[face].any(axis=1)]


def half_edges(face):
    return np.concatenate([face[:, [0, 1]], face[:, [1, 2]], face[:, [2, 0]]])


def assert_closed_and_coherent(face, num_nodes):
    # every edge in exactly two faces, once in each direction
    _, _, count = mesh_edges(face, num_nodes)
    assert (count == 2).all()
    h = half_edges(face)
    assert len(np.unique(h, axis=0)) == len(h)
    assert set(map(tuple, h)) == set(map(tuple, h[:, ::-1]))


@pytest.fixture
def ring():
    return primitives.torus(40, 20, 1.0, 0.4)


def test_closed_surfaces_have_no_boundary(ring):
    pos, face = ring
    assert boundary_loops(face, len(pos)) == []
    out = fill_holes(pos, face, 1.0)
    assert out.face is face or np.array_equal(out.face, face)
    assert len(out.pos) == len(pos) and out.loops == [] and out.skipped == 0


def test_holes_are_found_filled_and_wound_like_their_surroundings(ring):
    pos, face = ring
    holed = cut(face, [0, 205, 512])
    loops = boundary_loops(holed, len(pos))
    assert len(loops) == 3
    for loop in loops:  # each loop runs along its faces' boundary half-edges
        edges = set(map(tuple, half_edges(holed)))
        assert all((a, b) in edges for a, b in zip(loop, np.roll(loop, -1)))
        assert all((b, a) not in edges for a, b in zip(loop, np.roll(loop, -1)))
    out = fill_holes(pos, holed, max_length=10.0)
    assert len(out.loops) == 3 and out.skipped == 0
    assert len(out.pos) == len(pos) + 3
    np.testing.assert_array_equal(out.face[:len(holed)], holed)
    assert_closed_and_coherent(out.face, len(out.pos))
    # the torus again: V - E + F = 0 (V: the vertices still in a face)
    _, _, count = mesh_edges(out.face, len(out.pos))
    assert len(np.unique(out.face)) - len(count) + len(out.face) == 0
    # caps face outward like the torus: normal . (centre - nearest core-circle point) > 0
    caps = out.face[len(holed):]
    centre = out.pos[caps[:, 2]]
    core = centre.copy()
    core[:, 2] = 0.0
    core[:, :2] *= 1.0 / np.linalg.norm(core[:, :2], axis=1, keepdims=True)
    n = face_normals(out.pos, caps)
    assert (np.einsum("ij,ij->i", n, centre - core) > 0).mean() > 0.9


def test_long_loops_stay_open(ring):
    pos, face = ring
    holed = cut(cut(face, [0], rings=2), [205])  # a large hole and a small one
    lengths = sorted(loop_length(pos, loop) for loop in boundary_loops(holed, len(pos)))
    out = fill_holes(pos, holed, max_length=0.5 * (lengths[0] + lengths[1]))
    assert len(out.loops) == 1 and out.skipped == 1
    assert np.isclose(loop_length(pos, out.loops[0]), lengths[0])
    assert len(boundary_loops(out.face, len(out.pos))) == 1


def test_a_disc_boundary_runs_counter_clockwise():
    # a fan disc wound counter-clockwise seen from +z
    k = 12
    angle = 2 * np.pi * np.arange(k) / k
    pos = np.vstack([[0.0, 0.0, 0.0], np.stack([np.cos(angle), np.sin(angle), 0 * angle], 1)])
    face = np.stack([np.zeros(k, int), 1 + np.arange(k), 1 + (np.arange(k) + 1) % k], 1)
    (loop,) = boundary_loops(face, len(pos))
    turn = np.unwrap(np.arctan2(pos[loop, 1], pos[loop, 0]))
    assert np.all(np.diff(turn) > 0)
    out = fill_holes(pos, face, max_length=100.0)
    assert_closed_and_coherent(out.face, len(out.pos))
    assert (face_normals(out.pos, out.face[len(face):])[:, 2] < 0).all()  # the cap's back


def test_holes_touching_at_a_vertex_are_left_alone():
    # two triangles removed from a grid, sharing one corner: that vertex has two outgoing
    # boundary half-edges and where a loop continues there is ambiguous
    n = 6
    ij = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 2)
    pos = np.concatenate([ij, np.zeros((len(ij), 1))], 1).astype(float)
    v = lambda i, j: i * n + j
    face = []
    for i in range(n - 1):
        for j in range(n - 1):
            face += [[v(i, j), v(i + 1, j), v(i + 1, j + 1)], [v(i, j), v(i + 1, j + 1), v(i, j + 1)]]
    face = np.array(face)
    drop = [2 * (1 * (n - 1) + 1), 2 * (2 * (n - 1) + 2) + 0]  # cells (1, 1) and (2, 2)
    holed = np.delete(face, drop, axis=0)
    loops = boundary_loops(holed, len(pos))
    assert len(loops) == 1  # the outer rim only
    assert len(loops[0]) == 4 * (n - 1)
