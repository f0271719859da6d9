"""What a depth scanner records of a closed mesh: the faces seen from given views.

Shapes: ``pos [N, 3]`` float, ``face [F, 3]`` int, outward wound.

A view is orthographic, along ``-direction`` (``direction`` points from the
body to the camera).  A face is recorded if it faces the camera and its three
vertices are unoccluded: no point of the surface in the same pixel lies more
than ``tolerance`` nearer to the camera.  Partial scans made this way have
what real ones have: one long rim for a single view, slits at grazing angles
and small holes where the body hides itself for several.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["visible_faces", "scanned_faces", "view_directions"]

#: At most this many surface points per face for the depth buffer (a face
#: longer than ``MAX_SPLITS * cell / 2`` is sampled more coarsely).
MAX_SPLITS = 256


def _view_frame(direction) -> np.ndarray:
    """``[3, 3]``: columns image x, image y, depth (towards the camera)."""
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    length = np.linalg.norm(d)
    if not np.isfinite(length) or length == 0:
        raise ValueError(f"direction must be a finite non-zero 3-vector, got {direction!r}")
    d = d / length
    u = np.cross(d, [0.0, 1.0, 0.0] if abs(d[1]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(d, u), d], axis=1)


def _surface_points(tri: np.ndarray, spacing: float) -> np.ndarray:
    """``[P, 3]``: points on every triangle of ``tri [F, 3, 3]``, no two
    neighbours farther apart than ``spacing`` (up to :data:`MAX_SPLITS`
    splits of an edge), the corners included."""
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    splits = np.clip(np.ceil(longest / spacing), 1, MAX_SPLITS).astype(np.int64)
    points = []
    for n in np.unique(splits):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        inside = i + j <= n
        bary = np.stack([i[inside], j[inside], n - i[inside] - j[inside]], axis=1) / n
        points.append(np.einsum("sc,fcd->fsd", bary, tri[splits == n]).reshape(-1, 3))
    return np.concatenate(points)


def visible_faces(pos: np.ndarray, face: np.ndarray, direction, cell: float = 0.0025,
                  tolerance: float = 0.015) -> np.ndarray:
    """``[F]`` bool: the faces one orthographic view along ``-direction``
    records (module docstring); ``cell``: the depth buffer's pixel size,
    ``tolerance``: the depth by which a vertex may lie behind the nearest
    surface point of its pixel and still be seen (both in the mesh's units;
    the defaults suit bodies in metres)."""
    if not (cell > 0 and tolerance >= 0):
        raise ValueError(f"cell must be > 0 and tolerance >= 0, got {cell!r}, {tolerance!r}")
    pos = np.asarray(pos, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64).reshape(-1, 3)
    if len(face) == 0:
        return np.zeros(0, dtype=bool)
    local = pos @ _view_frame(direction)
    tri = local[face]                                          # [F, 3, 3]
    points = _surface_points(tri, cell / 2)
    lo = local[:, :2].min(axis=0)
    shape = np.ceil((local[:, :2].max(axis=0) - lo) / cell).astype(np.int64) + 1

    def pixel(xy):
        ij = np.clip(((xy - lo) / cell).astype(np.int64), 0, shape - 1)
        return ij[:, 0] * shape[1] + ij[:, 1]

    nearest = np.full(int(shape.prod()), -np.inf)
    np.maximum.at(nearest, pixel(points[:, :2]), points[:, 2])
    seen = local[:, 2] >= nearest[pixel(local[:, :2])] - tolerance
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return (normal[:, 2] > 0) & seen[face].all(axis=1)


def view_directions(num_views: int, first_turn: float = 0.0, up: int = 1) -> np.ndarray:
    """``[V, 3]``: ``num_views`` horizontal directions evenly spaced about the
    axis ``up`` (0, 1, 2: x, y, z), the first turned by ``first_turn`` radians
    from the axis after ``up`` (+z for +y up)."""
    if num_views < 1 or up not in (0, 1, 2):
        raise ValueError(f"num_views must be >= 1 and up one of 0, 1, 2, got {num_views!r}, "
                         f"{up!r}")
    turn = first_turn + 2 * np.pi * np.arange(num_views) / num_views
    out = np.zeros((num_views, 3))
    out[:, (up + 2) % 3] = np.sin(turn)
    out[:, (up + 1) % 3] = np.cos(turn)
    return out


def scanned_faces(pos: np.ndarray, face: np.ndarray, directions: Sequence,
                  cell: float = 0.0025, tolerance: float = 0.015) -> np.ndarray:
    """``[F]`` bool: the faces recorded by at least one of the views along
    ``-directions [V, 3]`` (:func:`visible_faces` of each)."""
    seen = np.zeros(len(np.asarray(face).reshape(-1, 3)), dtype=bool)
    for direction in np.asarray(directions, dtype=np.float64).reshape(-1, 3):
        seen |= visible_faces(pos, face, direction, cell, tolerance)
    return seen
