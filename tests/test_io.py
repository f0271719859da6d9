"""torch_acs.io: read_mesh for OFF / OBJ / PLY, against small files written by hand."""
import re
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from torch_acs.io import MeshFormatError, PLYError, read_mesh, read_ply

SHARED = Path(__file__).resolve().parents[2] / 'shared' / 'data'

# A unit square split into two triangles plus an apex: 5 vertices.
POS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1.25]], dtype=np.float32)
TRIS = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return path


def check(data, pos, face):
    assert data.pos.dtype == torch.float32 and data.face.dtype == torch.long
    np.testing.assert_array_equal(data.pos.numpy(), np.asarray(pos, dtype=np.float32))
    np.testing.assert_array_equal(data.face.numpy(), np.asarray(face).T)
    assert set(data.keys()) == {'pos', 'face'}


def raises_for(path, match, **kwargs):
    """read_mesh raises MeshFormatError with the file's path and ``match`` in the message."""
    with pytest.raises(MeshFormatError, match=re.escape(str(path)) + '.*' + match) as info:
        read_mesh(path, **kwargs)
    assert info.value.path == str(path)
    return info.value


def vertex_lines(extra=lambda i: ''):
    return ''.join(f'{x:g} {y:g} {z:g}{extra(i)}\n' for i, (x, y, z) in enumerate(POS))


# ------------------------------------------------------------------------------ OFF

def test_off_plain_with_comments_and_blank_lines(tmp_path):
    text = ('OFF\n# a comment\n\n5 4 0\n' + vertex_lines() + '\n'
            + ''.join(f'3 {a} {b} {c}  # face\n' for a, b, c in TRIS))
    check(read_mesh(write(tmp_path, 'plain.off', text)), POS, TRIS)


def test_off_counts_on_keyword_line_and_keyword_optional(tmp_path):
    faces = ''.join(f'3 {a} {b} {c}\n' for a, b, c in TRIS)
    check(read_mesh(write(tmp_path, 'a.off', 'OFF 5 4 0\n' + vertex_lines() + faces)), POS, TRIS)
    check(read_mesh(write(tmp_path, 'b.off', '5 4 0\n' + vertex_lines() + faces)), POS, TRIS)


@pytest.mark.parametrize('keyword, extra', [
    ('NOFF', lambda i: ' 0 0 1'),
    ('COFF', lambda i: f' {i * 40} 0 255 255'),
    ('CNOFF', lambda i: ' 0.5 0.5 0.5 1 0 0 1'),  # colour and normal columns
    ('STOFF', lambda i: ' 0.25 0.75'),
])
def test_off_variants_ignore_extra_vertex_columns(tmp_path, keyword, extra):
    text = f'{keyword}\n5 4 0\n' + vertex_lines(extra) + ''.join(
        f'3 {a} {b} {c}\n' for a, b, c in TRIS)
    check(read_mesh(write(tmp_path, f'{keyword}.off', text)), POS, TRIS)


def test_off_face_colour_columns(tmp_path):
    ints = ''.join(f'3 {a} {b} {c} 255 0 {k}\n' for k, (a, b, c) in enumerate(TRIS))
    check(read_mesh(write(tmp_path, 'int.off', 'OFF\n5 4 0\n' + vertex_lines() + ints)), POS, TRIS)
    # Float colours, and only on some faces.
    mixed = ''.join(f'3 {a} {b} {c}' + (' 0.5 0.25 1.0 1.0' if k % 2 else '') + '\n'
                    for k, (a, b, c) in enumerate(TRIS))
    check(read_mesh(write(tmp_path, 'float.off', 'OFF\n5 4 0\n' + vertex_lines() + mixed)),
          POS, TRIS)


def test_off_quads_fan_and_polygon_rules(tmp_path):
    text = 'OFF\n5 3 0\n' + vertex_lines() + '4 0 1 2 3\n3 0 1 4\n3 2 3 4\n'
    path = write(tmp_path, 'quad.off', text)
    check(read_mesh(path), POS, [[0, 1, 2], [0, 2, 3], [0, 1, 4], [2, 3, 4]])
    raises_for(path, r'1 face\(s\) with more than 3 vertices.*\[0\]', polygons='error')
    pentagon = write(tmp_path, 'pent.off', 'OFF\n5 1 0\n' + vertex_lines() + '5 0 1 2 3 4\n')
    raises_for(pentagon, r"more than 4 vertices \(up to 5\).*polygons='fan'")
    check(read_mesh(pentagon, polygons='fan'), POS, [[0, 1, 2], [0, 2, 3], [0, 3, 4]])


