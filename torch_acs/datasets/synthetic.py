r"""A correspondence dataset generated in code: an asymmetric "creature"
(a blob with six limbs of different lengths and thickness) in random
near-isometric poses, all sharing the template's connectivity.

The template is a star-shaped surface :math:`x(d) = r(d)\,d` over unit
directions :math:`d`, with

.. math::
    r(d) = \|d \oslash s\|^{-1} + \sum_k h_k \exp\!\left(-\frac{1 - d \cdot a_k}{w_k^2}\right),

an ellipsoid with semi-axes :math:`s` plus Gaussian limbs of height
:math:`h_k` and angular width :math:`w_k` around axes :math:`a_k`.  Because
every ray from the origin meets it once, a triangulation of the sphere maps to
a closed, embedded, genus-0 mesh; the samples are spread evenly over the
surface area.  Poses bend every limb near its base (and long limbs again
further out, an "elbow") by a rotation that ramps up over a short band, which
leaves edge lengths unchanged away from the joints.
"""
from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Callable, List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np
import scipy.sparse as sp
import torch
from scipy.spatial import ConvexHull
from torch_geometric.data import Data, InMemoryDataset

from torch_acs.datasets.cache import load_collated, prepare_examples, save_collated
from torch_acs.utils.files import fingerprint, key_digest

PathLike = Union[str, os.PathLike]


class Limb(NamedTuple):
    """A Gaussian limb: unit ``axis`` (normalised on use), ``height`` and
    angular ``width`` (radians)."""
    axis: Tuple[float, float, float]
    height: float
    width: float


BODY_SEMI_AXES = (1.0, 0.75, 0.6)
#: Six limbs at irregular directions with distinct lengths and widths, so no
#: reflection or rotation maps the creature onto itself.
CREATURE_LIMBS: Tuple[Limb, ...] = (
    Limb((0.1, 0.15, 1.0), 0.55, 0.33),    # head: short and wide
    Limb((-1.0, 0.3, 0.4), 1.3, 0.17),     # long arm
    Limb((0.9, -0.2, 0.5), 1.0, 0.16),     # shorter arm
    Limb((-0.4, 0.2, -1.0), 1.2, 0.20),    # long leg
    Limb((0.5, -0.3, -1.0), 0.9, 0.22),    # short leg
    Limb((0.1, 1.0, -0.3), 0.8, 0.12),     # thin tail
)
_GENERATOR_VERSION = 'synthetic-creature/1'
_SPLIT_STREAM = {'train': 0, 'test': 1}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def fibonacci_sphere(num_points: int) -> np.ndarray:
    """Nearly uniform points on the unit sphere, ``[num_points, 3]``."""
    i = np.arange(num_points) + 0.5
    z = 1.0 - 2.0 * i / num_points
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    ring = np.sqrt(1.0 - z * z)
    return np.stack([ring * np.cos(phi), ring * np.sin(phi), z], axis=1)


def sphere_triangulation(directions: np.ndarray) -> np.ndarray:
    """Outward-oriented faces ``[F, 3]`` of the convex hull of unit vectors
    (their spherical Delaunay triangulation)."""
    face = ConvexHull(directions).simplices.astype(np.int64)
    p = directions[face]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    inward = np.einsum('ij,ij->i', normal, p.sum(1)) < 0
    face[inward] = face[inward][:, [0, 2, 1]]
    return face


def creature_radius(directions: np.ndarray, limbs: Sequence[Limb] = CREATURE_LIMBS,
                    semi_axes: Sequence[float] = BODY_SEMI_AXES) -> np.ndarray:
    """The radial function :math:`r(d)` of the template for unit ``directions [M, 3]``."""
    r = 1.0 / np.linalg.norm(directions / np.asarray(semi_axes), axis=1)
    for limb in limbs:
        axis = _unit(np.asarray(limb.axis, dtype=np.float64))
        r = r + limb.height * np.exp(-(1.0 - directions @ axis) / limb.width ** 2)
    return r


def _vertex_normals(pos: np.ndarray, face: np.ndarray) -> np.ndarray:
    p = pos[face]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    out = np.zeros_like(pos)
    for c in range(3):
        np.add.at(out, face[:, c], n)
    return _unit(out)


