"""canonical_mesh: one representative per surface, whatever the vertex order, the
winding sense or the seams of the file."""
import numpy as np
import pytest

from torch_acs.geometry.canonical import canonical_mesh, signed_volume
from torch_acs.geometry.primitives import torus

NUM_MAJOR, NUM_MINOR = 30, 16


@pytest.fixture(scope='module')
def ring():
    pos, face = torus(NUM_MAJOR, NUM_MINOR)
    return pos, face, canonical_mesh(pos, face)


def _same(a, b):
    np.testing.assert_array_equal(a.pos, b.pos)
    np.testing.assert_array_equal(a.face, b.face)


def test_output_is_the_input_surface(ring):
    pos, face, canon = ring
    np.testing.assert_array_equal(canon.pos[canon.index], pos)
    assert canon.welded == 0 and not canon.reversed and len(canon.isolated) == 0
    # the same triangles, as oriented sets of input vertices
    key = {tuple(np.roll(f, -int(np.argmin(f)))) for f in canon.index[face]}
    assert key == {tuple(f) for f in canon.face}


def test_vertex_face_and_corner_order_do_not_matter(ring):
    pos, face, canon = ring
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(pos))
    inverse = np.argsort(perm)
    shuffled = inverse[face][rng.permutation(len(face))]
    shuffled = np.stack([np.roll(f, int(r)) for f, r in zip(shuffled, rng.integers(0, 3,
                                                                                   len(face)))])
    other = canonical_mesh(pos[perm], shuffled)
    _same(other, canon)
    np.testing.assert_array_equal(other.index, canon.index[perm])


def test_inward_winding_is_turned_outward(ring):
    pos, face, canon = ring
    inward = canonical_mesh(pos, face[:, [0, 2, 1]])
    assert inward.reversed
    _same(inward, canon)
    # a few faces wound against their neighbours are repaired as well
    mixed = face.copy()
    mixed[::7] = mixed[::7, ::-1]
    _same(canonical_mesh(pos, mixed), canon)


def test_signed_volume_of_closed_forms():
    # unit cube, 12 outward triangles; the value is measured from the centroid
    pos = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    face = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    assert signed_volume(pos, face) == pytest.approx(1.0, abs=1e-12)
    assert signed_volume(pos + 5.0, face) == pytest.approx(1.0, abs=1e-12)
    assert signed_volume(pos, face[:, ::-1]) == pytest.approx(-1.0, abs=1e-12)
    # torus: 2 pi^2 R r^2, approached by the inscribed polyhedron from below
    tpos, tface = torus(200, 100, 1.0, 0.4)
    exact = 2 * np.pi ** 2 * 1.0 * 0.4 ** 2
    assert 0.995 * exact < signed_volume(tpos, tface) < exact


def _split_seam(pos, face):
    """The torus cut open along its vertex ring j = 0 (a texture seam): the faces on
    the j = NUM_MINOR - 1 side use copies of those vertices."""
    j = np.arange(len(pos)) % NUM_MINOR
    seam = np.flatnonzero(j == 0)
    copy = np.full(len(pos), -1)
    copy[seam] = len(pos) + np.arange(len(seam))
    side = (j[face] == NUM_MINOR - 1).any(axis=1)
    split = face.copy()
    rows = split[side]
    split[side] = np.where(copy[rows] >= 0, copy[rows], rows)
    return np.concatenate([pos, pos[seam]]), split, len(seam)


def test_seam_copies_are_welded(ring):
    pos, face, canon = ring
    split_pos, split_face, n_seam = _split_seam(pos, face)
    welded = canonical_mesh(split_pos, split_face)
    assert welded.welded == n_seam
    _same(welded, canon)
    np.testing.assert_array_equal(welded.index[len(pos):], welded.index[np.flatnonzero(
        np.arange(len(pos)) % NUM_MINOR == 0)])