def test_off_degenerate_faces(tmp_path):
    text = 'OFF\n5 4 0\n' + vertex_lines() + '3 0 1 4\n3 2 2 4\n2 0 1\n4 0 1 2 2\n'
    path = write(tmp_path, 'degenerate.off', text)
    raises_for(path, r"3 degenerate face\(s\).*\[1, 2, 3\].*degenerate='drop'")
    check(read_mesh(path, degenerate='drop'), POS, [[0, 1, 4]])


def test_off_errors_name_the_file(tmp_path):
    body = vertex_lines() + ''.join(f'3 {a} {b} {c}\n' for a, b, c in TRIS)
    raises_for(write(tmp_path, 'empty.off', ''), 'empty file')
    raises_for(write(tmp_path, 'blank.off', '\n  \n# only a comment\n'), 'empty file')
    raises_for(write(tmp_path, 'fewer_faces.off', 'OFF\n5 6 0\n' + body),
               'truncated: the header declares 5 vertices and 6 faces')
    cut = 'OFF\n5 4 0\n' + body[:body.rindex('\n', 0, -1)] + '\n3 3 0\n'
    raises_for(write(tmp_path, 'cut_face.off', cut), r'face 3 declares 3 vertices but lists 2 '
                                                     r'\(truncated file\?\)')
    raises_for(write(tmp_path, 'more.off', 'OFF\n5 3 0\n' + body), 'data line.*after')
    raises_for(write(tmp_path, 'range.off', 'OFF\n5 1 0\n' + vertex_lines() + '3 0 1 5\n'),
               r'out of range \[0, 5\).*\[0\].*index 5')
    raises_for(write(tmp_path, 'negative.off', 'OFF\n5 1 0\n' + vertex_lines() + '3 0 -1 2\n'),
               'out of range')
    raises_for(write(tmp_path, 'coords.off', 'OFF\n5 4 0\n0 0\n' + body[body.index('\n') + 1:]),
               'vertex 0 has fewer than 3 coordinates')
    raises_for(write(tmp_path, 'nan.off', 'OFF\n5 4 0\n' + body.replace('0.5 0.5 1.25', 'nan 0 1')),
               r'non-finite coordinates.*\[4\]')
    raises_for(write(tmp_path, 'four.off', '4OFF\n1 0 0\n0 0 0 1\n'), 'only 3-D')
    raises_for(write(tmp_path, 'binary.off', b'OFF BINARY\n\x00\x01\x02'), 'binary OFF')
    raises_for(write(tmp_path, 'text.off', 'hello world\n'), 'not an OFF file')


def test_off_comments_in_any_encoding_and_a_byte_order_mark(tmp_path):
    body = '5 4 0\n' + vertex_lines() + ''.join(f'3 {a} {b} {c}\n' for a, b, c in TRIS)
    for name, head in [('latin1.off', 'OFF\n# café\n'.encode('latin-1')),
                       ('utf8.off', 'OFF  # scan d’été\n'.encode('utf-8')),
                       # Å is C3 85 in UTF-8, and U+0085 a line break to str.splitlines
                       ('next_line.off', 'OFF\n# Ångström 9 9\n'.encode('utf-8')),
                       ('bom.off', b'\xef\xbb\xbfOFF\n')]:
        check(read_mesh(write(tmp_path, name, head + body.encode())), POS, TRIS)
    bad = ('OFF\n' + body.replace('0.5 0.5 1.25', '0.5 0.5 1.25é')).encode('utf-8')
    raises_for(write(tmp_path, 'data.off', bad), 'non-ASCII bytes outside comments in data line')