def _farthest_points(points: np.ndarray, count: int) -> np.ndarray:
    """Indices of ``count`` farthest-point samples of ``points [M, 3]``."""
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = int(np.argmax(points[:, 2]))
    squared = np.einsum('ij,ij->i', points, points)
    # Squared distances via |p|^2 + |q|^2 - 2 p.q: one mat-vec per sample.
    dist = squared + squared[chosen[0]] - 2.0 * (points @ points[chosen[0]])
    for k in range(1, count):
        chosen[k] = int(np.argmax(dist))
        new = squared + squared[chosen[k]] - 2.0 * (points @ points[chosen[k]])
        np.minimum(dist, new, out=dist)
    return chosen


def _edge_adjacency(face: np.ndarray, num_nodes: int) -> sp.csr_matrix:
    rows, cols = face.ravel(), np.roll(face, 1, axis=1).ravel()
    adj = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(num_nodes, num_nodes))
    return ((adj + adj.T) > 0).astype(np.float64)


@functools.lru_cache(maxsize=4)
def _template_cached(num_vertices, limbs, semi_axes, oversample, smoothing_steps):
    if num_vertices < 20:
        raise ValueError(f'num_vertices must be at least 20, got {num_vertices}')
    surface = lambda d: creature_radius(d, limbs, semi_axes)[:, None] * d  # noqa: E731
    candidates = fibonacci_sphere(oversample * num_vertices)
    directions = candidates[_farthest_points(surface(candidates), num_vertices)]
    for _ in range(smoothing_steps):
        face = sphere_triangulation(directions)
        pos = surface(directions)
        adj = _edge_adjacency(face, num_vertices)
        step = (adj @ pos) / np.asarray(adj.sum(1)) - pos
        normal = _vertex_normals(pos, face)
        step -= np.einsum('ij,ij->i', step, normal)[:, None] * normal
        directions = _unit(pos + 0.5 * step)
    pos, face = surface(directions), sphere_triangulation(directions)
    pos.setflags(write=False)
    face.setflags(write=False)
    return pos, face


def make_template(num_vertices: int = 1500, limbs: Sequence[Limb] = CREATURE_LIMBS,
                  semi_axes: Sequence[float] = BODY_SEMI_AXES, oversample: int = 8,
                  smoothing_steps: int = 3) -> Tuple[np.ndarray, np.ndarray]:
    """Build the template mesh.

    Vertices are farthest-point samples (in 3D) of the surface evaluated at
    ``oversample * num_vertices`` nearly uniform directions, so they are
    spread evenly over the surface area; their directions are triangulated on
    the sphere (convex hull) and relaxed by a few tangential Laplacian steps.
    Results are memoised per argument set.

    Args:
        num_vertices (int): Exact number of vertices.
        limbs (sequence of :class:`Limb`): Limbs added to the ellipsoid.
        semi_axes (3 floats): Ellipsoid semi-axes.
        oversample (int): Candidate directions per vertex.
        smoothing_steps (int): Laplacian relaxation steps.

    Returns:
        ``pos [num_vertices, 3]`` float64 and ``face [F, 3]`` int64 with
        ``F = 2 * num_vertices - 4``, outward oriented (fresh copies).
    """
    limbs = tuple(Limb(tuple(map(float, l.axis)), float(l.height), float(l.width)) for l in limbs)
    pos, face = _template_cached(int(num_vertices), limbs, tuple(map(float, semi_axes)),
                                 int(oversample), int(smoothing_steps))
    return pos.copy(), face.copy()


def _rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues rotation matrices ``[M, 3, 3]`` about one unit ``axis`` by ``angle [M]``."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _bend(pos: np.ndarray, weight: np.ndarray, pivot: np.ndarray, axis: np.ndarray,
          angle: float) -> np.ndarray:
    # Rotating by a smoothly varying fraction of the angle (rather than
    # blending rotated positions) keeps the transition free of collapse.
    rot = _rotation(axis, angle * weight)
    return pivot + np.einsum('mij,mj->mi', rot, pos - pivot)


