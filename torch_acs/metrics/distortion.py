r"""How torn a point-to-point map is, without ground truth.

A correct map between two poses of a body is close to an isometry, so the
two ends of a short edge of the query mesh land close together on the
reference.  Where a map swaps two parts (a left leg matched to the right one
over part of its length, a torso matched back to front) the edges along the
seam jump across the reference.  :func:`tear_fraction` counts those edges:

.. math::
    \tau = \frac{1}{|E|} \#\Big\{ (i, j) \in E :
    \frac{\lVert r_{\pi(i)} - r_{\pi(j)} \rVert}{\lVert p_i - p_j \rVert}
    > c \cdot \operatorname{median}_{E} \frac{\lVert r_{\pi(k)} - r_{\pi(l)} \rVert}
    {\lVert p_k - p_l \rVert} \Big\},

with :math:`p` the query's and :math:`r` the reference's vertex positions,
:math:`\pi` the map and :math:`c` the ``factor``.  Dividing by the median
makes it independent of the two meshes' scales and resolutions.  It compares
candidate maps *of one shape* (lower is better); across shapes it mostly
measures the pose and the triangulation.
"""
from __future__ import annotations

from typing import Union

import numpy as np
import torch

from torch_acs.geometry.mesh import face_rows, mesh_edges
from torch_acs.utils.arrays import as_numpy

ArrayLike = Union[np.ndarray, torch.Tensor]


def tear_fraction(pos: ArrayLike, face: ArrayLike, ref_pos: ArrayLike, pred: ArrayLike,
                  factor: float = 10.0) -> float:
    """The fraction of the edges of the mesh ``(pos [N, 3], face)`` whose image
    under the map ``pred [N]`` (indices of ``ref_pos [M, 3]``) is stretched more
    than ``factor`` times the median stretch (see the module docstring).

    ``face`` is ``[F, 3]`` or PyG's ``[3, F]``.  Edges of zero length are
    left out; if most edges collapse to one reference vertex (median stretch
    0), every edge that does not counts as torn.  Raises :class:`ValueError` for a map of the wrong length, indices
    outside the reference, or a mesh without edges.
    """
    pos, ref_pos = as_numpy(pos, np.float64), as_numpy(ref_pos, np.float64)
    face, pred = face_rows(face), as_numpy(pred, np.int64).ravel()
    if len(face) == 0:
        raise ValueError(f"face must be a non-empty [F, 3] array, got shape {face.shape}")
    if len(pred) != len(pos):
        raise ValueError(f"the map has {len(pred)} entries for {len(pos)} vertices")
    if pred.min() < 0 or pred.max() >= len(ref_pos):
        raise ValueError(f"the map points outside the reference's {len(ref_pos)} vertices")
    if not factor > 0:
        raise ValueError(f"factor must be positive, got {factor}")
    edges = mesh_edges(face, len(pos))[0]
    length = np.linalg.norm(pos[edges[:, 0]] - pos[edges[:, 1]], axis=1)
    edges, length = edges[length > 0], length[length > 0]
    if len(edges) == 0:
        raise ValueError("the mesh has no edge of positive length")
    image = np.linalg.norm(ref_pos[pred[edges[:, 0]]] - ref_pos[pred[edges[:, 1]]], axis=1)
    stretch = image / length
    median = float(np.median(stretch))
    if median == 0:  # most edges collapse to a point: count every edge that does not
        return float(np.mean(stretch > 0))
    return float(np.mean(stretch > factor * median))