def test_off_keyword_fused_with_the_vertex_count(tmp_path):
    # ModelNet40 writes 'OFF5 4 0' for 'OFF' / '5 4 0' in thousands of files
    body = vertex_lines() + ''.join(f'3 {a} {b} {c}\n' for a, b, c in TRIS)
    check(read_mesh(write(tmp_path, 'modelnet.off', 'OFF5 4 0\n' + body)), POS, TRIS)
    check(read_mesh(write(tmp_path, 'no_edges.off', 'OFF5 4\n' + body)), POS, TRIS)
    # only the plain keyword: the other variants stay what they were
    raises_for(write(tmp_path, 'four.off', '4OFF5 4 0\n' + body), 'not an OFF file')
    raises_for(write(tmp_path, 'noff.off', 'NOFF5 4 0\n' + body), r"not an OFF file \(starts "
                                                                   r"with 'NOFF5'\)")
    raises_for(write(tmp_path, 'fewer.off', 'OFF5 5 0\n' + body), 'declares 5 vertices and 5 faces')


def test_off_index_beyond_int64_is_out_of_range(tmp_path):
    huge = '99999999999999999999'
    for name, faces in [('uniform.off', f'3 0 1 {huge}\n3 1 2 4\n'),
                        ('mixed.off', f'3 0 1 {huge}\n4 0 1 2 3\n')]:
        path = write(tmp_path, name, 'OFF\n5 2 0\n' + vertex_lines() + faces)
        raises_for(path, r'vertex index out of range \(beyond the 64-bit integer range\) in a '
                         r'face line')
    raises_for(write(tmp_path, 'size.off', f'OFF\n5 1 0\n{vertex_lines()}{huge} 0 1 2\n'),
               'vertex count beyond the 64-bit integer range')


def test_home_directory_in_paths(tmp_path, monkeypatch):
    monkeypatch.setenv('HOME', str(tmp_path))
    write(tmp_path, 'scan.off', 'OFF\n5 4 0\n' + vertex_lines()
          + ''.join(f'3 {a} {b} {c}\n' for a, b, c in TRIS))
    check(read_mesh('~/scan.off'), POS, TRIS)


def test_point_clouds_only_when_allowed(tmp_path):
    for name, text in [('cloud.off', 'OFF\n5 0 0\n' + vertex_lines()),
                       ('cloud.obj', ''.join(f'v {x:g} {y:g} {z:g}\n' for x, y, z in POS))]:
        path = write(tmp_path, name, text)
        raises_for(path, r'no faces \(5 vertices\).*allow_point_cloud=True')
        data = read_mesh(path, allow_point_cloud=True)
        assert data.face.shape == (3, 0) and data.face.dtype == torch.long
        np.testing.assert_array_equal(data.pos.numpy(), POS)
    # one point has no size: float32 rounding 0.1 is not "far from the origin"
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        one = read_mesh(write(tmp_path, 'one.obj', 'v 0.1 0.2 0.3\n'), allow_point_cloud=True)
    assert one.pos.shape == (1, 3)


# ------------------------------------------------------------------------------ OBJ

def test_obj_face_forms_and_negative_indices(tmp_path):
    text = ('# exported\nmtllib x.mtl\no body\n' + ''.join(f'v {x:g} {y:g} {z:g}\n' for x, y, z in POS)
            + 'vt 0 0\nvt 1 0\nvt 1 1\nvn 0 0 1\ng part\nusemtl skin\ns 1\n'
            'f 1 2 5\n'            # a
            'f 2/1 3/2 5/3\n'      # a/t
            'f 3//1 4//1 5//1\n'   # a//n
            'f -2/1/1 -5/2/1 -1/3/1\n'  # negative a/t/n: 4 1 5
            'l 1 2\n')
    check(read_mesh(write(tmp_path, 'forms.obj', text)), POS, TRIS)


def test_obj_negative_indices_are_relative_to_the_record(tmp_path):
    text = 'v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 1 1 0\nf -3 -1 -2\nv 4 4 4\n'
    check(read_mesh(write(tmp_path, 'rel.obj', text)),
          [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [4, 4, 4]], [[0, 1, 2], [1, 3, 2]])


def test_obj_quads_continuations_and_colours(tmp_path):
    text = ('v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0 1 0 1 1 1\nv 0.5 0.5 1.25\n'
            'f 1 2 \\\n 3 4\nf 1 2 5\n')
    check(read_mesh(write(tmp_path, 'quad.obj', text)), POS, [[0, 1, 2], [0, 2, 3], [0, 1, 4]])