def test_touching_parts_stay_apart(ring):
    pos, face, _ = ring
    # a second torus touching the first at one vertex: the shared position is inside
    # both surfaces, so welding it would join them at a point
    shift = pos[0] - pos[NUM_MINOR * (NUM_MAJOR // 2)]
    both_pos = np.concatenate([pos, pos + shift])
    both_pos[len(pos) + NUM_MINOR * (NUM_MAJOR // 2)] = pos[0]  # bitwise equal
    both_face = np.concatenate([face, face + len(pos)])
    out = canonical_mesh(both_pos, both_face)
    assert out.welded == 0 and len(out.pos) == len(both_pos)
    np.testing.assert_array_equal(out.pos[out.index], both_pos)
    _check_permutations(both_pos, both_face, out)


def _check_permutations(pos, face, canon, times=6, **options):
    rng = np.random.default_rng(1)
    for _ in range(times):
        perm = rng.permutation(len(pos))
        other = canonical_mesh(pos[perm], np.argsort(perm)[face][rng.permutation(len(face))],
                               **options)
        _same(other, canon)
        np.testing.assert_array_equal(other.index, canon.index[perm])


def test_no_welding_where_it_would_make_edges_non_manifold():
    # three triangles on one edge (a, b), each with its own copies of a and b: welding
    # them would put three faces on one edge, so all copies stay apart
    a, b = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]
    tips = [[0.5, 1.0, 0.0], [0.5, -0.5, 0.8], [0.5, -0.5, -0.8]]
    pos = np.array([v for tip in tips for v in (a, b, tip)])
    face = np.arange(9).reshape(3, 3)
    out = canonical_mesh(pos, face)
    assert out.welded == 0 and len(out.pos) == 9 and len(out.face) == 3
    _check_permutations(pos, face, out)
    # two of them alone: the copies of a and b are welded into one edge of two faces
    two = canonical_mesh(pos[:6], face[:2])
    assert two.welded == 2 and len(two.pos) == 4


def test_copies_with_equal_extreme_neighbours_are_ordered_by_their_neighbourhood():
    # two closed tetrahedra glued along a face, each with its own copies of that face's
    # vertices (copies inside both parts: they stay apart). The copies of u and of w have
    # the same lowest and highest neighbours; only their whole neighbourhoods (apex A or
    # B) tell them apart, and the output must not depend on the input order.
    u, v, w = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]
    apex_a, apex_b = [0.2, 0.2, 1.0], [0.2, 0.2, -1.0]
    pos = np.array([u, v, w, apex_a, u, v, w, apex_b])
    tet = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]])
    face = np.concatenate([tet, tet[:, [0, 2, 1]] + 4])
    out = canonical_mesh(pos, face)
    assert out.welded == 0 and len(out.pos) == 8 and out.reversed == 0
    _check_permutations(pos, face, out, times=20)
    # one surface given twice (a symmetry that keeps every position): either copy may
    # come first, the output is the same
    twice = np.concatenate([tet, tet + 4])
    pos2 = np.array([u, v, w, apex_a] * 2)
    ref = canonical_mesh(pos2, twice)
    rng = np.random.default_rng(2)
    for _ in range(10):
        perm = rng.permutation(8)
        other = canonical_mesh(pos2[perm], np.argsort(perm)[twice][rng.permutation(8)])
        _same(other, ref)
        np.testing.assert_array_equal(other.pos[other.index], pos2[perm])


def test_vertices_in_no_face_do_not_use_up_the_tie_breaks():
    # a surface given twice needs one tie broken; pairs of coincident vertices in no
    # face (more than MAX_INDIVIDUALISED) must not take that turn away
    from torch_acs.geometry.canonical import MAX_INDIVIDUALISED

    tet = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]])
    shell = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.2, 0.2, 1.0]])
    loose = np.repeat(-1.0 - np.arange(MAX_INDIVIDUALISED + 16.0)[:, None] * np.ones(3), 2,
                      axis=0)
    assert len(loose) // 2 > MAX_INDIVIDUALISED
    pos = np.concatenate([loose, shell, shell])
    face = np.concatenate([tet, tet + 4]) + len(loose)
    ref = canonical_mesh(pos, face)
    rng = np.random.default_rng(5)
    for _ in range(4):
        perm = rng.permutation(len(pos))
        other = canonical_mesh(pos[perm], np.argsort(perm)[face][rng.permutation(len(face))])
        _same(other, ref)


