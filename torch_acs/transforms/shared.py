r"""The one pre-transform that feeds ACSCNN and every PyG baseline of
:mod:`torch_acs.models.baselines` from the same :class:`~torch_geometric.data.Data`::

    Compose([ALBOTransform(alpha, num_angles, ...),   # albo_index [2, E'], albo_weight [E', H]
             FaceToEdge(remove_faces=False),          # edge_index [2, E] (both directions)
             Cartesian(cat=False),                    # edge_attr [E, 3] in [0, 1]
             Constant(1)])                            # x = ones [N, 1]

ALBOTransform must see ``face`` (hence ``remove_faces=False``); Cartesian needs
``edge_index``.  ACSCNN reads ``x, albo_index, albo_weight``; GCN, ChebNet and
FeaStNet read ``x, edge_index``; SplineCNN and MoNet read ``x, edge_index,
edge_attr`` (Cartesian pseudo-coordinates
:math:`(p_j - p_i) / (2 \max |p_j - p_i|) + 1/2`, normalised per shape as PyG's
``T.Cartesian()``).
"""
from __future__ import annotations

from typing import Optional

import torch_geometric.transforms as T

from .albo import ALBOTransform

__all__ = ["shared_pre_transform"]


def shared_pre_transform(alpha: float = 10.0, num_angles: int = 8, curvature_smoothing: int = 10,
                         directions: str = "robust", cache_dir: Optional[str] = None) -> T.Compose:
    """The pre-transform every model of :func:`torch_acs.models.baselines.build_model`
    reads (see the module docstring).

    Args:
        alpha, num_angles, curvature_smoothing, directions, cache_dir: as
            :class:`~torch_acs.transforms.ALBOTransform`.
    """
    return T.Compose([
        ALBOTransform(alpha=alpha, num_angles=num_angles, curvature_smoothing=curvature_smoothing,
                      directions=directions, cache_dir=cache_dir),
        T.FaceToEdge(remove_faces=False),
        T.Cartesian(cat=False),
        T.Constant(1.0),
    ])