def test_obj_errors(tmp_path):
    verts = ''.join(f'v {x:g} {y:g} {z:g}\n' for x, y, z in POS)
    raises_for(write(tmp_path, 'empty.obj', ''), 'empty file')
    raises_for(write(tmp_path, 'zero.obj', verts + 'f 0 1 2\n'), 'line 6: vertex index 0')
    raises_for(write(tmp_path, 'range.obj', verts + 'f 1 2 6\n'), r'out of range \[0, 5\)')
    raises_for(write(tmp_path, 'before.obj', 'v 0 0 0\nf -1 -2 -3\nv 1 0 0\nv 0 1 0\n'),
               'line 2: relative index -2 reaches before the first vertex')
    raises_for(write(tmp_path, 'cut.obj', verts + 'f 1 2 5\nv 0.1 0.'), 'line 7: vertex with '
               'fewer than 3 coordinates')
    raises_for(write(tmp_path, 'entry.obj', verts + 'f 1 /2 3\n'), "face entry '/2'")
    raises_for(write(tmp_path, 'edge.obj', verts + 'f 1 2\n'), r'1 degenerate face\(s\)')
    # int() would read these as 10 and 1: only an optional sign and ASCII digits are an index
    raises_for(write(tmp_path, 'underscore.obj', verts + 'f 1_0 2 3\n'), "face entry '1_0'")
    raises_for(write(tmp_path, 'arabic.obj', verts + 'f \u0661 2 3\n'), "face entry '\u0661'")
    check(read_mesh(write(tmp_path, 'plus.obj', verts + 'f +1 2 3\n')), POS, [[0, 1, 2]])
    # and float() would read these coordinates as 10 and 1
    raises_for(write(tmp_path, 'v_underscore.obj', 'v 1_0 0 0\n' + verts + 'f 2 3 4\n'),
               "line 1: vertex: '1_0' is not a plain ASCII number")
    raises_for(write(tmp_path, 'v_arabic.obj', 'v 0 \u0661 0\n' + verts + 'f 2 3 4\n'),
               "line 1: vertex: '\u0661' is not a plain ASCII number")


def test_off_and_ply_numbers_grouped_with_underscores_are_refused(tmp_path):
    # int('1_0') and numpy's parsers read 10: in a mesh file that is another vertex
    off = 'OFF\n5 4 0\n' + vertex_lines() + '3 0 1 4\n3 1_0 2 4\n3 2 3 4\n3 3 0 4\n'
    raises_for(write(tmp_path, 'u.off', off), "data line 9: '1_0' is not a plain ASCII number")
    header = ply_header('ascii', ['float x', 'float y', 'float z'],
                        ['list uchar int vertex_indices'])
    body = vertex_lines().replace('0.5', '0_5', 1) + ''.join(f'3 {a} {b} {c}\n' for a, b, c in TRIS)
    raises_for(write(tmp_path, 'u.ply', header + body.encode()),
               "ASCII data: '0_5' is not a plain ASCII number")


def test_obj_byte_order_mark(tmp_path):
    text = b'\xef\xbb\xbf' + b'v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\n'
    check(read_mesh(write(tmp_path, 'bom.obj', text)), POS[:4], [[0, 1, 2]])


@pytest.mark.parametrize('char', ['\u2028', '\u2029', '\x85', '\x0b', '\x0c', '\x1c', '\x1d',
                                  '\x1e'])
def test_obj_lines_end_at_line_feeds_and_carriage_returns_only(tmp_path, char):
    # str.splitlines breaks at these too: the rest of the comment became a vertex
    text = f'v 0 0 0\nv 1 0 0 # café{char}v 9 9 9\nv 0 1 0\nf 1 2 3\n'
    check(read_mesh(write(tmp_path, 'sep.obj', text.encode())),
          [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])


def test_obj_line_endings_and_continuations(tmp_path):
    for name, end in [('crlf.obj', '\r\n'), ('cr.obj', '\r')]:
        text = end.join(['v 0 0 0', 'v 1 0 0', 'v 1 1 0', 'v 0 1 0', 'f 1 2 \\', ' 3 4', 'f 1 2 3',
                         'g x \\', ' f 1 3 4']) + end
        check(read_mesh(write(tmp_path, name, text)), POS[:4], [[0, 1, 2], [0, 2, 3], [0, 1, 2]])
    raises_for(write(tmp_path, 'line.obj', 'v 0 0 0\r\nv 1 0 0\rf 1 2\nv 1\n'),
               'line 4: vertex with fewer than 3 coordinates')