def articulate(template_pos: np.ndarray, rng: np.random.Generator, max_angle: float = 45.0,
               noise: float = 0.01, limbs: Sequence[Limb] = CREATURE_LIMBS,
               semi_axes: Sequence[float] = BODY_SEMI_AXES, mean_edge: float = 1.0) -> np.ndarray:
    r"""A random pose of the template.

    Every limb bends at a joint 30% along its length, and limbs with
    ``height >= 0.8`` again at 65% (an "elbow"), each about a random axis
    orthogonal to the limb by an angle uniform in :math:`[-\alpha, \alpha]`.
    The rotation angle ramps up smoothly over a band of ``0.4 * height``
    around the joint.  Bending a tube of radius :math:`\rho` by :math:`\alpha`
    over a band :math:`b` stretches its outer side by roughly
    :math:`1.5\,\rho\alpha / b`, so :math:`\alpha` is ``max_angle`` capped
    at :math:`b / (1.5\,\rho)`: thick joints (the head) bend less and no
    edge stretches much more than in FAUST's own poses.  Finally Gaussian
    noise of standard deviation ``noise * mean_edge`` is added.

    Args:
        template_pos (array): ``[N, 3]`` template positions.
        rng (numpy.random.Generator): Source of randomness.
        max_angle (float): Largest bending angle per joint, degrees.
        noise (float): Vertex noise relative to ``mean_edge``.
        limbs, semi_axes: The template's parameters (see :func:`make_template`).
        mean_edge (float): Mean edge length of the template.

    Returns:
        ``[N, 3]`` float64 positions, in the template's vertex order.
    """
    pos = np.array(template_pos, dtype=np.float64, copy=True)
    directions = _unit(pos)
    max_angle = np.deg2rad(max_angle)
    for limb in limbs:
        axis = _unit(np.asarray(limb.axis, dtype=np.float64))
        base = 1.0 / np.linalg.norm(axis / np.asarray(semi_axes))
        angle_from_axis = np.arccos(np.clip(directions @ axis, -1.0, 1.0))
        # Joint weights use template coordinates so limbs bend independently.
        on_limb = _smoothstep((2.6 * limb.width - angle_from_axis) / (0.8 * limb.width))
        along = template_pos @ axis
        off_axis = np.linalg.norm(template_pos - along[:, None] * axis, axis=1)
        band = 0.4 * limb.height
        fractions = (0.3, 0.65) if limb.height >= 0.8 else (0.3,)
        for depth in reversed([base + f * limb.height for f in fractions]):  # distal first
            near_joint = (on_limb > 0.5) & (np.abs(along - depth) < band / 2)
            thickness = off_axis[near_joint].max() if near_joint.any() else band
            limit = min(max_angle, band / (1.5 * thickness))
            weight = on_limb * _smoothstep((along - depth + band / 2) / band)
            bend_axis = _unit(np.cross(axis, _unit(rng.normal(size=3))))
            pos = _bend(pos, weight, depth * axis, bend_axis, rng.uniform(-limit, limit))
    if noise > 0:
        pos = pos + rng.normal(scale=noise * mean_edge, size=pos.shape)
    return pos


