"""MeshCorrespondenceFolder on small mesh sets generated in tmp_path."""
import functools
import json
import os
import re
import struct

import numpy as np
import pytest
import torch
from torch_geometric.data import Data
from torch_geometric.transforms import Center

from conftest import write_off
from torch_acs.datasets import MeshCorrespondenceFolder, read_labels

# Reference: a square pyramid, 5 vertices.
REF_POS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1]], dtype=np.float32)
REF_FACE = np.array([[0, 2, 1], [0, 3, 2], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])


def write_obj(path, pos, face):
    path.write_text(''.join(f'v {x:g} {y:g} {z:g}\n' for x, y, z in pos)
                    + ''.join(f'f {a + 1} {b + 1} {c + 1}\n' for a, b, c in face))


def write_ply(path, pos, face):
    header = (f'ply\nformat binary_little_endian 1.0\nelement vertex {len(pos)}\n'
              'property float x\nproperty float y\nproperty float z\n'
              f'element face {len(face)}\nproperty list uchar int vertex_indices\nend_header\n')
    body = np.asarray(pos, '<f4').tobytes() + b''.join(struct.pack('<B3i', 3, *f) for f in face)
    path.write_bytes(header.encode() + body)


@pytest.fixture
def folder(tmp_path):
    """reference.off (identity labels by file), a remeshed 6-vertex shape in OBJ with
    one unlabelled vertex, a reordered copy in PLY with text labels."""
    root = tmp_path / 'shapes'
    root.mkdir()
    write_off(root / 'reference.off', REF_POS, REF_FACE)
    np.save(root / 'reference.labels.npy', np.arange(5))
    # 'split': vertex 5 added in the middle of the base, unlabelled.
    pos = np.vstack([REF_POS, [[0.5, 0.5, 0]]]) * 2
    face = np.array([[0, 5, 1], [1, 5, 2], [2, 5, 3], [3, 5, 0], [0, 1, 4], [1, 2, 4],
                     [2, 3, 4], [3, 0, 4]])
    write_obj(root / 'split.obj', pos, face)
    np.save(root / 'split.labels.npy', np.array([0, 1, 2, 3, 4, -1], dtype=np.int32))
    # 'shuffled': the reference with vertices permuted.
    perm = np.array([4, 2, 0, 3, 1])
    inverse = np.argsort(perm)
    write_ply(root / 'shuffled.ply', REF_POS[perm], inverse[REF_FACE])
    (root / 'shuffled.labels.txt').write_text('# reference vertex per vertex\n'
                                             + '\n'.join(map(str, perm)) + '\n')
    (root / 'notes.md').write_text('not a mesh')
    return root


def test_examples_labels_and_reference(folder, tmp_path):
    dataset = MeshCorrespondenceFolder(folder, folder / 'reference.off',
                                       processed_dir=tmp_path / 'cache', log=False)
    assert dataset.names == ['reference', 'shuffled', 'split']
    assert dataset.num_classes == 5 and dataset.reference.pos.shape == (5, 3)
    reference, shuffled, split = dataset[0], dataset[1], dataset[2]
    assert torch.equal(reference.y, torch.arange(5))
    np.testing.assert_array_equal(shuffled.y.numpy(), [4, 2, 0, 3, 1])
    np.testing.assert_array_equal(split.y.numpy(), [0, 1, 2, 3, 4, -1])
    assert split.y.dtype == torch.long and split.pos.shape == (6, 3)
    # Labels point at the same place: positions agree up to each shape's scale.
    np.testing.assert_array_equal(shuffled.pos.numpy(), REF_POS[shuffled.y.numpy()])
    np.testing.assert_array_equal(split.pos[:5].numpy() / 2, REF_POS)
    assert split.face.shape == (3, 8)