def test_obj_index_beyond_int64_is_out_of_range(tmp_path):
    verts = ''.join(f'v {x:g} {y:g} {z:g}\n' for x, y, z in POS)
    raises_for(write(tmp_path, 'huge.obj', verts + 'f 1 2 99999999999999999999/1\n'),
               r'line 6: vertex index 99999999999999999999 out of range')
    # the largest int64 is still an index: out of range of the 5 vertices
    raises_for(write(tmp_path, 'max.obj', verts + f'f 1 2 {2 ** 63 - 1}\n'),
               rf'out of range \[0, 5\).*index {2 ** 63 - 2}')


def test_coordinates_beyond_float32_raise(tmp_path):
    # read_mesh returns float32 positions: 1e39 would become inf
    faces = 'f 1 2 3\n'
    for name, text in [('big.obj', 'v 0 0 0\nv 1e39 0 0\nv 0 1 0\n' + faces),
                       ('small.obj', 'v 0 0 0\nv 1 0 0\nv 0 -3.5e38 0\n' + faces),
                       ('big.off', 'OFF\n3 1 0\n0 0 0\n0 0 1e39\n0 1 0\n3 0 1 2\n')]:
        raises_for(write(tmp_path, name, text), r'1 vertex\(es\) with coordinates beyond the '
                                                 r'float32 range.*\[[12]\]')
    big = float(np.finfo(np.float32).max)  # the largest float32 still is one
    text = f'v 0 0 0\nv {big!r} 0 0\nv 0 {-big!r} 0\n' + faces
    data = read_mesh(write(tmp_path, 'max.obj', text))
    check(data, [[0, 0, 0], [big, 0, 0], [0, -big, 0]], [[0, 1, 2]])
    # read_ply returns float64 and keeps such coordinates
    header = (b'ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\nproperty double y\n'
              b'property double z\nelement face 1\nproperty list uchar int vertex_indices\n'
              b'end_header\n')
    path = write(tmp_path, 'big.ply', header + b'0 0 0\n1e39 0 0\n0 1 0\n3 0 1 2\n')
    raises_for(path, 'beyond the float32 range.*dtype=torch.float64')
    assert read_mesh(path, dtype=torch.float64).pos[1, 0].item() == 1e39
    pos, face = read_ply(path)
    np.testing.assert_array_equal(pos, [[0, 0, 0], [1e39, 0, 0], [0, 1, 0]])


def test_far_from_the_origin_float32_warns_and_float64_keeps_every_digit(tmp_path):
    """Georeferenced coordinates (metres, 4,200 km north): float32 is spaced 0.5 m
    there, far coarser than the 1.7 m body; read_mesh says so and float64 keeps them."""
    from torch_acs.geometry.validation import MeshWarning

    pos = POS.astype(np.float64) * 1.7 + np.array([3e5 + 0.123, 0.0, 4.2e6 + 0.456])
    body = ''.join(f'{x:.17g} {y:.17g} {z:.17g}\n' for x, y, z in pos) + ''.join(
        f'3 {a} {b} {c}\n' for a, b, c in TRIS)
    path = write(tmp_path, 'utm.ply', ply_header('ascii', ['double x', 'double y', 'double z'],
                                                 ['list uchar int vertex_indices']) + body.encode())
    with pytest.warns(MeshWarning, match=re.escape(str(path)) + r': float32 rounds the '
                      r'coordinates by up to 0\.[0-9]+ .*dtype=torch\.float64') as caught:
        rounded = read_mesh(path)
    assert caught[0].filename == __file__  # the warning names the caller's line
    assert rounded.pos.dtype == torch.float32
    assert np.abs(rounded.pos.double().numpy() - pos).max() > 0.05
    exact = read_mesh(path, dtype=torch.float64)
    assert exact.pos.dtype == torch.float64
    np.testing.assert_array_equal(exact.pos.numpy(), pos)
    np.testing.assert_array_equal(exact.face.numpy(), TRIS.T)
    # the same body near the origin, in millimetres: float32 is plenty, no warning
    near = write(tmp_path, 'near.obj', ''.join(f'v {x:.17g} {y:.17g} {z:.17g}\n' for x, y, z in
                                               (pos - pos.mean(axis=0)) * 1000)
                 + ''.join(f'f {a + 1} {b + 1} {c + 1}\n' for a, b, c in TRIS))
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        read_mesh(near)
    with pytest.raises(ValueError, match='dtype must be torch.float32 or torch.float64'):
        read_mesh(near, dtype=torch.float16)


