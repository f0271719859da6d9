r"""SHOT descriptors as a PyG transform writing :obj:`data.x`
(see :mod:`torch_acs.geometry.shot`)."""
from __future__ import annotations

import numpy as np
from torch_geometric.data import Data
from torch_geometric.transforms import BaseTransform

from ..geometry.mesh import face_areas, vertex_normals
from ..geometry.shot import DEFAULT_RELATIVE_RADIUS, SHOT_DIM, shot_descriptors
from .mesh_data import checked_mesh_tensors, mesh_arrays, write_features

__all__ = ["SHOTTransform"]


class SHOTTransform(BaseTransform):
    r"""Writes :obj:`data.x` :math:`[N, 352]` (float32): the SHOT descriptor
    (Tombari, Salti, Di Stefano, ECCV 2010) of every vertex of the mesh
    :obj:`data.pos` :math:`[N, 3]`, :obj:`data.face` :math:`[3, F]`, computed by
    :func:`~torch_acs.geometry.shot.shot_descriptors` with area-weighted vertex
    normals.

    Each row has unit Euclidean norm, except the zero rows of vertices with
    fewer than :obj:`min_neighbors` neighbours within the radius (or whose
    neighbours all coincide with them). With :obj:`cat=True` the descriptors
    are appended to an existing :obj:`data.x`.

    Args:
        radius (float, optional): Support radius. With :obj:`relative=True` a
            fraction of :math:`\sqrt{\text{surface area}}` (so the descriptor
            does not depend on the shape's scale; the default 0.05 is about
            6.7 cm and some 160 neighbours on a FAUST body), else absolute, in
            the units of :obj:`data.pos`. (default: :obj:`0.05`)
        relative (bool, optional): Whether :obj:`radius` is relative.
            (default: :obj:`True`)
        min_neighbors (int, optional): Fewer neighbours give a zero row.
            (default: :obj:`5`)
        cat (bool, optional): Append to :obj:`data.x`. (default: :obj:`False`)
    """

    def __init__(self, radius: float = DEFAULT_RELATIVE_RADIUS, relative: bool = True,
                 min_neighbors: int = 5, cat: bool = False):
        if not np.isfinite(radius) or radius <= 0:
            raise ValueError(f"radius must be a positive number (got {radius})")
        if int(min_neighbors) != min_neighbors or min_neighbors < 1:
            raise ValueError(f"min_neighbors must be an integer >= 1 (got {min_neighbors})")
        self.radius = float(radius)
        self.relative = bool(relative)
        self.min_neighbors = int(min_neighbors)
        self.cat = bool(cat)

    @property
    def num_features(self) -> int:
        """Columns written: 352."""
        return SHOT_DIM

    def support_radius(self, pos: np.ndarray, face: np.ndarray) -> float:
        """The absolute radius used on the mesh ``(pos [N, 3], face [F, 3])``."""
        if not self.relative:
            return self.radius
        return self.radius * float(np.sqrt(face_areas(pos, face).sum()))

    def compute(self, pos: np.ndarray, face: np.ndarray) -> np.ndarray:
        """The descriptors of ``(pos [N, 3], face [F, 3])`` (numpy), ``[N, 352]`` float64."""
        radius = self.support_radius(pos, face)
        if not radius > 0:
            raise ValueError("SHOTTransform: the mesh has zero area, so a relative radius "
                             "is zero; use relative=False")
        return shot_descriptors(pos, vertex_normals(pos, face), radius,
                                min_neighbors=self.min_neighbors)

    def forward(self, data: Data) -> Data:
        pos, face = checked_mesh_tensors(data, "SHOTTransform", "vertex normals")
        return write_features(data, self.compute(*mesh_arrays(pos, face)), self.cat, pos.device)

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}(radius={self.radius:g}, relative={self.relative}, "
                f"min_neighbors={self.min_neighbors}, cat={self.cat})")
