"""A small PLY reader (ASCII, binary little- and big-endian) in numpy.

Any elements and properties are parsed (so files with normals, colours,
per-face attributes or extra elements read fine); ``vertex`` (``x y z``) and
``face`` (the list property ``vertex_indices`` or ``vertex_index``, else the
element's first list property) are kept.  Binary elements whose lists all
have one length are read in one :func:`numpy.frombuffer`; other binary
elements (e.g. triangles mixed with quads) row by row.  Data after the last
element is ignored; data missing before it is a :class:`PLYError`, and so
are a negative element count, a property name declared twice in one element,
a negative list length and a vertex index beyond the 64-bit integer range.
"""
from __future__ import annotations

import struct
from typing import Dict, List, Tuple

import numpy as np

from torch_acs.io.common import (MeshFormatError, PathLike, check_plain_numbers, check_positions,
                                 index_array, polygons_to_triangles)

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}


class PLYError(MeshFormatError):
    """A PLY file that cannot be read (a :class:`MeshFormatError`)."""


class _Property:
    def __init__(self, name: str, kind: str, count_type: str = None):
        self.name, self.kind, self.count_type = name, kind, count_type

    @property
    def is_list(self) -> bool:
        return self.count_type is not None


def _type(path, word: str) -> str:
    if word not in _TYPES:
        raise PLYError(path, f"unknown PLY property type {word!r}")
    return _TYPES[word]


def _count(path, name: str, word: str) -> int:
    """The row count of element ``name``: a non-negative integer."""
    count = int(word)
    if count < 0:
        raise PLYError(path, f"element {name!r} declares a negative count {count}")
    return count


def _add_property(path, element, prop: _Property):
    """Append ``prop`` to ``element``'s properties; a name may occur once."""
    name, _, props = element
    if any(p.name == prop.name for p in props):
        raise PLYError(path, f"element {name!r} declares property {prop.name!r} twice")
    props.append(prop)


def _negative_length(path, name: str, prop: str, row: int, n: int) -> PLYError:
    return PLYError(path, f"negative list length {n} in row {row} (0-based) of {name!r} "
                    f"(property {prop!r})")