# ------------------------------------------------------------------------------ PLY

def ply_header(fmt, vertex_props, face_props, num_vertices=5, num_faces=4, extra=''):
    return (f'ply\nformat {fmt} 1.0\ncomment made by hand\nelement vertex {num_vertices}\n'
            + ''.join(f'property {p}\n' for p in vertex_props)
            + f'element face {num_faces}\n' + ''.join(f'property {p}\n' for p in face_props)
            + extra + 'end_header\n').encode()


def test_ply_ascii_with_extra_properties(tmp_path):
    header = ply_header('ascii', ['float x', 'float y', 'float z', 'uchar red', 'float nx'],
                        ['list uchar int vertex_indices', 'uchar flags'])
    body = vertex_lines(lambda i: f' {i} 0.5') + ''.join(
        f'3 {a} {b} {c} 7\n' for a, b, c in TRIS)
    check(read_mesh(write(tmp_path, 'a.ply', header + body.encode())), POS, TRIS)


def test_ply_binary_little_endian_with_extras(tmp_path):
    header = ply_header('binary_little_endian',
                        ['float x', 'float y', 'float z', 'float nx', 'float ny', 'float nz',
                         'uchar red', 'uchar green', 'uchar blue'],
                        ['list uchar int vertex_indices', 'int material'],
                        extra='element edge 1\nproperty int vertex1\nproperty int vertex2\n')
    body = b''.join(struct.pack('<6f3B', *p, 0, 0, 1, 10, 20, 30) for p in POS.tolist())
    body += b''.join(struct.pack('<B3ii', 3, *f, k) for k, f in enumerate(TRIS.tolist()))
    body += struct.pack('<2i', 0, 1)
    path = write(tmp_path, 'le.ply', header + body)
    check(read_mesh(path), POS, TRIS)
    pos, face = read_ply(path)  # numpy API kept
    assert pos.dtype == np.float64 and face.dtype == np.int64
    np.testing.assert_array_equal(face, TRIS)


def test_ply_binary_big_endian_mixed_polygons_and_uint_indices(tmp_path):
    header = ply_header('binary_big_endian', ['double x', 'double y', 'double z'],
                        ['list uchar uint vertex_index'], num_faces=3)
    body = b''.join(struct.pack('>3d', *p) for p in POS.tolist())
    body += struct.pack('>B3I', 3, 0, 1, 4) + struct.pack('>B4I', 4, 0, 1, 2, 3)
    body += struct.pack('>B3I', 3, 2, 3, 4)
    check(read_mesh(write(tmp_path, 'be.ply', header + body)), POS,
          [[0, 1, 4], [0, 1, 2], [0, 2, 3], [2, 3, 4]])


@pytest.mark.parametrize('fmt', ['ascii', 'binary_little_endian', 'binary_big_endian'])
def test_ply_float_index_lists_must_hold_whole_numbers(tmp_path, fmt):
    """Some exporters write ``list uchar float vertex_indices``: whole numbers are
    indices; 2.7 is an error (int() would silently make it vertex 2)."""
    def ply(name, faces):
        header = ply_header(fmt, ['float x', 'float y', 'float z'],
                            ['list uchar float vertex_indices'])
        if fmt == 'ascii':
            body = (vertex_lines() + ''.join(f'3 {a:g} {b:g} {c:g}\n' for a, b, c in faces)).encode()
        else:
            end = '<' if fmt == 'binary_little_endian' else '>'
            body = b''.join(struct.pack(end + '3f', *p) for p in POS.tolist())
            body += b''.join(struct.pack(end + 'B3f', 3, *f) for f in faces)
        return write(tmp_path, name, header + body)

    check(read_mesh(ply('whole.ply', TRIS.astype(float).tolist())), POS, TRIS)
    broken = TRIS.astype(float)
    broken[1, 2] = 2.7
    raises_for(ply('broken.ply', broken.tolist()), r"'vertex_indices' is a list of floats holding "
                                                   r"1 vertex index\(es\) that are not whole "
                                                   r"numbers, e\.g\. 2\.7")


