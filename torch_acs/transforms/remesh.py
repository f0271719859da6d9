r"""Isotropic remeshing as a PyG transform (see :mod:`torch_acs.geometry.remesh`)."""
from __future__ import annotations

from typing import Optional, Tuple

import warnings

import numpy as np
import torch
from torch_geometric.data import Data
from torch_geometric.transforms import BaseTransform

from ..geometry.mesh import without_unused_vertices
from ..geometry.validation import MeshWarning
from ..geometry.remesh import (RemeshError, carry_labels, closest_point_map, closest_points,
                               isotropic_remesh, resolution_edge_length)
from .mesh_data import checked_mesh_tensors, face_dtype_for, mesh_arrays

__all__ = ["RemeshTransform", "to_original_vertices"]

#: Fields of a ``Data`` that describe its vertices and faces as they are; a
#: transform that replaces the mesh drops them.
MESH_FIELDS = ("edge_index", "edge_attr", "x", "normal", "albo_index", "albo_weight",
               "face_unlabelled")


class RemeshTransform(BaseTransform):
    r"""Replaces :obj:`data.pos` :math:`[N, 3]` / :obj:`data.face` :math:`[3, F]` by an
    isotropic remesh with about :obj:`num_vertices` vertices.

    The target edge length is
    :func:`~torch_acs.geometry.remesh.resolution_edge_length`, proportional
    to :math:`\sqrt{\text{area}}`: every input, whatever its own resolution,
    scale and connectivity, comes out with the same relative density, the same
    valence statistics and near-equilateral triangles, so an operator-based
    network cannot tell the source triangulations apart.

    Writes:

    * :obj:`data.pos` :math:`[N', 3]`, :obj:`data.face` :math:`[3, F']` (the
      remesh; the input's dtypes kept, except that ``face`` becomes int64 when
      its integer type cannot number the new vertices);
    * :obj:`data.y` :math:`[N']` (only if the input had a per-vertex
      :obj:`y`): the label of each new vertex's closest point on the input
      surface, taken from the corner with the largest barycentric coordinate
      (``-1``, unlabelled, is carried like any label), and ``-1`` where that
      point lies on a face flagged in :obj:`data.face_unlabelled` (bool
      :math:`[F]`, e.g. the caps of
      :class:`~torch_acs.transforms.scan.SimulatedScan`) and no unflagged
      face is as near (the rim of a cap keeps its labels);
    * :obj:`data.orig_index` :math:`[3, N]` (long) and :obj:`data.orig_bary`
      :math:`[N, 3]` (float32): for every ORIGINAL vertex, the three corners
      (indices into the new vertices) of the remeshed face that holds its
      closest point, and that point's barycentric coordinates. A per-vertex
      quantity ``v`` :math:`[N', C]` predicted on the remesh is brought back
      with :func:`to_original_vertices` (``sum_c orig_bary[:, c, None] *
      v[orig_index[c]]``).

    Fields that described the old vertices (:obj:`x`, :obj:`edge_index`,
    :obj:`edge_attr`, :obj:`normal`, :obj:`albo_index`, :obj:`albo_weight`) are
    dropped: apply this transform first, e.g. ``Compose([RemeshTransform(...),
    SpectralFeatures(...), *shared_pre_transform().transforms[:-1]])``: the
    last transform of :func:`~torch_acs.transforms.shared_pre_transform`,
    ``Constant(1)``, is left out because it would overwrite :obj:`x` (keep it
    for the constant input).

    Both fields batch correctly with PyG: ``orig_index`` contains ``index``, so
    :class:`~torch_geometric.data.Batch` concatenates it along its last
    dimension and offsets it by the number of (new) nodes, like
    :obj:`data.face`; ``orig_bary`` is concatenated along dimension 0. The
    original vertices of one batch element are the rows of ``orig_bary`` in
    order, one block per element (the block sizes are the original vertex
    counts, stored as :obj:`data.orig_num_nodes`, a plain int).

    Augmentation: with :obj:`length_jitter` :math:`= \epsilon > 0` each call
    draws the target edge length uniformly from
    :math:`h\,[1-\epsilon, 1+\epsilon]` (a different connectivity and vertex
    count); with :obj:`vertex_jitter` :math:`= \sigma > 0` every new vertex is
    displaced (Gaussian, std :math:`\sigma h` per coordinate) and projected back
    onto the input surface (same connectivity, other triangle shapes). Random
    numbers come from a generator seeded by :obj:`seed` at construction, so a
    seeded transform gives a reproducible sequence of different remeshes; with
    both jitters at 0 (default) the transform is deterministic and
    :obj:`seed` is unused.

    Args:
        num_vertices (int, optional): Target vertex count (the result is within
            a few percent of it). (default: :obj:`4000`)
        iterations (int, optional): Remeshing iterations. (default: :obj:`10`)
        length_jitter (float, optional): Relative half-range of the random
            target length, in ``[0, 0.5)``. (default: :obj:`0.0`)
        vertex_jitter (float, optional): Vertex displacement std over the
            target length, in ``[0, 0.3]``. (default: :obj:`0.0`)
        seed (int, optional): Seed of the augmentation generator.
            (default: :obj:`None`, fresh entropy)
        keep_map (bool, optional): Write ``orig_index`` / ``orig_bary``.
            (default: :obj:`True`)
        on_failure (str, optional): When the remesher crashes or hangs on a mesh
            (:class:`~torch_acs.geometry.remesh.RemeshError`, e.g. on some
            self-touching poses): ``"raise"`` it, or ``"keep"`` the mesh as it is
            with a :class:`~torch_acs.geometry.validation.MeshWarning`, less its
            vertices in no face (the maps are then the identity on the rest
            and the closest surface point for those). (default: :obj:`"raise"`)
        fallback (bool, optional): Before giving up on a mesh, redo the remesh
            one iteration per call
            (:func:`~torch_acs.geometry.remesh.isotropic_remesh`'s fallback,
            which rescues SCAPE ``mesh016``). (default: :obj:`True`)
        cache_dir (str or Path, optional): If set, remeshes are cached there
            (:func:`~torch_acs.geometry.remesh.isotropic_remesh`'s cache: keyed
            by the input mesh and the drawn target length, the jitters applied
            afresh), so that datasets pre-processed again for another model or
            input feature skip the remesher. A location, not a parameter: it is
            left out of the transform's fingerprint and repr, so dataset caches
            keyed by those do not depend on it. (default: :obj:`None`)
    """

    #: Attributes that :func:`torch_acs.utils.files.fingerprint` leaves out.
    fingerprint_exclude = ("cache_dir",)

    def __init__(self, num_vertices: int = 4000, iterations: int = 10,
                 length_jitter: float = 0.0, vertex_jitter: float = 0.0,
                 seed: Optional[int] = None, keep_map: bool = True,
                 on_failure: str = "raise", fallback: bool = True,
                 cache_dir: Optional[str] = None):
        if on_failure not in ("raise", "keep"):
            raise ValueError(f"on_failure must be 'raise' or 'keep' (got {on_failure!r})")
        self.on_failure = on_failure
        self.fallback = bool(fallback)
        if int(num_vertices) != num_vertices or num_vertices < 4:
            raise ValueError(f"num_vertices must be an integer >= 4 (got {num_vertices})")
        if int(iterations) != iterations or iterations < 1:
            raise ValueError(f"iterations must be a positive integer (got {iterations})")
        if not 0.0 <= length_jitter < 0.5:
            raise ValueError(f"length_jitter must be in [0, 0.5) (got {length_jitter})")
        if not 0.0 <= vertex_jitter <= 0.3:
            raise ValueError(f"vertex_jitter must be in [0, 0.3] (got {vertex_jitter})")
        self.num_vertices = int(num_vertices)
        self.iterations = int(iterations)
        self.length_jitter = float(length_jitter)
        self.vertex_jitter = float(vertex_jitter)
        self.seed = seed
        self.keep_map = bool(keep_map)
        self.cache_dir = cache_dir
        self._rng = np.random.default_rng(seed)

    def remesh(self, pos: np.ndarray, face: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Remesh ``(pos [N, 3], face [F, 3])`` (numpy) as :meth:`forward` does."""
        h = resolution_edge_length(pos, face, self.num_vertices)
        if self.length_jitter > 0:
            h *= self._rng.uniform(1.0 - self.length_jitter, 1.0 + self.length_jitter)
        sub_seed = int(self._rng.integers(2 ** 63)) if self.vertex_jitter > 0 else None
        return isotropic_remesh(pos, face, h, iterations=self.iterations, seed=sub_seed,
                                jitter=self.vertex_jitter, fallback=self.fallback,
                                cache_dir=self.cache_dir)

    def forward(self, data: Data) -> Data:
        pos_t, face_t = checked_mesh_tensors(data, "RemeshTransform", "surface to remesh")
        pos, face = mesh_arrays(pos_t, face_t)
        num_nodes = len(pos)
        try:
            new_pos, new_face = self.remesh(pos, face)
        except RemeshError as error:
            if self.on_failure == "raise":
                raise
            warnings.warn(f"{error}; on_failure='keep': this mesh is used as it is",
                          MeshWarning, stacklevel=2)
            # as a remesh would, leave out the vertices in no face (mapped by closest point)
            new_pos, new_face = (without_unused_vertices(pos, face)[:2] if len(face)
                                 else (pos, face))

        y = getattr(data, "y", None)
        if isinstance(y, torch.Tensor) and y.dim() >= 1 and y.size(0) == num_nodes:
            data.y = torch.from_numpy(_carried_labels(
                y.cpu().numpy(), pos, face, new_pos,
                getattr(data, "face_unlabelled", None))).to(y.dtype)
        if self.keep_map:
            fi, bary = closest_point_map(new_pos, new_face, pos)
            data.orig_index = torch.from_numpy(np.ascontiguousarray(new_face[fi].T)).long()
            data.orig_bary = torch.from_numpy(bary).to(torch.float32)
            data.orig_num_nodes = num_nodes
        data.pos = torch.from_numpy(new_pos).to(pos_t.dtype)
        data.face = torch.from_numpy(np.ascontiguousarray(new_face.T)).to(
            face_dtype_for(face_t.dtype, len(new_pos)))
        for key in MESH_FIELDS:
            if key in data:  # stale: they described the old vertices and faces
                del data[key]
        return data

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}(num_vertices={self.num_vertices}, "
                f"iterations={self.iterations}, length_jitter={self.length_jitter}, "
                f"vertex_jitter={self.vertex_jitter}, seed={self.seed}, "
                f"keep_map={self.keep_map}, on_failure={self.on_failure!r}, "
                f"fallback={self.fallback})")


def _carried_labels(labels: np.ndarray, pos: np.ndarray, face: np.ndarray,
                    new_pos: np.ndarray, unlabelled) -> np.ndarray:
    """``[N']``: the label of each new vertex's closest point on ``(pos, face)``;
    ``-1`` where the closest point lies on a face flagged in ``unlabelled``
    (``[F]`` bool tensor, or None) and no unflagged face is as near (a vertex
    on the rim of a cap keeps the label of the surface it also lies on)."""
    points, fi, bary = closest_points(pos, face, new_pos)
    out = carry_labels(labels, face, fi, bary)
    if unlabelled is None:
        return out
    flags = unlabelled.detach().cpu().numpy().astype(bool).reshape(-1)
    if len(flags) != len(face):
        raise ValueError(f"data.face_unlabelled has {len(flags)} entries for {len(face)} faces")
    near_cap = np.flatnonzero(flags[fi])
    if not len(near_cap):
        return out
    recorded = np.flatnonzero(~flags)
    if not len(recorded):
        out[near_cap] = -1
        return out
    query, on_cap = new_pos[near_cap], points[near_cap]
    on_rest, rest_fi, rest_bary = closest_points(pos, face[recorded], query)
    tol = 1e-9 * float(np.linalg.norm(pos.max(axis=0) - pos.min(axis=0)))
    rest = (np.linalg.norm(on_rest - query, axis=1)
            <= np.linalg.norm(on_cap - query, axis=1) + tol)
    out[near_cap[rest]] = carry_labels(labels, face[recorded], rest_fi[rest], rest_bary[rest])
    out[near_cap[~rest]] = -1
    return out


def to_original_vertices(values: torch.Tensor, orig_index: torch.Tensor,
                         orig_bary: torch.Tensor) -> torch.Tensor:
    """Per-vertex ``values [N', ...]`` on a remesh, interpolated (barycentric) at the
    original vertices: ``[N, ...]``, from ``orig_index [3, N]`` and
    ``orig_bary [N, 3]`` written by :class:`RemeshTransform` (works on a batch)."""
    w = orig_bary.to(values.dtype)
    shape = (-1,) + (1,) * (values.dim() - 1)
    out = w[:, 0].reshape(shape) * values[orig_index[0]]
    for c in (1, 2):
        out = out + w[:, c].reshape(shape) * values[orig_index[c]]
    return out
