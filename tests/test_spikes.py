"""Spike scores and their removal (torch_acs.geometry.spikes) against closed forms."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from torch_acs.geometry.mesh import mesh_edges
from torch_acs.geometry.primitives import _grid_faces, icosphere
from torch_acs.geometry.spikes import SPIKE_HEIGHT, despiked, ring_offsets, spike_scores


def flat_grid(n: int = 9, spacing: float = 0.5):
    """An ``n x n`` grid in the plane z = 0, every quad cut along the same diagonal:
    an interior vertex has the six neighbours (+-1, 0), (0, +-1), (1, 1), (-1, -1)."""
    r, c = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    pos = np.stack([c.ravel() * spacing, r.ravel() * spacing, np.zeros(n * n)], 1)
    return pos, _grid_faces(n, n, False, False)


def test_a_lifted_grid_vertex_scores_its_height_over_the_spread_of_its_ring():
    pos, face = flat_grid(spacing=0.5)
    assert np.abs(spike_scores(pos, face)[[40, 30, 50]]).max() < 1e-12  # flat: 0
    lifted = pos.copy()
    lifted[40, 2] = 0.7
    ring = np.unique(face[(face == 40).any(axis=1)])
    ring = ring[ring != 40]
    assert len(ring) == 6
    spread = np.sqrt(((pos[ring] - pos[ring].mean(axis=0)) ** 2).sum(axis=1).mean())
    assert spread == pytest.approx(0.5 * np.sqrt(4 / 3))
    assert spike_scores(lifted, face)[40] == pytest.approx(0.7 / spread, rel=1e-12)


def test_scores_ignore_rotation_translation_scale_and_distance_from_the_origin():
    pos, face = icosphere(3)
    pos = pos * np.array([1.0, 1.3, 0.8])
    rng = np.random.default_rng(0)
    pos[rng.choice(len(pos), 20, replace=False)] *= 1.4
    scores = spike_scores(pos, face)
    moved = Rotation.random(random_state=1).apply(pos) * 2.5 + np.array([3e6, -1e6, 4e5])
    np.testing.assert_allclose(spike_scores(moved, face), scores, rtol=1e-6, atol=1e-6)
    assert spike_scores(icosphere(3)[0], face).max() < 0.2  # smooth: the umbrella only


def test_ignore_leaves_vertices_out_of_the_rings():
    """A ring without its lifted neighbour is the flat ring of five; one that would
    keep fewer than three neighbours keeps them all."""
    pos, face = flat_grid(spacing=0.5)
    lifted = pos.copy()
    lifted[[40, 41], 2] = 2.0
    ignore = np.zeros(len(pos), dtype=bool)
    ignore[41] = True
    ring = np.setdiff1d(np.unique(face[(face == 40).any(axis=1)]), [40, 41])
    centre = pos[ring].mean(axis=0)
    spread = np.sqrt(((pos[ring] - centre) ** 2).sum(axis=1).mean())
    expected = np.linalg.norm(lifted[40] - centre) / spread
    assert spike_scores(lifted, face, ignore=ignore)[40] == pytest.approx(expected, rel=1e-12)
    assert spike_scores(lifted, face)[40] < 0.6 * expected  # the pair hides each other
    corner = np.zeros(len(pos), dtype=bool)
    corner[[1, 9]] = True  # both neighbours of the corner vertex 0 but one (10)
    np.testing.assert_allclose(spike_scores(lifted, face, ignore=corner)[0],
                               spike_scores(lifted, face)[0])


def test_despiked_moves_the_spikes_to_their_neighbours_and_nothing_else():
    pos, face = icosphere(4)
    rng = np.random.default_rng(2)
    lone = rng.choice(len(pos), 8, replace=False)
    neighbour = face[(face == lone[0]).any(axis=1)].ravel()
    pair = np.array([lone[0], neighbour[neighbour != lone[0]][0]])  # two adjacent spikes
    lifted = pos.copy()
    spikes = np.unique(np.concatenate([lone, pair]))
    lifted[spikes] *= 1.0 + 0.3 * rng.choice([-1, 1], len(spikes))[:, None]
    out = despiked(lifted, face)
    np.testing.assert_array_equal(out.moved, spikes)
    others = np.setdiff1d(np.arange(len(pos)), spikes)
    np.testing.assert_array_equal(out.pos[others], pos[others])
    for v in spikes:  # the mean of the neighbours that are not spikes
        ring = np.unique(face[(face == v).any(axis=1)])
        ring = np.setdiff1d(ring, spikes)
        np.testing.assert_allclose(out.pos[v], pos[ring].mean(axis=0), atol=1e-12)
    assert np.abs(np.linalg.norm(out.pos[spikes], axis=1) - 1).max() < 0.01
    assert spike_scores(out.pos, face).max() < 1.0


def test_rim_vertices_and_low_bumps_are_left_alone():
    """Grid spacing 0.5 (the median edge; the ring's spread 0.5 sqrt(4/3)): a spike
    must stand out by more than 1.5 times its ring's spread and 1.75 median edges."""
    pos, face = flat_grid(spacing=0.5)
    lifted = pos.copy()
    lifted[4, 2] = 3.0      # on the rim: its ring lies on one side
    lifted[40, 2] = 0.87    # score 1.507, but 1.74 edges high: a bump
    out = despiked(lifted, face)
    assert len(out.moved) == 0
    np.testing.assert_array_equal(out.pos, lifted)
    assert despiked(lifted, face, min_height=1.7).moved.tolist() == [40]
    assert despiked(lifted, face, max_score=1.6, min_height=1.7).moved.tolist() == []
    lifted[40, 2] = 2.0     # 4 edges, score 4.9
    assert despiked(lifted, face).moved.tolist() == [40]
    with pytest.raises(ValueError, match="max_score must be positive"):
        despiked(pos, face, max_score=0)


def test_clean_body_meshes_have_no_spikes():
    """The default bounds against a FAUST test registration and its remeshes to
    700, 1000 and 3000 vertices (coarser than any input the model expects;
    finger tips stand out most there): no vertex is moved, and the highest
    distance from a ring's centre, with the whole ring or without the suspects,
    keeps a margin below the height bound."""
    from benchmarks.resolution import remeshed_shape
    from torch_acs.datasets.faust import load_faust_mesh

    reg = load_faust_mesh(95)
    pos, face = reg.pos.double().numpy(), reg.face.numpy().T
    meshes = [(pos, face)] + [
        (m.pos.double().numpy(), m.face.numpy().T)
        for m in (remeshed_shape(pos, face, vertices, seed=95)[0] for vertices in (700, 1000, 3000))]
    for p, f in meshes:
        edges = mesh_edges(f, len(p))[0]
        edge = np.median(np.linalg.norm(p[edges[:, 0]] - p[edges[:, 1]], axis=1))
        offset, spread = ring_offsets(p, f)
        robust, _ = ring_offsets(p, f, ignore=offset > 0.75 * spread)
        highest = max(offset.max(), robust.max()) / edge
        assert highest < 0.85 * SPIKE_HEIGHT, len(p)
        assert len(despiked(p, f).moved) == 0


def test_a_mesh_of_spikes_is_left_as_it_is_and_repeated_vertices_add_no_neighbour():
    """Every vertex of a tetrahedron passes loose bounds (score 1.41, 0.82 edges): none
    has a neighbour to take a mean from, so none moves (moving all at once to the
    others' old positions would turn it inside out). A face repeating a vertex adds
    no self-edge to the rings."""
    pos = np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]])
    face = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
    out = despiked(pos, face, max_score=1.0, min_height=0.5)
    assert len(out.moved) == 0
    np.testing.assert_array_equal(out.pos, pos)
    sphere, sphere_face = icosphere(2)
    degenerate = np.concatenate([sphere_face, [[0, 0, sphere_face[0, 1]]]])
    np.testing.assert_allclose(spike_scores(sphere, degenerate), spike_scores(sphere, sphere_face))


def test_a_cluster_of_spikes_is_taken_apart_over_the_passes():
    """A vertex and its whole ring lifted: the centre, level with its ring, is no
    spike until the ring's vertices have gone to the mean of their clean
    neighbours; the next pass finds it and puts it in the plane too."""
    pos, face = flat_grid(n=11, spacing=0.5)
    centre = 60
    ring = np.setdiff1d(np.unique(face[(face == centre).any(axis=1)]), [centre])
    lifted = pos.copy()
    lifted[np.append(ring, centre), 2] = 3.0
    out = despiked(lifted, face)
    np.testing.assert_array_equal(out.moved, np.sort(np.append(ring, centre)))
    assert np.abs(out.pos[:, 2]).max() < 1e-12  # back in the plane