def test_ply_errors(tmp_path):
    header = ply_header('binary_little_endian', ['float x', 'float y', 'float z'],
                        ['list uchar int vertex_indices'])
    verts = POS.astype('<f4').tobytes()
    faces = b''.join(struct.pack('<B3i', 3, *f) for f in TRIS.tolist())
    raises_for(write(tmp_path, 'empty.ply', b''), 'empty file')
    raises_for(write(tmp_path, 'magic.ply', b'plx\n'), "no 'ply' magic")
    raises_for(write(tmp_path, 'header.ply', header[:40]), "no 'end_header'")
    raises_for(write(tmp_path, 'verts.ply', header + verts[:-4]), "truncated 'vertex' data")
    raises_for(write(tmp_path, 'faces.ply', header + verts + faces[:-3]), "truncated 'face' data")
    bad = faces[:-4] + struct.pack('<i', 9)
    raises_for(write(tmp_path, 'range.ply', header + verts + bad), r'out of range.*\[3\]')
    ascii_header = ply_header('ascii', ['float x', 'float y', 'float z'],
                              ['list uchar int vertex_indices'])
    raises_for(write(tmp_path, 'cut.ply', ascii_header + (vertex_lines() + '3 0 1 4\n3 1').encode()),
               "truncated 'face' data")
    with pytest.raises(PLYError):
        read_ply(tmp_path / 'faces.ply')


XYZ = ['float x', 'float y', 'float z']


def ply_raises(path, match):
    """read_mesh and read_ply raise PLYError naming the file and ``match``."""
    raises_for(path, match)
    with pytest.raises(PLYError, match=re.escape(str(path)) + '.*' + match):
        read_ply(path)


def test_ply_negative_element_count(tmp_path):
    for count in ('-1', '-5'):
        header = ply_header('ascii', XYZ, ['list uchar int vertex_indices'], num_vertices=count)
        ply_raises(write(tmp_path, 'neg.ply', header + b'0 0 0\n'),
                   f"element 'vertex' declares a negative count {count}")
    header = ply_header('binary_little_endian', XYZ, ['list uchar int vertex_indices'],
                        num_faces=-2)
    ply_raises(write(tmp_path, 'neg_face.ply', header + POS.astype('<f4').tobytes()),
               "element 'face' declares a negative count -2")


@pytest.mark.parametrize('fmt', ['ascii', 'binary_little_endian'])
def test_ply_property_declared_twice(tmp_path, fmt):
    header = ply_header(fmt, XYZ + ['float nx', 'float x'], ['list uchar int vertex_indices'])
    ply_raises(write(tmp_path, 'vertex.ply', header + b'\0' * 200),
               "element 'vertex' declares property 'x' twice")
    header = ply_header(fmt, XYZ, ['list uchar int vertex_indices', 'uchar vertex_indices'])
    ply_raises(write(tmp_path, 'face.ply', header + b'\0' * 200),
               "element 'face' declares property 'vertex_indices' twice")


def test_ply_index_beyond_int64_is_out_of_range(tmp_path):
    header = ply_header('ascii', XYZ, ['list uchar int vertex_indices'], num_faces=2)
    body = vertex_lines() + '3 0 1 4\n3 1 2 99999999999999999999\n'
    ply_raises(write(tmp_path, 'huge.ply', header + body.encode()),
               r"vertex index out of range \(beyond the 64-bit integer range\) in the 'face' "
               r"element's 'vertex_indices'")