def test_splits_json_callable_and_mapping(folder, tmp_path):
    (folder / 'splits.json').write_text(json.dumps({'train': ['split.obj', 'reference'],
                                                    'test': ['shuffled']}))
    kwargs = dict(reference=folder / 'reference.off', processed_dir=tmp_path, log=False)
    train = MeshCorrespondenceFolder(folder, split='train', **kwargs)
    test = MeshCorrespondenceFolder(folder, split='test', **kwargs)
    assert train.names == ['reference', 'split'] and test.names == ['shuffled']
    odd = MeshCorrespondenceFolder(folder, split='odd', log=False, processed_dir=tmp_path,
                                   reference=folder / 'reference.off',
                                   splits=lambda name: 'odd' if name.startswith('s') else None)
    assert odd.names == ['shuffled', 'split']
    mapped = MeshCorrespondenceFolder(folder, split='val', splits={'val': ['split']}, **kwargs)
    assert mapped.names == ['split']
    with pytest.raises(ValueError, match=r"splits.json: no split 'val'"):
        MeshCorrespondenceFolder(folder, split='val', **kwargs)
    (folder / 'splits.json').write_text(json.dumps({'train': ['ghost']}))
    with pytest.raises(ValueError, match=r"splits.json: split 'train' lists 'ghost'"):
        MeshCorrespondenceFolder(folder, split='train', **kwargs)
    os.remove(folder / 'splits.json')
    with pytest.raises(FileNotFoundError, match='splits.json'):
        MeshCorrespondenceFolder(folder, split='train', **kwargs)


def test_a_split_must_be_a_list_of_names(folder, tmp_path):
    kwargs = dict(reference=folder / 'reference.off', processed_dir=tmp_path, log=False)
    # a string would be read letter by letter ('s', 'p', ...)
    with pytest.raises(TypeError, match=r"splits: split 'train' must be a list of mesh names, "
                                        r"got a str \('split'\); write \['split'\] for one mesh"):
        MeshCorrespondenceFolder(folder, split='train', splits={'train': 'split'}, **kwargs)
    (folder / 'splits.json').write_text(json.dumps({'train': 'shuffled', 'test': {'a': 1}}))
    with pytest.raises(TypeError, match=r"splits\.json: split 'train' must be a list of mesh "
                                        r"names, got a str"):
        MeshCorrespondenceFolder(folder, split='train', **kwargs)
    with pytest.raises(TypeError, match=r"splits\.json: split 'test' must be a list of mesh "
                                        r"names, got a dict"):
        MeshCorrespondenceFolder(folder, split='test', **kwargs)
    with pytest.raises(TypeError, match=r"split 'train' must be a list of mesh names, got a int"):
        MeshCorrespondenceFolder(folder, split='train', splits={'train': 3}, **kwargs)
    # tuples and sets are lists of names too
    assert MeshCorrespondenceFolder(folder, split='train', splits={'train': ('split',)},
                                    **kwargs).names == ['split']
    assert MeshCorrespondenceFolder(folder, split='train', splits={'train': {'split', 'shuffled'}},
                                    **kwargs).names == ['shuffled', 'split']


def test_label_validation_names_the_file(folder, tmp_path):
    kwargs = dict(reference=folder / 'reference.off', processed_dir=tmp_path, log=False)
    np.save(folder / 'split.labels.npy', np.arange(5))
    with pytest.raises(ValueError, match=r'split\.labels\.npy: 5 labels for the 6 vertices of '
                                         r'split\.obj'):
        MeshCorrespondenceFolder(folder, **kwargs)
    np.save(folder / 'split.labels.npy', np.array([0, 1, 2, 3, 5, -1]))
    with pytest.raises(ValueError, match=r'split\.labels\.npy: label 5 \(vertex 4\) outside '
                                         r'\[-1, 5\)'):
        MeshCorrespondenceFolder(folder, **kwargs)
    np.save(folder / 'split.labels.npy', np.array([1, 2, 3, 4, 5, 5]))
    with pytest.raises(ValueError, match=r'label 5 \(vertex 4\).*count from 1\? then subtract 1'):
        MeshCorrespondenceFolder(folder, **kwargs)
    np.save(folder / 'split.labels.npy', np.array([0, 1, 2, 3, -2, -1]))
    with pytest.raises(ValueError, match=r'label -2 \(vertex 4\)'):
        MeshCorrespondenceFolder(folder, **kwargs)
    np.save(folder / 'split.labels.npy', np.zeros(6))
    with pytest.raises(ValueError, match=r'split\.labels\.npy: labels must be a 1-D integer'):
        MeshCorrespondenceFolder(folder, **kwargs)
    os.remove(folder / 'split.labels.npy')
    (folder / 'shuffled.labels.txt').write_text('4 2 zero 3 1\n')
    with pytest.raises(ValueError, match=r"shuffled\.labels\.txt, line 1: labels must be "
                                         r"integers \(ASCII digits 0-9, optional sign\), "
                                         r"found 'zero'"):
        MeshCorrespondenceFolder(folder, **kwargs)
    (folder / 'shuffled.labels.txt').write_text('4 2 0 3 1\n')
    np.save(folder / 'shuffled.labels.npy', np.array([4, 2, 0, 3, 1]))
    with pytest.raises(ValueError, match='both shuffled.labels.npy and shuffled.labels.txt'):
        MeshCorrespondenceFolder(folder, **kwargs)