def _parse_header(stream, path):
    if stream.readline().strip() != b"ply":
        raise PLYError(path, "not a PLY file (no 'ply' magic line)" if stream.tell() else
                       "empty file")
    fmt, elements = None, []
    while True:
        line = stream.readline()
        if not line:
            raise PLYError(path, "truncated header (no 'end_header')")
        words = line.decode("ascii", "replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        try:
            if words[0] == "format":
                fmt = words[1]
            elif words[0] == "element":
                elements.append((words[1], _count(path, words[1], words[2]), []))
            elif words[0] == "property":
                if not elements:
                    raise PLYError(path, "property before any element")
                if words[1] == "list":
                    prop = _Property(words[4], _type(path, words[3]), _type(path, words[2]))
                else:
                    prop = _Property(words[2], _type(path, words[1]))
                _add_property(path, elements[-1], prop)
            elif words[0] == "end_header":
                break
        except (IndexError, ValueError) as error:
            if isinstance(error, PLYError):
                raise
            raise PLYError(path, f"bad header line {line.strip()[:60]!r}") from None
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise PLYError(path, f"unsupported PLY format {fmt!r}")
    return fmt, elements


def _read_binary(buffer: bytes, fmt: str, elements, path) -> Dict[str, Dict[str, object]]:
    end = "<" if fmt == "binary_little_endian" else ">"
    offset, out = 0, {}
    for name, count, props in elements:
        lists = [p for p in props if p.is_list]
        if count and lists:
            # Read the first row's list lengths, assume them for every row, check.
            cursor, lengths = offset, {}
            for p in props:
                if p.is_list:
                    size = np.dtype(p.count_type).itemsize
                    if cursor + size > len(buffer):
                        raise PLYError(path, f"truncated {name!r} data")
                    lengths[p.name] = int(np.frombuffer(buffer, end + p.count_type, 1, cursor)[0])
                    if lengths[p.name] < 0:
                        raise _negative_length(path, name, p.name, 0, lengths[p.name])
                    cursor += size + lengths[p.name] * np.dtype(p.kind).itemsize
                else:
                    cursor += np.dtype(p.kind).itemsize
        else:
            lengths = {p.name: 0 for p in lists}
        fields = []
        for p in props:
            if p.is_list:
                fields.append((p.name + "#n", end + p.count_type))
                fields.append((p.name, end + p.kind, (lengths[p.name],)))
            else:
                fields.append((p.name, end + p.kind))
        row = np.dtype(fields)
        rows = None
        if offset + row.itemsize * count <= len(buffer):
            rows = np.frombuffer(buffer, row, count, offset)
            if any(np.any(rows[p.name + "#n"] != lengths[p.name]) for p in lists):
                rows = None
            else:
                offset += row.itemsize * count
                out[name] = {p.name: rows[p.name] for p in props}
        if rows is None:
            if not lists:
                raise PLYError(path, f"truncated {name!r} data: {count} rows declared, "
                               f"{(len(buffer) - offset) // max(row.itemsize, 1)} present")
            out[name], offset = _binary_rows(buffer, offset, end, name, count, props, path)
    return out


def _binary_rows(buffer, offset, end, name, count, props, path):
    """Row-by-row reading of an element with lists of varying length."""
    columns: Dict[str, List] = {p.name: [] for p in props}
    try:
        for row in range(count):
            for p in props:
                if p.is_list:
                    (n,) = struct.unpack_from(end + _STRUCT[p.count_type], buffer, offset)
                    if n < 0:
                        raise _negative_length(path, name, p.name, row, n)
                    offset += np.dtype(p.count_type).itemsize
                    values = struct.unpack_from(f"{end}{n}{_STRUCT[p.kind]}", buffer, offset)
                    offset += n * np.dtype(p.kind).itemsize
                    columns[p.name].append(values)
                else:
                    (value,) = struct.unpack_from(end + _STRUCT[p.kind], buffer, offset)
                    offset += np.dtype(p.kind).itemsize
                    columns[p.name].append(value)
    except struct.error:
        raise PLYError(path, f"truncated {name!r} data") from None
    return columns, offset


def _read_ascii(buffer: bytes, elements, path) -> Dict[str, Dict[str, object]]:
    check_plain_numbers(path, buffer, "ASCII data", PLYError)
    tokens = buffer.split()
    pos, out = 0, {}
    for name, count, props in elements:
        if not any(p.is_list for p in props):
            width = len(props)
            if pos + width * count > len(tokens):
                raise PLYError(path, f"truncated {name!r} data")
            try:
                values = np.array(tokens[pos:pos + width * count], dtype=np.float64)
            except ValueError:
                raise PLYError(path, f"{name!r} data holds something other than numbers") from None
            values = values.reshape(count, width)
            pos += width * count
            out[name] = {p.name: values[:, i] for i, p in enumerate(props)}
            continue
        columns: Dict[str, List] = {p.name: [] for p in props}
        try:
            for row in range(count):
                for p in props:
                    if p.is_list:
                        n = int(tokens[pos])
                        if n < 0:
                            raise _negative_length(path, name, p.name, row, n)
                        if pos + 1 + n > len(tokens):
                            raise IndexError
                        cast = float if p.kind.startswith("f") else int
                        columns[p.name].append([cast(t) for t in tokens[pos + 1:pos + 1 + n]])
                        pos += 1 + n
                    else:
                        columns[p.name].append(float(tokens[pos]))
                        pos += 1
        except IndexError:
            raise PLYError(path, f"truncated {name!r} data") from None
        except PLYError:
            raise
        except ValueError:
            raise PLYError(path, f"{name!r} data holds something other than numbers") from None
        out[name] = columns
    return out


def _check_whole_numbers(path: PathLike, polys, key: str) -> None:
    """Vertex indices stored as floats (a list of ``float``, which some
    exporters write) must be whole numbers; casting ``2.7`` to ``2`` would
    silently connect another vertex."""
    values = (polys.ravel() if isinstance(polys, np.ndarray)
              else np.fromiter((v for p in polys for v in p), dtype=np.float64))
    values = values.astype(np.float64)
    bad = ~np.isfinite(values) | (values != np.round(values))
    if bad.any():
        raise PLYError(path, f"the 'face' element's {key!r} is a list of floats holding "
                             f"{int(bad.sum())} vertex index(es) that are not whole numbers, "
                             f"e.g. {float(values[bad][0])!r}")


def read_ply_polygons(path: PathLike) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(pos [N, 3] float64, sizes [F], flat [sum(sizes)])``: the vertices and
    the faces as polygon sizes and concatenated 0-based indices."""
    with open(path, "rb") as stream:
        fmt, elements = _parse_header(stream, path)
        buffer = stream.read()
    data = (_read_ascii(buffer, elements, path) if fmt == "ascii"
            else _read_binary(buffer, fmt, elements, path))
    if "vertex" not in data:
        raise PLYError(path, "no vertex element")
    vertex = data["vertex"]
    missing = [c for c in "xyz" if c not in vertex]
    if missing:
        raise PLYError(path, f"vertex element lacks {', '.join(missing)}")
    pos = np.stack([np.asarray(vertex[c], dtype=np.float64) for c in "xyz"], axis=1)
    sizes, flat = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if "face" in data:
        face_props = next(props for name, _, props in elements if name == "face")
        names = [p.name for p in face_props if p.is_list]
        if not names:
            raise PLYError(path, "face element has no list property of vertex indices")
        key = next((n for n in ("vertex_indices", "vertex_index") if n in names), names[0])
        polys = data["face"][key]
        if next(p for p in face_props if p.name == key).kind.startswith("f"):
            _check_whole_numbers(path, polys, key)
        if isinstance(polys, np.ndarray):  # [F, k] from the one-length path
            sizes = np.full(polys.shape[0], polys.shape[1], dtype=np.int64)
            flat = polys.astype(np.int64).ravel()
        else:
            sizes = np.fromiter((len(p) for p in polys), dtype=np.int64, count=len(polys))
            flat = index_array(path, [v for p in polys for v in p],
                               f" in the 'face' element's {key!r}", PLYError)
    return pos, sizes, flat


def read_ply(path: PathLike, polygons: str = "fan",
             degenerate: str = "error") -> Tuple[np.ndarray, np.ndarray]:
    """Read a mesh: ``pos [N, 3] float64`` and ``face [F, 3] int64`` (numpy).

    Polygons are fan-triangulated by default (see
    :func:`torch_acs.io.common.polygons_to_triangles` for ``polygons`` and
    ``degenerate``); a file without faces gives ``face`` of shape ``[0, 3]``.
    :func:`torch_acs.io.read_mesh` gives a :class:`~torch_geometric.data.Data`.

    Raises:
        PLYError: (a :class:`MeshFormatError`) for a malformed file,
            out-of-range indices or degenerate faces.
    """
    pos, sizes, flat = read_ply_polygons(path)
    pos = check_positions(path, pos)
    return pos, polygons_to_triangles(path, sizes, flat, len(pos), polygons, degenerate)