def random_rotation_matrix(rng: np.random.Generator) -> np.ndarray:
    """A uniformly distributed rotation matrix ``[3, 3]``."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def mean_edge_length(pos: np.ndarray, face: np.ndarray) -> float:
    """Mean edge length of a closed mesh (each edge seen from both faces)."""
    p = pos[face]
    return float(np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2).mean())


class SyntheticCorrespondence(InMemoryDataset):
    r"""Dense correspondence on a generated asymmetric creature: the template
    from :func:`make_template` in random poses from :func:`articulate`, so
    that vertex :math:`i` of every example corresponds to vertex :math:`i` of
    the template (``y = arange(N)``).  Nothing is downloaded; generation takes
    well under a second for the default size.

    Examples are deterministic: example ``i`` of a split depends only on
    ``(seed, split, i)`` and the generator parameters, not on ``num_train``
    or ``num_test``; train and test use separate random streams.

    Each example holds ``pos [N, 3]`` float32, ``face [3, F]`` int64 (PyG
    layout, identical for all examples), ``y [N]`` and ``name``.  The
    undeformed template (the reference shape for
    :func:`~torch_acs.metrics.princeton_curve`) is :attr:`template`.

    Args:
        root (str or Path, optional): If given, processed examples are cached
            in ``root/processed`` (worthwhile for an expensive
            ``pre_transform``); by default everything stays in memory.
        split (str): ``'train'`` or ``'test'``.
        num_train (int), num_test (int): Examples per split.
        num_vertices (int): Template size.
        seed (int): Seed of the poses.
        max_angle (float): Largest bending angle per joint, degrees.
        noise (float): Vertex noise relative to the template's mean edge length.
        random_rotation (bool): Also rotate every example by a uniformly random
            rotation about the origin (rigid, so still isometric), which
            defeats matching by raw coordinates.
        transform, pre_transform, pre_filter (callable, optional): As in PyG.
        force_reload (bool): Rebuild the cache even if it exists.
    """

    def __init__(self, root: Optional[PathLike] = None, split: str = 'train',
                 num_train: int = 40, num_test: int = 10, num_vertices: int = 1500,
                 seed: int = 0, max_angle: float = 45.0, noise: float = 0.01,
                 random_rotation: bool = False, transform: Optional[Callable] = None,
                 pre_transform: Optional[Callable] = None, pre_filter: Optional[Callable] = None,
                 force_reload: bool = False):
        if split not in _SPLIT_STREAM:
            raise ValueError(f"split must be 'train' or 'test', got {split!r}")
        self.split = split
        self.num_examples = num_train if split == 'train' else num_test
        self.num_vertices, self.seed = num_vertices, seed
        self.max_angle, self.noise = max_angle, noise
        self.random_rotation = random_rotation
        # PyG replaces a missing root by the placeholder '???': keep our own.
        self.cache_root = None if root is None else Path(root).expanduser()
        super().__init__(None if root is None else os.fspath(self.cache_root),
                         transform, pre_transform, pre_filter, log=False, force_reload=force_reload)
        pos, face = make_template(num_vertices)
        self._template_pos, self._template_face = pos, face
        self.template = Data(pos=torch.from_numpy(pos).float(),
                             face=torch.from_numpy(face.T.copy()),
                             y=torch.arange(num_vertices), name='template')
        self._load_or_generate()

    @property
    def cache_key(self) -> str:
        return '\n'.join([_GENERATOR_VERSION, self.split, str(self.num_examples),
                          str(self.num_vertices), str(self.seed), repr(self.max_angle),
                          repr(self.noise), str(self.random_rotation),
                          fingerprint(self.pre_transform), fingerprint(self.pre_filter)])

    @property
    def processed_file_names(self) -> List[str]:
        return [f'{self.split}_{key_digest(self.cache_key)}.pt']

    def _load_or_generate(self) -> None:
        path = None
        if self.cache_root is not None:
            path = self.cache_root / 'processed' / self.processed_file_names[0]
        loaded = None
        if path is not None and not self.force_reload:
            loaded = load_collated(path, self.cache_key)
        if loaded is None:
            data_list = self._generate()
            if path is not None:
                save_collated(path, self.cache_key, data_list)
            self.data, self.slices = self.collate(data_list)
        else:
            self.data, self.slices, _ = loaded

    def example(self, index: int) -> Data:
        """Example ``index`` of this split, generated afresh (no transforms)."""
        rng = np.random.default_rng([self.seed, _SPLIT_STREAM[self.split], index])
        pos = articulate(self._template_pos, rng, self.max_angle, self.noise,
                         mean_edge=mean_edge_length(self._template_pos, self._template_face))
        if self.random_rotation:
            pos = pos @ random_rotation_matrix(rng).T
        return Data(pos=torch.from_numpy(pos).float(), face=self.template.face.clone(),
                    y=torch.arange(self.num_vertices), name=f'{self.split}_{index:04d}')

    def _generate(self) -> List[Data]:
        return prepare_examples((self.example(i) for i in range(self.num_examples)),
                                self.pre_filter, self.pre_transform,
                                f'Generating synthetic {self.split}', total=self.num_examples,
                                progress=None if self.num_examples >= 8 else False)

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}({len(self)}, split={self.split!r}, '
                f'num_vertices={self.num_vertices}, seed={self.seed})')