def test_a_shape_without_labelled_vertex_is_refused(folder, tmp_path):
    kwargs = dict(reference=folder / 'reference.off', processed_dir=tmp_path, log=False)
    np.save(folder / 'split.labels.npy', np.full(6, -1))
    with pytest.raises(ValueError, match=r"split\.obj: no labelled vertex \(all 6 labels are -1 "
                                         r"in split\.labels\.npy\): the shape can be neither "
                                         r"trained on nor scored; label its vertices or leave "
                                         r"'split' out of the split"):
        MeshCorrespondenceFolder(folder, **kwargs)
    # left out of the split, the others load
    dataset = MeshCorrespondenceFolder(folder, split='train', splits={'train': ['shuffled']},
                                       **kwargs)
    assert dataset.names == ['shuffled']
    # one labelled vertex is enough
    np.save(folder / 'split.labels.npy', np.array([-1, -1, 2, -1, -1, -1]))
    assert MeshCorrespondenceFolder(folder, **kwargs)[2].y.tolist() == [-1, -1, 2, -1, -1, -1]


def test_missing_labels_rule(folder, tmp_path):
    kwargs = dict(reference=folder / 'reference.off', processed_dir=tmp_path, log=False)
    os.remove(folder / 'reference.labels.npy')
    with pytest.raises(FileNotFoundError, match=r"reference\.off: no label file.*"
                                                r"missing_labels='identity'"):
        MeshCorrespondenceFolder(folder, **kwargs)
    dataset = MeshCorrespondenceFolder(folder, missing_labels='identity', **kwargs)
    assert torch.equal(dataset[0].y, torch.arange(5))
    os.remove(folder / 'split.labels.npy')
    with pytest.raises(ValueError, match=r"split\.obj: no label file, and identity labels need "
                                         r"the reference's vertex count \(5\), not 6"):
        MeshCorrespondenceFolder(folder, missing_labels='identity', **kwargs)


def test_reference_as_data_cache_and_pre_transform(folder, tmp_path):
    reference = Data(pos=torch.from_numpy(REF_POS), face=torch.from_numpy(REF_FACE.T.copy()))
    kwargs = dict(root=folder, reference=reference, log=False)
    dataset = MeshCorrespondenceFolder(pre_transform=Center(), **kwargs)
    assert dataset.processed_dir == str(folder / 'processed')  # a writable folder
    np.testing.assert_allclose(dataset[1].pos.mean(0).numpy(), 0, atol=1e-6)
    again = MeshCorrespondenceFolder(pre_transform=Center(), **kwargs)
    assert again.processed_path == dataset.processed_path
    assert MeshCorrespondenceFolder(**kwargs).processed_path != dataset.processed_path
    # Editing a label file changes the cache key: the new labels are read.
    np.save(folder / 'split.labels.npy', np.array([0, 1, 2, 3, -1, -1]))
    edited = MeshCorrespondenceFolder(pre_transform=Center(), **kwargs)
    assert edited.processed_path != dataset.processed_path
    np.testing.assert_array_equal(edited[2].y.numpy(), [0, 1, 2, 3, -1, -1])
    # A different reference is another cache too.
    other = Data(pos=torch.from_numpy(REF_POS * 2), face=reference.face)
    assert (MeshCorrespondenceFolder(folder, other, pre_transform=Center(), log=False).processed_path
            != edited.processed_path)


def scale_pos(data, s=1.0):
    data.pos = data.pos * s
    return data


def test_pre_transforms_differing_in_partial_arguments_get_their_own_cache(folder, tmp_path):
    kwargs = dict(root=folder, reference=folder / 'reference.off', log=False,
                  processed_dir=tmp_path / 'cache')
    twice = MeshCorrespondenceFolder(pre_transform=functools.partial(scale_pos, s=2.0), **kwargs)
    thrice = MeshCorrespondenceFolder(pre_transform=functools.partial(scale_pos, s=3.0), **kwargs)
    assert thrice.processed_path != twice.processed_path
    np.testing.assert_allclose(twice[0].pos.numpy(), REF_POS * 2)
    np.testing.assert_allclose(thrice[0].pos.numpy(), REF_POS * 3)


