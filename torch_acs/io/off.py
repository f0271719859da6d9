"""ASCII Object File Format (``.off``) in numpy.

Layout (Geomview's): an optional keyword ``[ST][C][N]OFF`` (texture
coordinates, colours, normals after each vertex's x y z), a line
``num_vertices num_faces [num_edges]`` (it may also follow the keyword on the
same line), one vertex per line (x y z first, further columns ignored), then
one face per line: ``k i_1 ... i_k`` with 0-based indices, optionally followed
by a colour (ignored).  ``#`` starts a comment.  Lines end at ``\\n``,
``\\r\\n`` or ``\\r``; a leading UTF-8 byte-order mark is skipped.  The plain
keyword fused with the vertex count, ``OFF4 2 0`` for ``OFF`` / ``4 2 0`` (a
defect of many ModelNet files), is read as such.  Not supported, with an error
saying so: ``4OFF``/``nOFF`` (other dimensions) and binary OFF.
"""
from __future__ import annotations

import re
from typing import List, Optional, Tuple

import numpy as np

from torch_acs.io.common import (MeshFormatError, PathLike, check_plain_numbers, index_array,
                                 split_lines, strip_bom)

_KEYWORD = re.compile(r'^(ST)?(C)?(N)?(4)?(n)?OFF$')
#: ``OFF`` run into the vertex count (``OFF4 2 0``), as in many ModelNet files.
_FUSED = re.compile(r'^OFF(\d+)$')


def _data_lines(path: PathLike, raw: bytes) -> List[str]:
    # Lines are split as bytes (see split_lines), comments cut off, and only then
    # decoded: comments may be in any encoding, data must be ASCII.
    raw = strip_bom(raw)
    lines = split_lines(raw)
    if b'#' in raw:
        lines = [line.split(b'#', 1)[0] for line in lines]
    lines = [line for line in (raw_line.strip().decode('latin-1') for raw_line in lines) if line]
    for number, line in enumerate(lines):
        if not line.isascii():
            raise MeshFormatError(path, f'not an ASCII OFF file (non-ASCII bytes outside '
                                  f'comments in data line {number + 1}; binary OFF is not '
                                  f'supported)')
        check_plain_numbers(path, line, f'data line {number + 1}')
    return lines


def _table(lines: List[str], dtype) -> Optional[np.ndarray]:
    """``lines`` as a 2-D array when every line has the same number of
    tokens of ``dtype`` (numpy's C parser, ~20x faster than splitting in
    Python), else :obj:`None`."""
    if not lines:
        return None
    try:
        return np.loadtxt(lines, dtype=dtype, ndmin=2, comments=None)
    except ValueError:
        return None


def read_off_polygons(path: PathLike) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(pos [N, 3] float64, sizes [F], flat [sum(sizes)])``: the vertices and
    the faces as polygon sizes and concatenated 0-based indices."""
    with open(path, 'rb') as stream:
        lines = _data_lines(path, stream.read())
    if not lines:
        raise MeshFormatError(path, 'empty file (no OFF header)')
    first = lines[0].split()
    cursor = 1
    fused = _FUSED.match(first[0])
    if fused:
        first = ['OFF', fused.group(1)] + first[1:]
    match = _KEYWORD.match(first[0])
    if match:
        if match.group(4) or match.group(5):
            raise MeshFormatError(path, f'{first[0]!r}: only 3-D OFF is supported')
        counts = first[1:]
        if counts and counts[0].upper() == 'BINARY':
            raise MeshFormatError(path, 'binary OFF is not supported')
        if not counts:
            if len(lines) < 2:
                raise MeshFormatError(path, 'truncated: the header has no vertex/face counts')
            counts, cursor = lines[1].split(), 2
    elif first[0].lstrip('+-').isdigit():
        counts = first  # the keyword is optional
    else:
        raise MeshFormatError(path, f'not an OFF file (starts with {first[0][:20]!r})')
    try:
        num_vertices, num_faces = int(counts[0]), int(counts[1])
    except (IndexError, ValueError):
        raise MeshFormatError(path, f'bad OFF counts line {" ".join(counts)[:60]!r} (expected '
                              f'"num_vertices num_faces num_edges")') from None
    if num_vertices < 0 or num_faces < 0:
        raise MeshFormatError(path, f'negative counts {num_vertices} {num_faces}')
    end = cursor + num_vertices + num_faces
    if len(lines) < end:
        held = len(lines) - cursor
        raise MeshFormatError(path, f'truncated: the header declares {num_vertices} vertices and '
                              f'{num_faces} faces, the file holds only {max(held, 0)} data lines')
    if len(lines) > end:
        raise MeshFormatError(path, f'{len(lines) - end} data line(s) after the {num_vertices} '
                              f'vertices and {num_faces} faces the header declares (wrong counts?)')

    vertex_lines, face_lines = lines[cursor:cursor + num_vertices], lines[cursor + num_vertices:end]
    table = _table(vertex_lines, np.float64)
    if table is not None and table.shape[1] >= 3:
        pos = table[:, :3]
    else:
        pos = _slow_vertices(path, vertex_lines)
    table = _table(face_lines, np.int64)
    if table is not None and np.all(table[:, 0] == table[0, 0]) \
            and 0 <= table[0, 0] < table.shape[1]:
        width = int(table[0, 0]) + 1
        return pos, table[:, 0].copy(), table[:, 1:width].ravel()
    return (pos, *_slow_faces(path, face_lines))


def _slow_vertices(path: PathLike, lines: List[str]) -> np.ndarray:
    rows = [line.split() for line in lines]
    if any(len(row) < 3 for row in rows):
        k = next(i for i, row in enumerate(rows) if len(row) < 3)
        raise MeshFormatError(path, f'vertex {k} has fewer than 3 coordinates')
    try:
        return np.array([row[:3] for row in rows], dtype=np.float64).reshape(-1, 3)
    except ValueError:
        raise MeshFormatError(path, 'a vertex line holds something other than numbers') from None


def _slow_faces(path: PathLike, lines: List[str]) -> Tuple[np.ndarray, np.ndarray]:
    """Faces of mixed sizes, or with colours that are not integers."""
    rows = [line.split() for line in lines]
    try:
        sizes = np.array([row[0] for row in rows], dtype=np.int64)
    except ValueError:
        raise MeshFormatError(path, 'a face line does not start with its vertex count') from None
    except OverflowError:
        raise MeshFormatError(path, 'a face declares a vertex count beyond the 64-bit integer '
                              'range') from None
    if np.any(sizes < 0):
        raise MeshFormatError(path, f'face {int(np.flatnonzero(sizes < 0)[0])} has a negative '
                              f'vertex count')
    lengths = np.fromiter((len(row) for row in rows), dtype=np.int64, count=len(rows))
    short = np.flatnonzero(lengths < sizes + 1)
    if short.size:
        k = int(short[0])
        hint = ' (truncated file?)' if k == len(rows) - 1 else ''
        raise MeshFormatError(path, f'face {k} declares {sizes[k]} vertices but lists '
                              f'{lengths[k] - 1}{hint}')
    try:
        if sizes.size and np.all(sizes == sizes[0]):  # one polygon size: one array
            width = int(sizes[0]) + 1
            flat = index_array(path, [row[1:width] for row in rows], ' in a face line').ravel()
        else:
            flat = index_array(path, [v for row, n in zip(rows, sizes) for v in row[1:1 + n]],
                               ' in a face line')
    except MeshFormatError:
        raise
    except ValueError:
        raise MeshFormatError(path, 'a face holds a vertex index that is not an integer') from None
    return sizes, flat
