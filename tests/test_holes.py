"""Boundary loops and hole filling (torch_acs.geometry.holes), on closed surfaces
with holes cut out."""
import numpy as np
import pytest

from torch_acs.geometry import primitives
from torch_acs.geometry.holes import (boundary_loops, ear_triangulation, fill_holes,
                                     loop_length, unpinched, vertex_fans)
from torch_acs.geometry.mesh import face_areas, face_normals, mesh_edges, vertex_normals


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


@pytest.mark.parametrize("method", ["fan", "ears"])
def test_holes_are_found_filled_and_wound_like_their_surroundings(ring, method):
    pos, face = ring
    holed = cut(face, [0, 205, 512])
    loops = boundary_loops(holed, len(pos))
    assert len(loops) == 3
    for loop in loops:  # each loop runs along its faces' boundary half-edges
        edges = set(map(tuple, half_edges(holed)))
        assert all((a, b) in edges for a, b in zip(loop, np.roll(loop, -1)))
        assert all((b, a) not in edges for a, b in zip(loop, np.roll(loop, -1)))
    out = fill_holes(pos, holed, max_length=10.0, method=method)
    assert len(out.loops) == 3 and out.skipped == 0
    assert len(out.pos) == len(pos) + (3 if method == "fan" else 0)
    np.testing.assert_array_equal(out.face[:len(holed)], holed)
    assert_closed_and_coherent(out.face, len(out.pos))
    # the torus again: V - E + F = 0 (V: the vertices still in a face)
    _, _, count = mesh_edges(out.face, len(out.pos))
    assert len(np.unique(out.face)) - len(count) + len(out.face) == 0
    # caps face outward like the torus: normal . (centre - nearest core-circle point) > 0
    caps = out.face[len(holed):]
    centre = out.pos[caps].mean(axis=1)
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
    assert np.isclose(loop_length(pos, out.left_open[0]), lengths[1])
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


def grid(n):
    """An ``n`` x ``n`` planar vertex grid (spacing 1, z = 0), two triangles per
    cell wound counter-clockwise seen from +z; face ``2 * (i * (n - 1) + j)`` and
    the next are cell ``(i, j)``'s."""
    ij = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 2)
    pos = np.concatenate([ij, np.zeros((len(ij), 1))], 1).astype(float)
    face = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
            face += [[a, b, c], [a, c, d]]
    return pos, np.array(face)


def without_cells(n, face, cells):
    drop = [2 * (i * (n - 1) + j) + k for i, j in cells for k in (0, 1)]
    return np.delete(face, drop, axis=0)


def inner_loop(face, num_nodes, n):
    """The boundary loop that is not the grid's outer rim."""
    loops = [lp for lp in boundary_loops(face, num_nodes) if len(lp) != 4 * (n - 1)]
    assert len(loops) == 1
    return loops[0]


@pytest.mark.parametrize("cells", [
    [(1, j) for j in range(1, 11)],                         # a slit 1 x 10 cells
    [(i, 2) for i in range(2, 9)] + [(8, j) for j in range(3, 9)],  # an L, not convex
    [(i, j) for i in range(3, 7) for j in range(3, 7) if (i - 4.5) ** 2 + (j - 4.5) ** 2 < 5],
])
def test_ears_tile_a_planar_hole_exactly(cells):
    """On a plane the ear triangulation must tile the hole: facing +z like the
    grid, no new vertex, total area = the hole's (an overlap or a reflex ear
    would show as a triangle facing -z or as extra area)."""
    n = 13
    pos, face = grid(n)
    holed = without_cells(n, face, cells)
    loop = inner_loop(holed, len(pos), n)
    caps = ear_triangulation(pos, loop, vertex_normals(pos, holed)[loop])
    assert caps.shape == (len(loop) - 2, 3)
    assert set(caps.ravel()) == set(loop.tolist())
    assert (face_normals(pos, caps)[:, 2] > 0).all()
    assert face_areas(pos, caps).sum() == pytest.approx(len(cells), rel=1e-12)
    out = fill_holes(pos, holed, max_length=loop_length(pos, loop) + 0.5, method="ears")
    (rim,) = boundary_loops(out.face, len(out.pos))  # the hole is closed, the rim is not
    assert len(rim) == 4 * (n - 1)


def test_ears_zip_a_slit_across_its_width_where_a_fan_spans_its_length():
    n = 13
    pos, face = grid(n)
    holed = without_cells(n, face, [(1, j) for j in range(1, 11)])
    ears = fill_holes(pos, holed, 30.0, method="ears")
    fan = fill_holes(pos, holed, 30.0, method="fan")

    def longest_new_edge(out):
        caps = out.face[len(holed):]
        p = out.pos[caps]
        return np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2).max()

    assert longest_new_edge(ears) <= np.sqrt(2) + 1e-12  # within one cell
    assert longest_new_edge(fan) > 4.0                   # centre to the slit's ends


