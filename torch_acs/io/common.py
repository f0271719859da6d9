"""What every mesh reader of :mod:`torch_acs.io` shares: the error type, and
the one place where polygons become triangles and face indices are checked."""
from __future__ import annotations

import os
from typing import List, Union

import numpy as np

PathLike = Union[str, os.PathLike]

#: Accepted values of the ``polygons`` argument of the readers.
POLYGON_RULES = ('error', 'quads', 'fan')
#: Accepted values of the ``degenerate`` argument of the readers.
DEGENERATE_RULES = ('error', 'drop')
#: The UTF-8 byte-order mark some editors write at the start of a text file.
BOM = b'\xef\xbb\xbf'
#: The largest vertex index an ``int64`` array holds.
MAX_INDEX = 2 ** 63 - 1


class MeshFormatError(ValueError):
    """A mesh file that cannot be read as a triangle mesh; the message starts
    with the file's path and says what is wrong (and, where a record is at
    fault, which one)."""

    def __init__(self, path: PathLike, problem: str):
        self.path = os.fspath(path)
        self.problem = problem
        super().__init__(f'{self.path}: {problem}')


def check_plain_numbers(path: PathLike, text, where: str, error=None) -> None:
    """Every whitespace-separated token of ``text`` (str or bytes) must be
    plain ASCII: Python's ``int`` and ``float`` (and numpy's parsers) also read
    ``1_0`` as 10 and, in a str, Arabic-Indic ``\u0661`` as 1, which in a mesh file
    would silently make another number. Raises ``error`` (default
    :class:`MeshFormatError`) naming the token and ``where``."""
    if isinstance(text, bytes):
        text = text.decode('latin-1')
    if '_' in text or not text.isascii():
        bad = next(t for t in text.split() if '_' in t or not t.isascii())
        raise (error or MeshFormatError)(path, f'{where}: {bad[:30]!r} is not a plain ASCII '
                                         f'number')


def strip_bom(raw: bytes) -> bytes:
    """``raw`` without a leading UTF-8 byte-order mark (if any)."""
    return raw[len(BOM):] if raw.startswith(BOM) else raw


def split_lines(raw: bytes) -> List[bytes]:
    """The lines of ``raw`` (without their line breaks), split at ``\\n``,
    ``\\r\\n`` and ``\\r`` only.

    Text files are split as bytes on purpose: :meth:`str.splitlines` also
    breaks at ``\\x0b``, ``\\x0c``, ``\\x1c``-``\\x1e``, U+0085, U+2028 and
    U+2029, characters that may stand in a comment or a name (and U+0085
    decoded as Latin-1 is the second byte of UTF-8 letters such as ``Å``),
    which would make a record of the rest of the line.
    """
    return raw.replace(b'\r\n', b'\n').replace(b'\r', b'\n').split(b'\n')


def index_array(path: PathLike, values, where: str = '', error=None) -> np.ndarray:
    """``values`` (integers, or their decimal strings) as an int64 array; an
    index beyond the int64 range is an ``error`` (default
    :class:`MeshFormatError`: index out of range) naming the file and
    ``where`` (e.g. ``' in a face line'``)."""
    try:
        return np.array(values, dtype=np.int64)
    except OverflowError:
        raise (error or MeshFormatError)(path, f'vertex index out of range (beyond the 64-bit '
                                         f'integer range){where}') from None


def _first(indices: np.ndarray, limit: int = 5) -> str:
    shown = ', '.join(str(int(i)) for i in indices[:limit])
    return f'[{shown}{", ..." if len(indices) > limit else ""}]'


