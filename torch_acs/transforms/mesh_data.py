"""What the mesh transforms share: checks of ``data.pos`` / ``data.face`` before
reading them, their NumPy copies, and writing per-vertex features to ``data.x``."""
from __future__ import annotations

from typing import Tuple

import numpy as np
import torch
from torch import Tensor
from torch_geometric.data import Data


def checked_mesh_tensors(data: Data, who: str, needs: str) -> Tuple[Tensor, Tensor]:
    """``(data.pos [N, 3], data.face [3, F])`` after checks of presence, type,
    dtype and shape, with a message that starts with ``who`` (the transform's
    name) and, for a point cloud or an edge graph, says what it ``needs`` the
    triangles for. Content checks (NaN, index range, repeated vertices) are the
    geometry functions' (:func:`torch_acs.geometry.validation.check_mesh`)."""
    pos, face = getattr(data, "pos", None), getattr(data, "face", None)
    missing = [name for name, value in (("pos", pos), ("face", face)) if value is None]
    if missing:
        raise ValueError(f"{who} needs a triangle mesh: data.pos [N, 3] and data.face [3, F] "
                         f"(missing: {', '.join('data.' + m for m in missing)}); a point cloud "
                         f"or a graph without triangles has no {needs}: mesh it first")
    for name, value in (("pos", pos), ("face", face)):
        if not isinstance(value, torch.Tensor):
            raise TypeError(f"data.{name} must be a torch.Tensor (got {type(value).__name__})")
    if not pos.is_floating_point() or pos.is_complex():
        raise TypeError(f"data.pos must be a floating point tensor (got {pos.dtype})")
    if pos.dim() != 2 or pos.size(1) != 3:
        raise ValueError(f"data.pos must have shape [N, 3] (got {list(pos.shape)})")
    if face.is_floating_point() or face.is_complex() or face.dtype == torch.bool:
        raise TypeError(f"data.face must be an integer tensor of vertex indices "
                        f"(got {face.dtype}); cast with data.face.long()")
    if face.numel() == 0:
        raise ValueError(f"{who} needs a triangle mesh, but data.face is empty (shape "
                         f"{list(face.shape)}); a point cloud has no {needs}: mesh it first "
                         f"(e.g. surface reconstruction)")
    if face.dim() != 2 or face.size(0) != 3:
        hint = ""
        if face.dim() == 2 and face.size(1) == 3:
            hint = "; it looks like [F, 3]: use data.face.t() (PyG's data.face is [3, F])"
            if face.size(0) == 4:
                hint += ", unless these are 3 quads: triangulate them first"
        elif face.dim() == 2 and face.size(0) == 4:
            hint = "; these look like quads: triangulate them first"
        raise ValueError(f"data.face must have shape [3, F] with triangles "
                         f"(got {list(face.shape)}){hint}")
    return pos, face


def face_dtype_for(dtype: torch.dtype, num_nodes: int) -> torch.dtype:
    """``dtype`` (the input's face dtype) where it can number ``num_nodes``
    vertices, else int64: a transform that adds vertices must not wrap uint8
    faces past 255."""
    return dtype if num_nodes - 1 <= torch.iinfo(dtype).max else torch.long


def mesh_arrays(pos: Tensor, face: Tensor) -> Tuple[np.ndarray, np.ndarray]:
    """NumPy copies of checked mesh tensors: positions float64 [N, 3] and faces
    int64 [F, 3]. Positions go through float64 in torch first, since NumPy has
    no bfloat16."""
    return (pos.detach().cpu().double().numpy(),
            face.detach().cpu().long().numpy().T.copy())


def write_features(data: Data, x: np.ndarray, cat: bool, device: torch.device) -> Data:
    """Sets ``data.x`` to the per-vertex features ``x`` [N, C] as float32 on
    ``device``, appended to an existing ``data.x`` (viewed as [N, -1]) where
    ``cat`` is set."""
    x = torch.from_numpy(np.ascontiguousarray(x)).to(device=device, dtype=torch.float32)
    old = getattr(data, "x", None)
    data.x = torch.cat([old.to(x).view(x.size(0), -1), x], dim=1) \
        if cat and old is not None else x
    return data