def test_reference_data_needs_pos_and_face(folder, tmp_path):
    kwargs = dict(root=folder, log=False, processed_dir=tmp_path)
    pos, face = torch.from_numpy(REF_POS), torch.from_numpy(REF_FACE.T.copy())
    with pytest.raises(ValueError, match=r"reference must be a mesh file or a Data with pos "
                                         r"\[N, 3\] and face \[3, F\]: the Data has no face"):
        MeshCorrespondenceFolder(reference=Data(pos=pos), **kwargs)
    with pytest.raises(ValueError, match=r"Data with pos \[N, 3\] and face \[3, F\]: its pos "
                                         r"is NoneType"):
        MeshCorrespondenceFolder(reference=Data(face=face), **kwargs)
    with pytest.raises(ValueError, match=r"its pos is \[5, 2\]"):
        MeshCorrespondenceFolder(reference=Data(pos=pos[:, :2], face=face), **kwargs)
    with pytest.raises(ValueError, match=r"its face is torch.int64 \[6, 3\], not integer "
                                         r"indices \[3, F\], F > 0 \(transpose it\)"):
        MeshCorrespondenceFolder(reference=Data(pos=pos, face=face.T), **kwargs)
    with pytest.raises(ValueError, match=r"its face is torch.float32 \[3, 6\]"):
        MeshCorrespondenceFolder(reference=Data(pos=pos, face=face.float()), **kwargs)
    with pytest.raises(ValueError, match=r"its face indices lie in \[0, 5\], not \[0, 5\)"):
        MeshCorrespondenceFolder(reference=Data(pos=pos, face=face + (face == 4).long()), **kwargs)
    dataset = MeshCorrespondenceFolder(reference=Data(pos=pos, face=face.int()), **kwargs)
    assert dataset.reference.face.dtype == torch.long
    assert torch.equal(dataset.reference.face, face)


def test_read_options_reach_every_file_and_the_cache_key(tmp_path):
    # a pyramid on a pentagon, written with the pentagon as one face: read_mesh refuses
    # it unless polygons='fan', which the folder passes on to each file
    root = tmp_path / 'pentagons'
    root.mkdir()
    ring = [[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 2 * np.pi, 6)[:5]]
    pos = np.array(ring + [[0, 0, 1.0]])
    lines = [f'v {x:.17g} {y:.17g} {z:.17g}' for x, y, z in pos] + ['f 5 4 3 2 1']
    lines += [f'f {i + 1} {(i + 1) % 5 + 1} 6' for i in range(5)]
    (root / 'pyramid.obj').write_text('\n'.join(lines) + '\n')
    np.save(root / 'pyramid.labels.npy', np.arange(6) % 5)
    with pytest.raises(ValueError, match='polygons'):
        MeshCorrespondenceFolder(root, root / 'pyramid.obj', log=False,
                                 processed_dir=tmp_path / 'cache')
    fan = MeshCorrespondenceFolder(root, root / 'pyramid.obj', read_options={'polygons': 'fan'},
                                   log=False, processed_dir=tmp_path / 'cache')
    assert fan[0].face.shape == (3, 8) and fan.reference.face.shape == (3, 8)
    np.testing.assert_array_equal(fan[0].y.numpy(), np.arange(6) % 5)
    plain = MeshCorrespondenceFolder(folder_of_triangles(tmp_path), REF_DATA, log=False,
                                     processed_dir=tmp_path / 'cache')
    dropped = MeshCorrespondenceFolder(folder_of_triangles(tmp_path), REF_DATA, log=False,
                                       read_options={'degenerate': 'drop'},
                                       processed_dir=tmp_path / 'cache')
    assert dropped.processed_path != plain.processed_path
    wide = MeshCorrespondenceFolder(root, root / 'pyramid.obj', log=False,
                                    read_options={'polygons': 'fan', 'dtype': torch.float64},
                                    processed_dir=tmp_path / 'cache')
    assert wide[0].pos.dtype == torch.float64 and wide.processed_path != fan.processed_path
    np.testing.assert_array_equal(wide[0].pos.numpy(), pos)  # every digit of the file
    with pytest.raises(ValueError, match=r"unknown read_mesh arguments \['colour'\]"):
        MeshCorrespondenceFolder(root, root / 'pyramid.obj', read_options={'colour': 1})


