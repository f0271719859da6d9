"""``read_mesh``: one entry point for ``.off``, ``.obj``, ``.ply`` and ``.stl`` files.

Why own readers and no library: both well-kept candidates were tried on
small hand-written files (meshio 5.3.5, trimesh 5.2.5).  meshio's OFF reader
refused ``NOFF``, ``COFF`` and a quad face ("Couldn't read file ... as off"),
accepted an out-of-range face index without a word, and reported a
truncated file as a numpy reshape error.  trimesh read those variants, but
took a truncated OFF (two faces declared, one present) silently, failed on
an empty file with "not enough values to unpack", and by default
(``process=True``) merges and reorders vertices, which would silently break
per-vertex correspondence labels; its ``load`` also returns a ``Trimesh``,
``PointCloud`` or ``Scene`` depending on the file.  Since correspondence
labels are per vertex and in file order, the readers must keep every
vertex in order and say exactly what is wrong with a file, and the three
formats needed here are small, the package keeps its own numpy readers
(:mod:`torch_acs.io.off`, :mod:`~torch_acs.io.obj`, :mod:`~torch_acs.io.ply`)
and no new dependency.  STL (:mod:`~torch_acs.io.stl`, binary and ASCII), the
usual format of scans and printed parts, was added later in the same way.
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Callable, Dict, Optional, Tuple

import numpy as np
import torch
from torch_geometric.data import Data

from torch_acs.geometry.validation import MeshWarning
from torch_acs.io.common import (MeshFormatError, PathLike, _first, check_positions,
                                 polygons_to_triangles)
from torch_acs.io.obj import read_obj_polygons
from torch_acs.io.off import read_off_polygons
from torch_acs.io.ply import read_ply_polygons
from torch_acs.io.stl import read_stl_polygons
from torch_acs.utils.files import caller_stacklevel

#: Readers by (lower-case) file extension.
READERS: Dict[str, Callable[[PathLike], Tuple[np.ndarray, np.ndarray, np.ndarray]]] = {
    '.off': read_off_polygons,
    '.obj': read_obj_polygons,
    '.ply': read_ply_polygons,
    '.stl': read_stl_polygons,
}
MESH_EXTENSIONS = tuple(READERS)


def read_mesh(path: PathLike, allow_point_cloud: bool = False, polygons: str = 'quads',
              degenerate: str = 'error', format: Optional[str] = None,
              dtype: torch.dtype = torch.float32) -> Data:
    r"""Read a triangle mesh from an ``.off``, ``.obj``, ``.ply`` or ``.stl`` file.

    Vertices keep their order in the file (nothing is merged or dropped), so
    per-vertex labels stay valid; STL, which has no shared vertices, is the
    exception (below).

    * OFF: ASCII; ``OFF``, ``NOFF``, ``COFF``, ``CNOFF``, ``STOFF`` … (extra
      vertex columns ignored), per-face colour columns ignored, ``#``
      comments; one record per line; ModelNet's ``OFF4 2 0`` (keyword fused
      with the vertex count). See :mod:`torch_acs.io.off`.
    * OBJ: ``v`` and ``f`` (``a``, ``a/t``, ``a//n``, ``a/t/n``, negative
      indices); all faces of all groups in one mesh. See :mod:`torch_acs.io.obj`.
    * PLY: ASCII, binary little- or big-endian, any extra properties or
      elements. See :mod:`torch_acs.io.ply`.
    * STL: binary (bytes after the declared triangles ignored with a
      :class:`~torch_acs.geometry.validation.MeshWarning`) or ASCII (solid
      names are free text). Every triangle stores its own corners; corners
      with equal coordinates become one vertex, numbered in the order of
      their first appearance (per-vertex labels of an STL file refer to that
      numbering). See :mod:`torch_acs.io.stl`.

    Polygons (the same rule for every format): triangles are kept as they
    are; a quad ``[a, b, c, d]`` becomes ``[a, b, c], [a, c, d]`` (fan from
    its first vertex); a face with more than 4 vertices is an error unless
    ``polygons='fan'`` (fan from the first vertex, for convex planar
    polygons); ``polygons='error'`` accepts triangles only.  A degenerate
    face (fewer than 3 vertices, or a vertex index repeated) is an error
    unless ``degenerate='drop'``.

    Args:
        path (str or Path): The file; its extension picks the format
            (case-insensitive) unless ``format`` is given.
        allow_point_cloud (bool): Accept a file with vertices but no faces and
            return ``face`` of shape ``[3, 0]``. (default: :obj:`False`: raise)
        polygons (str): ``'quads'``, ``'fan'`` or ``'error'``, see above.
            (default: ``'quads'``)
        degenerate (str): ``'error'`` or ``'drop'``. (default: ``'error'``)
        format (str, optional): ``'off'``, ``'obj'``, ``'ply'`` or ``'stl'`` to
            override the extension.
        dtype (torch.dtype): ``torch.float32`` or ``torch.float64``, the dtype
            of ``pos``. Coordinates are parsed in float64; float32 keeps about
            7 significant digits, so a scan far from the origin (georeferenced
            coordinates in metres, say) loses its detail: when float32
            rounding moves a vertex by more than :data:`FLOAT32_ROUNDING`
            of the bounding-box diagonal a
            :class:`~torch_acs.geometry.validation.MeshWarning` says so and
            names ``dtype=torch.float64``. (default: ``torch.float32``)

    Returns:
        :class:`~torch_geometric.data.Data` with ``pos [N, 3]`` of ``dtype`` and
        ``face [3, F]`` int64 (0-based).

    Raises:
        MeshFormatError: (a :class:`ValueError`) naming the file and the
            problem: unknown extension, empty or truncated file, malformed
            record, index out of range, non-finite coordinates (or ones
            beyond the float32 range of ``pos``), faces with
            too many vertices or degenerate faces (per the rules above), or
            no faces without ``allow_point_cloud``.
        FileNotFoundError: when ``path`` does not exist.
    """
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f'dtype must be torch.float32 or torch.float64, got {dtype}')
    path = Path(path).expanduser()
    suffix = ('.' + format.lower().lstrip('.')) if format is not None else path.suffix.lower()
    if suffix not in READERS:
        raise MeshFormatError(path, f'unknown mesh file extension {suffix or "(none)"!r}; '
                              f'read_mesh reads {", ".join(MESH_EXTENSIONS)}')
    if not path.is_file():
        raise FileNotFoundError(f'{path}: no such mesh file')
    pos, sizes, flat = READERS[suffix](path)
    pos = check_positions(path, pos)
    if dtype == torch.float32:
        pos = _float32_positions(path, pos)
    if len(pos) == 0:
        raise MeshFormatError(path, 'no vertices')
    face = polygons_to_triangles(path, sizes, flat, len(pos), polygons, degenerate)
    if len(face) == 0 and not allow_point_cloud:
        what = 'no faces' if len(sizes) == 0 else 'no faces left after dropping degenerate ones'
        raise MeshFormatError(path, f'{what} ({len(pos)} vertices): a point cloud, not a '
                              f'triangle mesh; pass allow_point_cloud=True to read it anyway')
    return Data(pos=torch.from_numpy(pos),
                face=torch.from_numpy(np.ascontiguousarray(face.T, dtype=np.int64)))


#: Largest float32 rounding of a vertex, as a fraction of the bounding-box
#: diagonal, that :func:`read_mesh` takes without a warning. A body at the
#: origin rounds by about 3e-8 of its size; one 10 km from it (in metres) by 1e-4.
FLOAT32_ROUNDING = 1e-5


def _float32_positions(path: PathLike, pos: np.ndarray) -> np.ndarray:
    """``pos`` as float32; a coordinate beyond the float32 range (``|x| >
    3.4e38``, which would become ``inf``) is a :class:`MeshFormatError` naming
    the vertices, a rounding above :data:`FLOAT32_ROUNDING` a warning."""
    with np.errstate(over='ignore'):
        out = pos.astype(np.float32)
    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise MeshFormatError(path, f'{rows.size} vertex(es) with coordinates beyond the float32 '
                              f'range of read_mesh\'s pos (|x| > {np.finfo(np.float32).max:.4g}), '
                              f'0-based vertex numbers {_first(rows)}; pass dtype=torch.float64')
    if len(pos):
        moved = float(np.abs(out.astype(np.float64) - pos).max())
        diagonal = float(np.linalg.norm(pos.max(axis=0) - pos.min(axis=0)))
        if moved > FLOAT32_ROUNDING * diagonal and diagonal > 0:  # one point has no size
            warnings.warn(f'{path}: float32 rounds the coordinates by up to {moved:.3g} '
                          f'({moved / diagonal:.2g} of the '
                          f'bounding-box diagonal {diagonal:.4g}): the mesh lies far from the '
                          f'origin for its size; read it with dtype=torch.float64 (or move it '
                          f'to the origin first)', MeshWarning,
                          stacklevel=caller_stacklevel())
    return out