def test_many_parts_given_twice_are_ordered_whatever_the_input_order():
    # 100 separate tetrahedra (different sizes), each given twice: one tie between the
    # two copies of every part. Refinement cannot break any of them; every break must
    # order a whole part (one break per pair, within MAX_INDIVIDUALISED), and the output
    # must not depend on the input order. Telling one vertex apart per break ordered
    # only the first 64 pairs.
    from torch_acs.geometry.canonical import MAX_INDIVIDUALISED

    tet = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]])
    shell = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.2, 0.2, 1.0]])
    parts = 100
    assert 64 < parts <= MAX_INDIVIDUALISED
    pos = np.concatenate([np.concatenate([shell * (1 + 0.01 * i) + [3.0 * i, 0, 0]] * 2)
                          for i in range(parts)])
    face = np.concatenate([np.concatenate([tet + 8 * i, tet + 8 * i + 4])
                           for i in range(parts)])
    ref = canonical_mesh(pos, face)
    assert ref.welded == 0 and len(ref.pos) == len(pos)
    rng = np.random.default_rng(7)
    for _ in range(4):
        perm = rng.permutation(len(pos))
        other = canonical_mesh(pos[perm], np.argsort(perm)[face][rng.permutation(len(face))])
        _same(other, ref)
        np.testing.assert_array_equal(other.pos[other.index], pos[perm])


def test_a_long_surface_given_twice_is_ordered_whatever_the_input_order():
    # a thin torus (1000 x 12 vertices, about 500 edges across) given twice
    pos, face = torus(1000, 12, 1.0, 0.05)
    n = len(pos)
    pos2, face2 = np.concatenate([pos, pos]), np.concatenate([face, face + n])
    ref = canonical_mesh(pos2, face2)
    assert ref.welded == 0 and len(ref.face) == 2 * len(face)
    rng = np.random.default_rng(8)
    for _ in range(2):
        perm = rng.permutation(2 * n)
        other = canonical_mesh(pos2[perm],
                               np.argsort(perm)[face2][rng.permutation(len(face2))])
        _same(other, ref)


def test_zero_area_faces_do_not_hide_a_seam(ring):
    # a seam whose two sides are joined by a strip of zero-area faces (a "zipper"): they
    # are dropped before the boundary is looked at, and the seam is welded
    pos, face, canon = ring
    split_pos, split_face, n_seam = _split_seam(pos, face)
    seam = np.flatnonzero(np.arange(len(pos)) % NUM_MINOR == 0)
    copy = len(pos) + np.arange(len(seam))
    a, b, ca, cb = seam, np.roll(seam, -1), copy, np.roll(copy, -1)
    zipper = np.concatenate([np.stack([a, b, ca], 1), np.stack([b, cb, ca], 1)])
    out = canonical_mesh(split_pos, np.concatenate([split_face, zipper, split_face[:5]]))
    assert out.welded == n_seam and out.dropped == len(zipper) + 5
    _same(out, canon)


def test_zero_area_is_judged_at_the_precision_of_the_positions():
    # a vertex put a third of the way along an edge, its zero-area closing face beside the
    # two halves of the split face: rounded to float32 the face has an area of ~1e-8 of the
    # mean, dropped as zero within that rounding; the same values as float64 keep it
    pos, face = torus(NUM_MAJOR, NUM_MINOR)
    a, b, c = face[0]
    m = len(pos)
    pos = np.concatenate([pos, [pos[a] + (pos[b] - pos[a]) / 3.0]]).astype(np.float32)
    face = np.concatenate([face[1:], [[a, m, c], [m, b, c], [b, m, a]]])
    assert canonical_mesh(pos, face).dropped == 1
    assert canonical_mesh(pos.astype(np.float64), face).dropped == 0