def polygons_to_triangles(path: PathLike, sizes: np.ndarray, flat: np.ndarray, num_vertices: int,
                          polygons: str = 'quads', degenerate: str = 'error') -> np.ndarray:
    """Triangles ``[F', 3]`` int64 from polygons given as their sizes ``[F]``
    and their concatenated 0-based vertex indices ``flat [sizes.sum()]``.

    Rules (the same for every format):

    * indices must lie in ``[0, num_vertices)``, otherwise
      :class:`MeshFormatError` naming the first offending faces;
    * a face is *degenerate* when it has fewer than 3 vertices or repeats a
      vertex index (``[4, 4, 7]``, or a quad ``[0, 1, 2, 2]``); by default
      (``degenerate='error'``) that is a :class:`MeshFormatError` naming the
      faces, with ``degenerate='drop'`` such faces are left out (a face whose
      indices are distinct but whose corners coincide in space is geometry,
      not format, and is kept);
    * ``polygons='quads'`` (default) splits each quad ``[a, b, c, d]`` into
      the fan ``[a, b, c], [a, c, d]`` (the first vertex's diagonal, whatever
      its shape) and rejects faces with more than 4 vertices;
      ``polygons='fan'`` fans every polygon ``[v0, ..., vk]`` into
      ``[v0, v_i, v_{i+1}]``, ``i = 1..k-1`` (right for convex, planar
      polygons only); ``polygons='error'`` accepts triangles only.
    """
    if polygons not in POLYGON_RULES:
        raise ValueError(f'polygons must be one of {POLYGON_RULES}, got {polygons!r}')
    if degenerate not in DEGENERATE_RULES:
        raise ValueError(f'degenerate must be one of {DEGENERATE_RULES}, got {degenerate!r}')
    sizes = np.asarray(sizes, dtype=np.int64)
    flat = np.asarray(flat, dtype=np.int64)
    if sizes.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    face_of = np.repeat(np.arange(sizes.size), sizes)
    bad = (flat < 0) | (flat >= num_vertices)
    if bad.any():
        faces = np.unique(face_of[bad])
        raise MeshFormatError(path, f'vertex index out of range [0, {num_vertices}) in '
                              f'{faces.size} face(s), 0-based face numbers {_first(faces)}, '
                              f'e.g. index {int(flat[bad][0])}')
    # A face repeats a vertex when sorting its indices puts two equal ones side by side.
    order = np.lexsort((flat, face_of))
    ordered = flat[order]
    repeat = (ordered[1:] == ordered[:-1]) & (face_of[order][1:] == face_of[order][:-1])
    is_degenerate = sizes < 3
    is_degenerate[np.unique(face_of[order][1:][repeat])] = True
    if is_degenerate.any():
        faces = np.flatnonzero(is_degenerate)
        if degenerate == 'error':
            raise MeshFormatError(path, f'{faces.size} degenerate face(s) (fewer than 3 vertices '
                                  f'or a repeated vertex), 0-based face numbers {_first(faces)}; '
                                  f"pass degenerate='drop' to leave them out")
    big = (sizes > 3) & ~is_degenerate
    if big.any():
        largest = int(sizes[big].max())
        if polygons == 'error' or (polygons == 'quads' and largest > 4):
            rejected = np.flatnonzero(big if polygons == 'error' else big & (sizes > 4))
            allowed = 'triangles only' if polygons == 'error' else 'triangles and quads'
            raise MeshFormatError(
                path, f'{rejected.size} face(s) with more than '
                f'{3 if polygons == "error" else 4} vertices (up to {largest}), 0-based face '
                f'numbers {_first(rejected)}; polygons={polygons!r} allows {allowed}: '
                f"pass polygons='fan' to fan-triangulate them")
    keep = ~is_degenerate
    # Triangle j of a kept face with n vertices is (v0, v_{j+1}, v_{j+2}), j = 0..n-3.
    count = np.where(keep, sizes - 2, 0)
    owner = np.repeat(np.arange(sizes.size), count)
    j = np.arange(owner.size) - np.repeat(np.cumsum(count) - count, count)
    base = starts[owner]
    return np.stack([flat[base], flat[base + j + 1], flat[base + j + 2]], axis=1)


def check_positions(path: PathLike, pos: np.ndarray) -> np.ndarray:
    """``pos`` as ``[N, 3]`` float64 with finite entries, else :class:`MeshFormatError`."""
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
    bad = ~np.isfinite(pos).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise MeshFormatError(path, f'{rows.size} vertex(es) with non-finite coordinates, '
                              f'0-based vertex numbers {_first(rows)}')
    return pos