def test_holes_touching_at_a_vertex_are_unpinched_then_fillable():
    """Two holes sharing one grid vertex: it has two fans of faces, and
    boundary_loops cannot say how the boundary goes on there.  unpinched drops
    the smaller fan, after which the holes are one loop that fills to a
    surface with only the grid's rim as boundary."""
    n = 8
    pos, face = grid(n)
    holed = without_cells(n, face, [(2, 2), (3, 3), (3, 4)])  # (2,2) meets (3,3) at a corner
    pinch = 3 * n + 3
    fans = vertex_fans(holed, len(pos))
    assert len(np.unique(fans[holed == pinch])) == 2
    assert all(len(np.unique(fans[holed == v])) == 1 for v in range(len(pos)) if v != pinch)
    assert len(boundary_loops(holed, len(pos))) == 1  # only the rim: the holes are skipped
    keep = unpinched(pos, holed)
    dropped = holed[~keep]
    assert len(dropped) >= 1 and (dropped == pinch).any(axis=1).all()
    # one fan keeps its faces (the larger; here the two have equal area)
    area = face_areas(pos, holed)
    at = (holed == pinch).any(axis=1)
    assert (at & keep).any() and area[at & keep].sum() >= area[at & ~keep].sum()
    rest = holed[keep]
    assert len(boundary_loops(rest, len(pos))) == 2
    out = fill_holes(pos, rest, max_length=20.0, method="ears")
    (rim,) = boundary_loops(out.face, len(out.pos))
    assert len(rim) == 4 * (n - 1)
    assert (face_normals(out.pos, out.face)[:, 2] > 0).all()
    assert face_areas(out.pos, out.face).sum() == pytest.approx((n - 1) ** 2)


def test_a_manifold_mesh_is_not_unpinched(ring):
    pos, face = ring
    holed = cut(face, [0, 205, 512])
    assert unpinched(pos, holed).all()
    assert unpinched(pos, face).all()


def test_unpinched_keeps_the_larger_fan():
    # vertex 0: an open fan of three triangles and, touching it only at 0, one triangle
    angle = np.radians([0, 40, 80, 120, 200, 240])
    pos = np.vstack([[0.0, 0.0, 0.0], np.stack([np.cos(angle), np.sin(angle), 0 * angle], 1)])
    face = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 5, 6]])
    np.testing.assert_array_equal(unpinched(pos, face), [True, True, True, False])
    np.testing.assert_array_equal(unpinched(pos, face[[3, 0, 1, 2]]), [False, True, True, True])


def test_ears_tile_random_simple_polygons():
    """Star-shaped polygons with random radii (many reflex corners; simple since
    no angular gap reaches pi): every ear triangulation must tile them, all
    triangles facing +z, their areas summing to the polygon's."""
    rng = np.random.default_rng(0)
    tried = 0
    while tried < 300:
        k = int(rng.integers(5, 40))
        angle = np.sort(rng.uniform(0, 2 * np.pi, k))
        if np.diff(np.r_[angle, angle[0] + 2 * np.pi]).max() >= np.pi:
            continue
        tried += 1
        radius = rng.uniform(0.2, 1.0, k)
        xy = np.stack([radius * np.cos(angle), radius * np.sin(angle)], 1)
        area = 0.5 * abs(np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1]))
        pos = np.concatenate([xy[::-1], np.zeros((k, 1))], 1)  # a hole's loop runs clockwise
        caps = ear_triangulation(pos, np.arange(k), np.tile([0.0, 0.0, 1.0], (k, 1)))
        assert caps.shape == (k - 2, 3)
        assert (face_normals(pos, caps)[:, 2] > 0).all(), (k, caps)
        assert face_areas(pos, caps).sum() == pytest.approx(area, rel=1e-9)


def test_an_ear_with_a_vertex_inside_is_not_cut():
    # the corner (3, 4, 0) of this polygon is convex, but its triangle holds vertices 1 and 2
    xy = np.array([[0.902, 0.241], [0.292, 0.129], [0.246, 0.124], [0.394, 0.893],
                   [-0.694, -0.239]])
    pos = np.concatenate([xy[::-1], np.zeros((5, 1))], 1)
    caps = ear_triangulation(pos, np.arange(5), np.tile([0.0, 0.0, 1.0], (5, 1)))
    assert (face_normals(pos, caps)[:, 2] > 0).all()


@pytest.mark.parametrize("face", [
    [[0, 1, 2], [1, 0, 3], [1, 0, 4]],  # a fin: edge 0-1 in three faces
    [[0, 1, 2], [0, 1, 3]],             # two faces wound against each other
])
def test_unpinched_stops_where_a_boundary_vertex_has_one_fan(face):
    """Boundary vertices with two outgoing boundary half-edges but one fan (a
    non-manifold edge, or inconsistent winding) cannot be unpinched: nothing is
    dropped, and it returns."""
    pos = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]], float)
    assert unpinched(pos, np.array(face)).all()