REF_DATA = Data(pos=torch.from_numpy(REF_POS), face=torch.from_numpy(REF_FACE.T.copy()))


def folder_of_triangles(tmp_path):
    root = tmp_path / 'triangles'
    if not root.exists():
        write_off(root / 'a.off', REF_POS, REF_FACE)
        np.save(root / 'a.labels.npy', np.arange(5))
    return root


def test_folder_errors(tmp_path):
    root = tmp_path / 'empty'
    root.mkdir()
    write_off(tmp_path / 'ref.off', REF_POS, REF_FACE)
    with pytest.raises(RuntimeError, match='no meshes'):
        MeshCorrespondenceFolder(root, tmp_path / 'ref.off', log=False)
    with pytest.raises(FileNotFoundError, match='not a folder'):
        MeshCorrespondenceFolder(tmp_path / 'nowhere', tmp_path / 'ref.off', log=False)
    write_off(root / 'a.off', REF_POS, REF_FACE)
    write_obj(root / 'a.obj', REF_POS, REF_FACE)
    with pytest.raises(ValueError, match=r"two mesh files named 'a'"):
        MeshCorrespondenceFolder(root, tmp_path / 'ref.off', log=False)
    with pytest.raises(ValueError, match='missing_labels'):
        MeshCorrespondenceFolder(root, tmp_path / 'ref.off', missing_labels='zero')


def test_read_labels_formats(tmp_path):
    (tmp_path / 'a.labels.txt').write_text('1\n-1\n  7 8\n# done\n')
    np.testing.assert_array_equal(read_labels(tmp_path / 'a.labels.txt'), [1, -1, 7, 8])
    np.save(tmp_path / 'b.labels.npy', np.array([3, -1], dtype=np.int16))
    labels = read_labels(tmp_path / 'b.labels.npy')
    assert labels.dtype == np.int64 and labels.tolist() == [3, -1]
    # a byte-order mark (editors on Windows write one) is not part of the first label
    (tmp_path / 'c.labels.txt').write_bytes(b'\xef\xbb\xbf4\n5\n')
    assert read_labels(tmp_path / 'c.labels.txt').tolist() == [4, 5]
    (tmp_path / 'd.labels.txt').write_text('+3 -1 0012\n')
    assert read_labels(tmp_path / 'd.labels.txt').tolist() == [3, -1, 12]


@pytest.mark.parametrize('token', ['1_0', '\u0663', '\U0001d7d3', '\u00b2', '1.0', '1e3', '--1',
                                   '0x1', '\uff13', '+'])
def test_read_labels_accepts_only_ascii_integers(tmp_path, token):
    # Python's int() takes '1_0' (10), Arabic-Indic and mathematical digits ('\u0663' -> 3,
    # '\U0001d7d3' -> 5); '\u00b2' passes str.isdigit but not int()
    path = tmp_path / 'a.labels.txt'
    path.write_text(f'# header\n1\n2 {token}\n3\n', encoding='utf-8')
    with pytest.raises(ValueError, match=rf"a\.labels\.txt, line 3: labels must be integers "
                                         rf"\(ASCII digits 0-9, optional sign\), found "
                                         rf"{re.escape(repr(token))}$"):
        read_labels(path)


def test_read_labels_lines_end_at_line_feeds_only(tmp_path):
    """A comment holding U+2028 (or another break of str.splitlines) stays one
    comment: the rest of it is not read as labels; CRLF and CR end lines."""
    path = tmp_path / 'a.labels.txt'
    path.write_bytes('4 # left hand\u2028 7 8\r\n5\r6\n'.encode('utf-8'))
    np.testing.assert_array_equal(read_labels(path), [4, 5, 6])


def test_read_labels_too_large_and_undecodable(tmp_path):
    path = tmp_path / 'a.labels.txt'
    path.write_text('1\n99999999999999999999\n')
    with pytest.raises(ValueError, match=r"a\.labels\.txt, line 2: label 99999999999999999999 "
                                         r"is out of range"):
        read_labels(path)
    path.write_bytes(b'1\n\xff2\n')
    with pytest.raises(ValueError, match=r"a\.labels\.txt, line 2: labels must be integers "
                                         r".*found '\ufffd2'"):
        read_labels(path)
