"""Wavefront ``.obj`` geometry (vertices and faces) in numpy.

Read: ``v x y z [w] [r g b]`` (x y z kept), ``f`` records whose entries are
``a``, ``a/t``, ``a//n`` or ``a/t/n`` (only the vertex index ``a`` is used;
1-based, or negative: ``-1`` is the latest vertex defined *before* that
record), and ``\\`` line continuations.  Lines end at ``\\n``, ``\\r\\n`` or
``\\r`` (not at the other breaks of :meth:`str.splitlines`, such as U+2028,
which may stand in a comment); text is UTF-8 (undecodable bytes are replaced),
a leading byte-order mark is skipped.  Everything else is ignored: ``vt``,
``vn``, ``vp``, lines and points (``l``, ``p``), groups, objects, smoothing,
materials, free-form records, unknown records and comments (``#``).  Every
``f`` of the file goes into one mesh.  OBJ declares no counts, so a cut-off
file is only noticed when the cut leaves an incomplete record (a vertex with
fewer than 3 coordinates, an index that is not a number).
"""
from __future__ import annotations

import re
from typing import Tuple

import numpy as np

from torch_acs.io.common import (MAX_INDEX, MeshFormatError, PathLike, check_plain_numbers,
                                 split_lines, strip_bom)

#: A face entry's vertex index: an optional sign and ASCII digits only.
_INDEX = re.compile(r'[+-]?[0-9]+')


def read_obj_polygons(path: PathLike) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(pos [N, 3] float64, sizes [F], flat [sum(sizes)])``, indices 0-based."""
    with open(path, 'rb') as stream:
        raw = stream.read()
    raw = strip_bom(raw).replace(b'\\\r\n', b' ').replace(b'\\\n', b' ').replace(b'\\\r', b' ')
    vertices, sizes, flat = [], [], []
    for number, line in enumerate(split_lines(raw), start=1):
        if b'#' in line:
            line = line.split(b'#', 1)[0]
        words = line.decode('utf-8', errors='replace').split()
        if not words:
            continue
        tag = words[0]
        if tag == 'v':
            if len(words) < 4:
                raise MeshFormatError(path, f'line {number}: vertex with fewer than 3 '
                                      f'coordinates (truncated file?)')
            check_plain_numbers(path, ' '.join(words[1:4]), f'line {number}: vertex')
            vertices.append(words[1:4])
        elif tag == 'f':
            count = len(vertices)
            face = []
            for entry in words[1:]:
                head = entry.split('/', 1)[0]
                try:
                    if not _INDEX.fullmatch(head):  # int() also takes '1_0', ' 1', Arabic digits
                        raise ValueError(head)
                    index = int(head)
                except ValueError:
                    raise MeshFormatError(path, f'line {number}: face entry {entry!r} has no '
                                          f'integer vertex index') from None
                if index > MAX_INDEX:
                    raise MeshFormatError(path, f'line {number}: vertex index {head[:30]} out of '
                                          f'range (beyond the 64-bit integer range)')
                if index == 0:
                    raise MeshFormatError(path, f'line {number}: vertex index 0 (OBJ indices '
                                          f'start at 1)')
                if index < 0:
                    if -index > count:
                        raise MeshFormatError(path, f'line {number}: relative index {index} '
                                              f'reaches before the first vertex ({count} '
                                              f'defined so far)')
                    index += count
                else:
                    index -= 1
                face.append(index)
            sizes.append(len(face))
            flat.extend(face)
    if not vertices and not sizes:
        raise MeshFormatError(path, 'empty file (no vertices)')
    try:
        pos = np.array(vertices, dtype=np.float64).reshape(-1, 3)
    except ValueError:
        raise MeshFormatError(path, 'a vertex coordinate is not a number') from None
    return pos, np.array(sizes, dtype=np.int64), np.array(flat, dtype=np.int64)