def test_unused_copies_join_even_where_seams_stay_apart():
    # the three-triangle fan of the test above, plus a copy of a tip in no face: the fan's
    # copies stay apart, the unused copy still joins its tip and is not isolated
    a, b = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]
    tips = [[0.5, 1.0, 0.0], [0.5, -0.5, 0.8], [0.5, -0.5, -0.8]]
    pos = np.array([v for tip in tips for v in (a, b, tip)] + [tips[0]])
    face = np.arange(9).reshape(3, 3)
    out = canonical_mesh(pos, face)
    assert out.welded == 1 and len(out.pos) == 9 and len(out.isolated) == 0
    assert out.index[9] == out.index[2]


def test_every_component_is_turned_outward(ring):
    pos, face, _ = ring
    small = pos * 0.5 + np.array([5.0, 0.0, 0.0])
    outward = canonical_mesh(np.concatenate([pos, small]), np.concatenate([face, face + len(pos)]))
    mixed = canonical_mesh(np.concatenate([pos, small]),
                           np.concatenate([face, face[:, [0, 2, 1]] + len(pos)]))
    assert outward.reversed == 0 and mixed.reversed == 1
    _same(mixed, outward)


def test_flat_sheets_get_one_winding_either_way():
    x, y = np.meshgrid(np.arange(9.0), np.arange(7.0), indexing='ij')
    pos = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1) @ np.array(
        [[0.6, 0.8, 0.0], [-0.8, 0.6, 0.0], [0.0, 0.0, 1.0]])  # a tilted plane
    v = np.arange(63).reshape(9, 7)[:-1, :-1].ravel()
    face = np.concatenate([np.stack([v, v + 7, v + 8], 1), np.stack([v, v + 8, v + 1], 1)])
    _same(canonical_mesh(pos, face), canonical_mesh(pos, face[:, [0, 2, 1]]))


def test_negative_zero_is_zero(ring):
    pos, face, canon = ring
    signed = pos.copy()
    signed[signed == 0.0] = -0.0
    assert np.signbit(signed).sum() > np.signbit(pos).sum()
    out = canonical_mesh(signed, face)
    _same(out, canon)
    assert not np.signbit(out.pos[out.pos == 0.0]).any()


def test_isolated_vertices_are_reported(ring):
    pos, face, canon = ring
    extra = np.concatenate([pos, [[5.0, 5.0, 5.0]]])
    out = canonical_mesh(extra, face)
    np.testing.assert_array_equal(out.isolated, [len(pos)])
    np.testing.assert_array_equal(out.pos[out.index], extra)
    np.testing.assert_array_equal(out.face, canon.face)  # (5, 5, 5) sorts last
    # an unused copy of a surface vertex is welded to it, and so is not isolated
    copy = canonical_mesh(np.concatenate([pos, pos[7:8]]), face)
    assert copy.welded == 1 and len(copy.isolated) == 0
    _same(copy, canon)


def test_bad_input_is_refused():
    pos, face = torus(8, 6)
    with pytest.raises(ValueError, match='NaN'):
        canonical_mesh(np.where(np.arange(len(pos))[:, None] == 3, np.nan, pos), face)
    with pytest.raises(ValueError, match='outside'):
        canonical_mesh(pos, face + 1)