@pytest.mark.parametrize('row', [0, 2])
def test_ply_negative_list_length(tmp_path, row):
    header = ply_header('binary_little_endian', XYZ, ['list char int vertex_indices', 'uchar k'])
    faces = [struct.pack('<b3iB', 3, *f, 7) for f in TRIS.tolist()]
    faces[row] = struct.pack('<b', -1) + faces[row][1:]
    match = (rf"negative list length -1 in row {row} \(0-based\) of 'face' "
             rf"\(property 'vertex_indices'\)")
    ply_raises(write(tmp_path, 'neg.ply', header + POS.astype('<f4').tobytes() + b''.join(faces)),
               match)
    header = ply_header('binary_big_endian', XYZ, ['list short uint vertex_indices'])
    faces = [struct.pack('>h3I', 3, *f) for f in TRIS.tolist()]
    faces[row] = struct.pack('>h', -2) + faces[row][2:]
    body = POS.astype('>f4').tobytes() + b''.join(faces)
    ply_raises(write(tmp_path, 'neg_be.ply', header + body), match.replace('-1', '-2'))
    # ASCII: the same rule
    header = ply_header('ascii', XYZ, ['list char int vertex_indices'])
    lines = [f'3 {a} {b} {c}\n' for a, b, c in TRIS]
    lines[row] = '-1 0 1 4\n'
    ply_raises(write(tmp_path, 'neg.ply', header + (vertex_lines() + ''.join(lines)).encode()),
               match)


def test_ply_point_cloud(tmp_path):
    header = (b'ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\n'
              b'property float z\nend_header\n')
    path = write(tmp_path, 'cloud.ply', header + vertex_lines().encode())
    raises_for(path, 'no faces')
    assert read_mesh(path, allow_point_cloud=True).face.shape == (3, 0)


# ------------------------------------------------------------------------ dispatch

def test_unknown_extension_and_missing_file(tmp_path):
    path = write(tmp_path, 'mesh.stp', 'ISO-10303-21;\n')
    raises_for(path, r"unknown mesh file extension '\.stp'.*\.off, \.obj, \.ply, \.stl")
    raises_for(write(tmp_path, 'noext', 'OFF\n'), "extension '\\(none\\)'")
    with pytest.raises(FileNotFoundError):
        read_mesh(tmp_path / 'absent.off')
    # Case-insensitive extensions and an explicit format.
    text = 'OFF\n5 4 0\n' + vertex_lines() + ''.join(f'3 {a} {b} {c}\n' for a, b, c in TRIS)
    check(read_mesh(write(tmp_path, 'UPPER.OFF', text)), POS, TRIS)
    check(read_mesh(write(tmp_path, 'mesh.txt', text), format='off'), POS, TRIS)


def test_public_imports():
    import torch_acs.io as io
    from torch_acs.io import read_mesh as a, read_ply as b  # the tutorial's names
    assert a is read_mesh and b is read_ply
    assert issubclass(MeshFormatError, ValueError) and issubclass(PLYError, MeshFormatError)
    assert {'read_mesh', 'read_ply', 'MeshFormatError'} <= set(io.__all__)


# ------------------------------------------------------------------------ real files

def real(path):
    path = SHARED / path
    if not path.is_file():
        pytest.skip(f'{path} not found')
    return path


def parse_ascii_off(path):
    """Independent reader for the shared data's plain ASCII OFF files."""
    lines = path.read_text().split('\n')
    num_vertices, num_faces = map(int, lines[1].split()[:2])
    pos = np.array([[float(t) for t in line.split()] for line in lines[2:2 + num_vertices]])
    face = np.array([[int(t) for t in line.split()[1:]]
                     for line in lines[2 + num_vertices:2 + num_vertices + num_faces]])
    return pos, face


@pytest.mark.parametrize('path', ['SCAPE/meshes/mesh000.off', 'FAUST_r/vtx_5k/tr_reg_093.off'])
def test_real_off_files(path):
    path = real(path)
    data = read_mesh(path)
    pos, face = parse_ascii_off(path)
    np.testing.assert_array_equal(data.pos.numpy(), pos.astype(np.float32))
    np.testing.assert_array_equal(data.face.numpy(), face.T)


def test_real_ply_matches_read_ply():
    path = real('MPI-FAUST/training/registrations/tr_reg_000.ply')
    data = read_mesh(path)
    pos, face = read_ply(path)
    assert data.pos.shape == (6890, 3) and data.face.shape == (3, 13776)
    np.testing.assert_array_equal(data.pos.numpy(), pos.astype(np.float32))
    np.testing.assert_array_equal(data.face.numpy(), face.T)
