"""Simulated partial scans of closed training meshes (augmentation)."""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch
from torch_geometric.data import Data
from torch_geometric.transforms import BaseTransform

from ..geometry.holes import repaired_surface
from ..geometry.mesh import face_areas, without_unused_vertices
from ..geometry.scans import scanned_faces, view_directions
from .remesh import MESH_FIELDS
from .mesh_data import checked_mesh_tensors, face_dtype_for, mesh_arrays

__all__ = ["SimulatedScan"]


class SimulatedScan(BaseTransform):
    r"""Replaces a closed mesh by what a depth scanner records of it from
    :obj:`num_views` orthographic views spaced evenly about the vertical axis
    (:func:`~torch_acs.geometry.scans.scanned_faces`), the first at a random
    turn, then repairs it as :meth:`torch_acs.pretrained.CorrespondenceModel.predict`
    repairs a user's scan (:func:`~torch_acs.geometry.holes.repaired_surface`:
    pieces under :obj:`min_piece_area` of the largest one's area left out,
    holes touching at a vertex joined, the holes up to
    :obj:`max_hole_perimeter` closed by ear clipping).

    A network trained only on closed bodies maps a single-view scan at
    chance level (README, "Holes, partial scans and debris"); training shapes
    so cut teach it the partial case.

    Writes :obj:`data.pos` :math:`[N', 3]` (the recorded vertices, in their
    order), :obj:`data.face` :math:`[3, F']` (the recorded faces, then the
    caps), :obj:`data.y` :math:`[N']` (if the input had a per-vertex
    :obj:`y`: its labels on the recorded vertices, ``-1`` on the centre of a
    hole closed by a fan) and
    :obj:`data.face_unlabelled` :math:`[F']` (bool: the caps), which
    :class:`~torch_acs.transforms.RemeshTransform` reads to mark the new
    vertices on the caps unlabelled (``-1``: left out of loss and metric).
    Fields that described the old vertices (:obj:`x`, :obj:`edge_index`,
    :obj:`normal`, the ALBO operators, ...) are dropped: apply it first.

    Args:
        num_views (int, optional): Views per scan. (default: :obj:`1`)
        up (int, optional): The vertical axis (0, 1, 2 for x, y, z).
            (default: :obj:`1`, +y as in FAUST and SCAPE)
        cell (float, optional): Pixel size of the views' depth buffer, over
            :math:`\sqrt{\text{area}}` of the mesh. (default: :obj:`0.002`,
            about 2.5 mm on a body)
        tolerance (float, optional): How far behind the nearest surface of
            its pixel a vertex is still seen, over :math:`\sqrt{\text{area}}`.
            (default: :obj:`0.012`, about 1.5 cm on a body)
        min_piece_area (float, optional): See
            :func:`~torch_acs.geometry.holes.repaired_surface` (:obj:`None`:
            keep every piece). (default: :obj:`0.1`)
        max_hole_perimeter (float, optional): The holes whose rim is at most
            this times :math:`\sqrt{\text{area}}` long are closed, the longer
            stay open (:obj:`None`: none closed); use the value the model
            will be run with. (default: :obj:`inf`, every hole, as the
            shipped model)
        seed (int, optional): Seed of the generator of the first view's turn,
            drawn anew on every call. (default: :obj:`None`, fresh entropy)
    """

    def __init__(self, num_views: int = 1, up: int = 1, cell: float = 0.002,
                 tolerance: float = 0.012, min_piece_area: Optional[float] = 0.1,
                 max_hole_perimeter: Optional[float] = float("inf"),
                 seed: Optional[int] = None):
        if int(num_views) != num_views or num_views < 1:
            raise ValueError(f"num_views must be a positive integer (got {num_views!r})")
        if up not in (0, 1, 2):
            raise ValueError(f"up must be 0, 1 or 2 (got {up!r})")
        if not (cell > 0 and tolerance >= 0):
            raise ValueError(f"cell must be > 0 and tolerance >= 0 (got {cell!r}, "
                             f"{tolerance!r})")
        self.num_views = int(num_views)
        self.up = up
        self.cell = float(cell)
        self.tolerance = float(tolerance)
        self.min_piece_area = min_piece_area
        self.max_hole_perimeter = max_hole_perimeter
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def forward(self, data: Data) -> Data:
        pos_t, face_t = checked_mesh_tensors(data, "SimulatedScan", "surface to scan")
        pos, face = mesh_arrays(pos_t, face_t)
        root_area = float(np.sqrt(face_areas(pos, face).sum()))
        if not np.isfinite(root_area) or root_area == 0:
            raise ValueError(f"SimulatedScan: the mesh's area is {root_area ** 2!r}")
        tri = pos[face]
        volume = float(np.einsum("fd,fd->f", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum())
        if not volume > 0:
            raise ValueError(f"SimulatedScan needs a closed, outward-wound mesh: its signed "
                             f"volume is {volume / 6:.3g} (wound inward?)")
        turn = float(self._rng.uniform(0.0, 2.0 * np.pi))
        seen = scanned_faces(pos, face, view_directions(self.num_views, turn, self.up),
                             self.cell * root_area, self.tolerance * root_area)
        if not seen.any():
            raise ValueError("SimulatedScan: no face of the mesh faces any view")
        part_pos, part_face, kept = without_unused_vertices(pos, face[seen])
        out = repaired_surface(part_pos, part_face, self.min_piece_area,
                               self.max_hole_perimeter, "ears")
        new_pos, new_face, kept2 = without_unused_vertices(out.pos, out.face)
        # a hole with no ear triangulation gets a fan: its centre is a new vertex
        index = np.where(kept2 < len(kept), kept[np.minimum(kept2, len(kept) - 1)], -1)
        y = getattr(data, "y", None)
        num_nodes = data.num_nodes
        for key in MESH_FIELDS + ("orig_index", "orig_bary", "orig_num_nodes"):
            if key in data:
                del data[key]
        if isinstance(y, torch.Tensor) and y.dim() >= 1 and y.size(0) == num_nodes:
            labels = y[torch.from_numpy(np.maximum(index, 0))]
            labels[torch.from_numpy(index < 0)] = -1
            data.y = labels
        data.pos = torch.from_numpy(new_pos).to(pos_t.dtype)
        data.face = torch.from_numpy(np.ascontiguousarray(new_face.T)).to(
            face_dtype_for(face_t.dtype, len(new_pos)))
        data.face_unlabelled = torch.from_numpy(out.capped.copy())
        return data

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}(num_views={self.num_views}, up={self.up}, "
                f"cell={self.cell}, tolerance={self.tolerance}, "
                f"min_piece_area={self.min_piece_area}, "
                f"max_hole_perimeter={self.max_hole_perimeter}, seed={self.seed})")