def test_a_canonical_mesh_is_its_own_canonical_mesh(ring):
    # predict relies on it to skip a second canonicalisation: for seam-split, touching,
    # glued, doubled and isolated-vertex inputs the output comes back unchanged
    pos, face, _ = ring
    split_pos, split_face, _ = _split_seam(pos, face)
    tet = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]])
    shell = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.2, 0.2, 1.0]])
    glued = np.array([*shell, *shell[:3], [0.2, 0.2, -1.0]])
    cases = [(split_pos, split_face[::-1]), (np.concatenate([pos, [[5.0, 5.0, 5.0]]]), face),
             (glued, np.concatenate([tet, tet[:, [0, 2, 1]] + 4])),
             (np.concatenate([shell, shell]), np.concatenate([tet, tet + 4])),
             (pos.astype(np.float32), face[:, [0, 2, 1]])]
    for case_pos, case_face in cases:
        first = canonical_mesh(case_pos, case_face)
        again = canonical_mesh(first.pos.astype(case_pos.dtype), first.face)
        _same(again, first)
        np.testing.assert_array_equal(again.index, np.arange(len(first.pos)))
        assert (again.welded, again.reversed, again.dropped, again.reoriented) == (0, 0, 0, 0)
        np.testing.assert_array_equal(again.isolated, first.isolated[:0] if not len(
            first.isolated) else np.unique(first.index[first.isolated]))


def _soup(pos, face, jitter, seed=0):
    """Every triangle with its own three corners (as STL writes them), each corner
    moved by up to ``jitter`` in every coordinate."""
    rng = np.random.default_rng(seed)
    corners = pos[face.ravel()]
    return corners + rng.uniform(-jitter, jitter, corners.shape), np.arange(corners.size // 3
                                                                           ).reshape(-1, 3)


def test_corners_a_roundoff_apart_are_welded_within_the_tolerance(ring):
    pos, face, canon = ring
    diagonal = np.linalg.norm(pos.max(axis=0) - pos.min(axis=0))
    soup_pos, soup_face = _soup(pos, face, 1e-8 * diagonal)
    exact_only = canonical_mesh(soup_pos, soup_face)
    assert exact_only.welded == 0 and len(exact_only.pos) == 3 * len(face)
    out = canonical_mesh(soup_pos, soup_face, weld_tolerance=1e-6)
    # the torus again: every vertex within the jitter of one of the torus's (the
    # order differs where the jitter breaks ties of x), the faces the same triangles
    assert len(out.pos) == len(pos) and out.welded == 3 * len(face) - len(pos)
    gap = np.linalg.norm(out.pos[:, None] - canon.pos[None], axis=2)
    match = gap.argmin(axis=1)
    assert gap.min(axis=1).max() < 2e-8 * diagonal
    assert len(np.unique(match)) == len(pos)
    as_sets = lambda f: sorted(map(tuple, np.sort(f, axis=1)))  # noqa: E731
    assert as_sets(match[out.face]) == as_sets(canon.face)
    assert out.dropped == 0 and len(out.isolated) == 0
    _check_permutations(soup_pos, soup_face, out, times=3, weld_tolerance=1e-6)
    # a tolerance below the jitter welds only what happens to fall within it
    assert len(canonical_mesh(soup_pos, soup_face, weld_tolerance=1e-10).pos) > 2 * len(pos)


def test_snapping_moves_boundary_vertices_only():
    from torch_acs.geometry.canonical import snapped_rims

    pos, face = torus(NUM_MAJOR, NUM_MINOR)
    np.testing.assert_array_equal(snapped_rims(pos, face, 1.0), pos)  # closed: no rim
    opened = face[~(face == 0).any(axis=1)]  # a hole around vertex 0
    snapped = snapped_rims(pos, opened, 10.0)  # every rim vertex joins one cluster
    rim = np.unique(face[(face == 0).any(axis=1)])
    rim = rim[rim != 0]
    np.testing.assert_array_equal(np.delete(snapped, rim, axis=0), np.delete(pos, rim, axis=0))
    smallest = pos[rim][np.lexsort(pos[rim].T[::-1])[0]]
    np.testing.assert_array_equal(snapped[rim], np.broadcast_to(smallest, (len(rim), 3)))
