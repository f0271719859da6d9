import functools
import os
import struct
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
import torch_geometric.transforms as T
from scipy.spatial import cKDTree
from torch_geometric.loader import DataLoader
from torch_geometric.transforms import BaseTransform

import torch_acs.utils.files as files
from torch_acs.datasets import (FAUST, CorruptCacheWarning, FAUSTNotFoundError, default_faust_root,
                                fingerprint, load_faust_mesh)
from torch_acs.datasets.synthetic import (CREATURE_LIMBS, Limb, SyntheticCorrespondence, articulate,
                                          make_template, mean_edge_length)

FAUST_ROOT = default_faust_root()
needs_faust = pytest.mark.skipif(
    not (FAUST_ROOT / 'training' / 'registrations' / 'tr_reg_000.ply').is_file(),
    reason=f'MPI-FAUST not found at {FAUST_ROOT} (set TORCH_ACS_FAUST)')


# --------------------------------------------------------------------- helpers

def write_binary_ply(path, pos, face):
    """Minimal little-endian PLY in FAUST's layout (float xyz, uchar/int faces)."""
    header = (f'ply\nformat binary_little_endian 1.0\nelement vertex {len(pos)}\n'
              'property float x\nproperty float y\nproperty float z\n'
              f'element face {len(face)}\nproperty list uchar int vertex_indices\nend_header\n')
    body = np.asarray(pos, dtype='<f4').tobytes()
    rows = np.zeros(len(face), dtype=[('n', 'u1'), ('v', '<i4', (3,))])
    rows['n'], rows['v'] = 3, face
    Path(path).write_bytes(header.encode() + body + rows.tobytes())


def parse_faust_ply(path):
    """Independent reader for FAUST's fixed binary layout."""
    raw = Path(path).read_bytes()
    end = raw.index(b'end_header\n') + len(b'end_header\n')
    header = raw[:end].decode().split('\n')
    num_vertices = int(next(h for h in header if h.startswith('element vertex')).split()[-1])
    num_faces = int(next(h for h in header if h.startswith('element face')).split()[-1])
    pos = np.frombuffer(raw, dtype='<f4', count=3 * num_vertices, offset=end).reshape(-1, 3)
    offset = end + 12 * num_vertices
    face = np.array([struct.unpack_from('<3i', raw, offset + 13 * k + 1) for k in range(num_faces)])
    return pos.astype(np.float64), face


def toy_meshes(count, seed=0):
    """Small closed meshes (perturbed octahedra) with shared connectivity."""
    base = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    face = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                     [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    rng = np.random.default_rng(seed)
    meshes = [(base + 0.1 * rng.normal(size=base.shape)).astype(np.float32) for _ in range(count)]
    return meshes, face


def make_zip(path, indices, meshes, face, prefix='MPI-FAUST/'):
    with zipfile.ZipFile(path, 'w') as archive:
        archive.writestr(prefix + 'training/registrations/', b'')
        for index, pos in zip(indices, meshes):
            tmp = path.parent / f'_tmp_{index}.ply'
            write_binary_ply(tmp, pos, face)
            archive.write(tmp, f'{prefix}training/registrations/tr_reg_{index:03d}.ply')
            tmp.unlink()


class Scale(BaseTransform):
    """Default BaseTransform repr ('Scale()') hides the factor."""

    def __init__(self, factor):
        self.factor = factor

    def forward(self, data):
        data.pos = data.pos * self.factor
        return data


# ------------------------------------------------------------------ FAUST data

@pytest.fixture(scope='module')
def faust_train(tmp_path_factory):
    return FAUST(FAUST_ROOT, 'train', processed_dir=tmp_path_factory.mktemp('faust'), log=False)


@needs_faust
def test_faust_shapes_and_targets(faust_train, tmp_path):
    test = FAUST(FAUST_ROOT, 'test', processed_dir=tmp_path, log=False)
    assert len(faust_train) == 80 and len(test) == 20
    assert faust_train.names == [f'tr_reg_{i:03d}' for i in range(80)]
    assert test.names == [f'tr_reg_{i:03d}' for i in range(80, 100)]
    data = faust_train[0]
    assert data.pos.shape == (6890, 3) and data.pos.dtype == torch.float32
    assert data.face.shape == (3, 13776) and data.face.dtype == torch.long
    assert torch.equal(data.y, torch.arange(6890))
    assert test[5].name == 'tr_reg_085'
    assert test[3:6].names == ['tr_reg_083', 'tr_reg_084', 'tr_reg_085']


@needs_faust
def test_faust_positions_match_the_files(faust_train, tmp_path):
    registrations = FAUST_ROOT / 'training' / 'registrations'
    for index in (0, 37, 79):
        pos, face = parse_faust_ply(registrations / f'tr_reg_{index:03d}.ply')
        np.testing.assert_array_equal(faust_train[index].pos.numpy(), pos.astype(np.float32))
        np.testing.assert_array_equal(faust_train[index].face.numpy(), face.T)
    single = load_faust_mesh(93)
    pos, _ = parse_faust_ply(registrations / 'tr_reg_093.ply')
    np.testing.assert_array_equal(single.pos.numpy(), pos.astype(np.float32))
    assert single.name == 'tr_reg_093'


@needs_faust
def test_faust_meshes_share_connectivity(faust_train, tmp_path):
    test = FAUST(FAUST_ROOT, 'test', processed_dir=tmp_path, log=False)
    reference = faust_train[0].face
    assert all(torch.equal(d.face, reference) for d in list(faust_train) + list(test))
    assert not torch.equal(faust_train[0].pos, faust_train[1].pos)


@needs_faust
def test_faust_batches(faust_train):
    batch = next(iter(DataLoader(faust_train, batch_size=2)))
    assert batch.pos.shape == (2 * 6890, 3)
    assert batch.name == ['tr_reg_000', 'tr_reg_001']
    assert int(batch.face.max()) == 2 * 6890 - 1  # faces are offset per mesh


@needs_faust
def test_faust_root_layouts_and_readonly_default_cache(tmp_path, monkeypatch):
    monkeypatch.setenv('TORCH_ACS_CACHE', str(tmp_path / 'cache'))
    before = sorted(os.listdir(FAUST_ROOT))
    dataset = FAUST(FAUST_ROOT.parent, 'test', log=False)  # the parent of MPI-FAUST/
    assert len(dataset) == 20
    assert Path(dataset.processed_dir).is_relative_to(tmp_path / 'cache')
    assert sorted(os.listdir(FAUST_ROOT)) == before  # nothing written into the data folder


@needs_faust
def test_faust_reprocesses_when_pre_transform_changes(tmp_path):
    kwargs = dict(root=FAUST_ROOT, split='test', processed_dir=tmp_path, log=False)
    raw = load_faust_mesh(80).pos
    with warnings.catch_warnings():
        warnings.simplefilter('error')  # PyG's "pre_transform differs" warning must not appear
        centred = FAUST(pre_transform=T.Center(), **kwargs)
        scaled = FAUST(pre_transform=T.NormalizeScale(), **kwargs)
    np.testing.assert_allclose(centred[0].pos, raw - raw.mean(0), atol=1e-6)
    expected = raw - raw.mean(0)
    expected = expected / expected.abs().max()
    np.testing.assert_allclose(scaled[0].pos, expected, atol=1e-6)
    # A parameter that repr() does not show still counts.
    assert repr(Scale(2.0)) == repr(Scale(3.0))
    twice = FAUST(pre_transform=Scale(2.0), **kwargs)
    thrice = FAUST(pre_transform=Scale(3.0), **kwargs)
    np.testing.assert_allclose(twice[0].pos, 2 * raw, rtol=1e-6)
    np.testing.assert_allclose(thrice[0].pos, 3 * raw, rtol=1e-6)
    # Switching back reuses the earlier cache, untouched.
    again = FAUST(pre_transform=T.Center(), **kwargs)
    assert again.processed_path == centred.processed_path
    np.testing.assert_array_equal(again[0].pos, centred[0].pos)


@needs_faust
def test_faust_reuses_cache_and_force_reload(tmp_path, monkeypatch):
    kwargs = dict(root=FAUST_ROOT, split='test', processed_dir=tmp_path, log=False)
    first = FAUST(**kwargs)
    monkeypatch.setattr(FAUST, '_items', lambda self: pytest.fail('re-processed'))
    assert torch.equal(FAUST(**kwargs)[3].pos, first[3].pos)
    with pytest.raises(pytest.fail.Exception, match='re-processed'):
        FAUST(force_reload=True, **kwargs)


@needs_faust
def test_faust_corrupt_cache_is_rebuilt(tmp_path):
    kwargs = dict(root=FAUST_ROOT, split='test', processed_dir=tmp_path, log=False)
    path = FAUST(**kwargs).processed_path
    path.write_bytes(path.read_bytes()[:1000])  # truncated, as by a crash without atomic writes
    with pytest.warns(CorruptCacheWarning, match='unreadable or invalid') as caught:
        rebuilt = FAUST(**kwargs)
    assert len(rebuilt) == 20 and rebuilt[0].pos.shape == (6890, 3)
    assert caught[0].filename == __file__  # the warning points at the caller's line
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        FAUST(**kwargs)  # the rewritten file is valid


def test_interrupted_cache_write_leaves_nothing(tmp_path, monkeypatch):
    def interrupted_save(obj, stream):
        stream.write(b'partial')
        raise KeyboardInterrupt

    monkeypatch.setattr(files.torch, 'save', interrupted_save)
    target = tmp_path / 'sub' / 'train_x.pt'
    with pytest.raises(KeyboardInterrupt):
        files.atomic_save({'a': 1}, target)
    assert list(target.parent.iterdir()) == []


def test_faust_zip_layout(tmp_path):
    meshes, face = toy_meshes(20)
    archive = tmp_path / 'MPI-FAUST.zip'
    make_zip(archive, range(80, 100), meshes, face)
    dataset = FAUST(archive, 'test', log=False)
    assert Path(dataset.processed_dir) == tmp_path / 'MPI-FAUST_processed'
    assert len(dataset) == 20
    for k in (0, 19):
        np.testing.assert_array_equal(dataset[k].pos.numpy(), meshes[k])
        np.testing.assert_array_equal(dataset[k].face.numpy(), face.T)
    assert dataset[19].name == 'tr_reg_099'
    assert torch.equal(dataset[0].y, torch.arange(6))
    # The folder holding the zip works too, and finds the same cache.
    assert FAUST(tmp_path, 'test', log=False).processed_path == dataset.processed_path
    np.testing.assert_array_equal(load_faust_mesh(85, root=archive).pos.numpy(), meshes[5])


def test_faust_zip_with_missing_members(tmp_path):
    meshes, face = toy_meshes(3)
    archive = tmp_path / 'partial.zip'
    make_zip(archive, [80, 81, 82], meshes, face, prefix='')
    assert torch.equal(load_faust_mesh(81, root=archive).pos, torch.from_numpy(meshes[1]))
    with pytest.raises(FAUSTNotFoundError, match='tr_reg_083.ply'):
        FAUST(archive, 'test', log=False)


def test_missing_faust_raises_with_instructions(tmp_path, monkeypatch):
    with pytest.raises(FAUSTNotFoundError, match='faust.is.tue.mpg.de'):
        FAUST(tmp_path / 'nowhere', log=False)
    monkeypatch.setenv('TORCH_ACS_FAUST', str(tmp_path / 'elsewhere'))
    assert default_faust_root() == tmp_path / 'elsewhere'
    with pytest.raises(FAUSTNotFoundError, match='TORCH_ACS_FAUST'):
        load_faust_mesh(0)
    with pytest.raises(ValueError, match='split'):
        FAUST(tmp_path, split='val')


def test_default_faust_root_without_env(monkeypatch):
    import torch_acs
    monkeypatch.delenv('TORCH_ACS_FAUST', raising=False)
    expected = Path(torch_acs.__file__).resolve().parents[2] / 'shared' / 'data' / 'MPI-FAUST'
    assert default_faust_root() == expected


def test_source_checkout_detection(tmp_path, monkeypatch):
    import torch_acs
    from torch_acs.datasets.base import source_checkout
    installed = tmp_path / 'site-packages' / 'torch_acs' / '__init__.py'
    installed.parent.mkdir(parents=True)
    monkeypatch.setattr(torch_acs, '__file__', str(installed))
    assert source_checkout() is None
    for marker in ('setup.py', 'pyproject.toml'):
        checkout = tmp_path / marker.replace('.', '_')
        (checkout / 'torch_acs').mkdir(parents=True)
        (checkout / marker).write_text('')
        monkeypatch.setattr(torch_acs, '__file__', str(checkout / 'torch_acs' / '__init__.py'))
        assert source_checkout() == checkout


def test_default_roots_of_an_installed_package(tmp_path, monkeypatch):
    import torch_acs.datasets.base as base
    from torch_acs.datasets import (FAUSTRemeshed, FAUSTRemeshedNotFoundError, SCAPE,
                                    SCAPENotFoundError, default_faust_remeshed_root,
                                    default_scape_root)
    cases = [(default_faust_root, 'TORCH_ACS_FAUST', FAUSTNotFoundError, FAUST),
             (default_faust_remeshed_root, 'TORCH_ACS_FAUST_R', FAUSTRemeshedNotFoundError,
              FAUSTRemeshed),
             (default_scape_root, 'TORCH_ACS_SCAPE', SCAPENotFoundError, SCAPE)]
    for _, variable, _, _ in cases:
        monkeypatch.delenv(variable, raising=False)
    # From the source checkout: <checkout>/../shared/data/<name>.
    checkout = base.source_checkout()
    assert checkout is not None and (checkout / 'torch_acs').is_dir()
    assert default_scape_root() == checkout.parent / 'shared' / 'data' / 'SCAPE'
    # Installed (no checkout around the package): no guessed default, an error
    # naming the variable to set, from the dataset itself too.
    monkeypatch.setattr(base, 'source_checkout', lambda: None)
    for default, variable, error, dataset in cases:
        with pytest.raises(error, match=variable):
            default()
        with pytest.raises(error, match=variable):
            dataset(log=False)
        monkeypatch.setenv(variable, str(tmp_path / variable))
        assert default() == tmp_path / variable
        monkeypatch.delenv(variable)
    with pytest.raises(FAUSTNotFoundError, match='TORCH_ACS_FAUST'):
        load_faust_mesh(0)


def test_faust_is_a_correspondence_dataset(tmp_path, monkeypatch):
    from torch_acs.datasets import CorrespondenceDataset
    meshes, face = toy_meshes(21)
    archive = tmp_path / 'MPI-FAUST.zip'
    make_zip(archive, [0, *range(80, 100)], meshes, face)
    opened = []
    real_zipfile = zipfile.ZipFile

    class CountingZipFile(real_zipfile):
        def __init__(self, *args, **kwargs):
            opened.append(args[0])
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(zipfile, 'ZipFile', CountingZipFile)
    dataset = FAUST(archive, 'test', log=False)
    # Once to index the members, once to read all 20 meshes.
    assert len(opened) == 2 and len(dataset) == 20
    assert isinstance(dataset, CorrespondenceDataset)
    assert dataset.cache_key.split('\n')[:3] == ['FAUST/1', str(archive.resolve()), 'test']
    assert dataset.names == [f'tr_reg_{i:03d}' for i in range(80, 100)]
    assert repr(dataset) == "FAUST(20, split='test')"
    assert dataset.reference.name == 'tr_reg_000' and dataset.num_classes == 6
    np.testing.assert_array_equal(dataset.reference.pos.numpy(), meshes[0])
    assert 'y' not in dataset.reference

    class MyFAUST(FAUST):
        pass

    # A subclass keeps FAUST's cache key, so it reuses FAUST's cache.
    opened.clear()
    assert MyFAUST(archive, 'test', log=False).processed_path == dataset.processed_path
    assert len(opened) == 1  # the index only: nothing re-processed


def test_fingerprint_sees_parameters_not_addresses():
    assert fingerprint(Scale(2.0)) != fingerprint(Scale(3.0))
    assert fingerprint(Scale(2.0)) == fingerprint(Scale(2.0))
    assert fingerprint(T.Compose([T.Center(), Scale(2.0)])) != fingerprint(T.Compose([T.Center()]))
    assert fingerprint(None) != fingerprint(T.Center())


def test_fingerprint_of_tensors_sees_values_dtype_and_shape():
    """Also of bfloat16 tensors, which numpy cannot hold (once a TypeError)."""
    a = torch.arange(6.0).view(2, 3)
    assert fingerprint(a) == fingerprint(a.clone()) != fingerprint(a + 1)
    assert fingerprint(a) != fingerprint(a.double()) and fingerprint(a) != fingerprint(a.view(3, 2))
    low = a.to(torch.bfloat16)
    assert fingerprint(low) == fingerprint(low.clone()) != fingerprint(low + 1)
    assert fingerprint(low) != fingerprint(low.view(3, 2)) and "bfloat16" in fingerprint(low)
    # the bits, not the rounded float32 values: -0.0 and 0.0 differ
    zero = torch.zeros(1, dtype=torch.bfloat16)
    assert fingerprint(zero) != fingerprint(-zero)


def scale_by(data, s=2.0):
    data.pos = data.pos * s
    return data


def shift_by(data, s=2.0):
    data.pos = data.pos + s
    return data


def test_fingerprint_of_partials_sees_function_and_arguments():
    assert (fingerprint(functools.partial(scale_by, s=2.0))
            != fingerprint(functools.partial(scale_by, s=3.0)))
    assert (fingerprint(functools.partial(scale_by, s=2.0))
            == fingerprint(functools.partial(scale_by, s=2.0)))
    assert fingerprint(functools.partial(scale_by, 2.0)) != fingerprint(functools.partial(scale_by, 3.0))
    assert fingerprint(functools.partial(scale_by, s=2.0)) != fingerprint(functools.partial(shift_by, s=2.0))
    # the arguments are fingerprinted recursively: a transform's parameters count
    assert (fingerprint(functools.partial(scale_by, s=Scale(2.0)))
            != fingerprint(functools.partial(scale_by, s=Scale(3.0))))


def test_fingerprint_of_functions_sees_default_arguments():
    def with_default(s):
        def transform(data, s=s):
            return data
        return transform

    def with_keyword_default(s):
        def transform(data, *, s=s):
            return data
        return transform

    # same qualified name and byte code, no closure: only the defaults differ
    assert fingerprint(with_default(2.0)) != fingerprint(with_default(3.0))
    assert fingerprint(with_default(2.0)) == fingerprint(with_default(2.0))
    assert fingerprint(with_keyword_default(2.0)) != fingerprint(with_keyword_default(3.0))
    assert fingerprint(with_keyword_default(2.0)) == fingerprint(with_keyword_default(2.0))


NESTED = """
def transform(data):
    def inner(x):
        return x * {factor}
    return [inner(v) for v in data]
"""


def test_fingerprint_of_nested_code_has_no_addresses():
    """A function holding a nested function or a comprehension has code objects
    among its constants; their repr holds an address, so two identical
    definitions (as two runs of a script make) got different fingerprints and
    their dataset cache was never reused."""
    def define(factor):
        space = {}
        exec(NESTED.format(factor=factor), space)
        return space["transform"]

    first, again = define(2.0), define(2.0)
    assert first.__code__ is not again.__code__
    assert fingerprint(first) == fingerprint(again)
    assert fingerprint(first) != fingerprint(define(3.0))  # a constant of the inner code
    assert " at 0x" not in fingerprint(first)


class Scaler:
    def __init__(self, factor):
        self.factor = factor

    def transform(self, data):
        data.pos = data.pos * self.factor
        return data

    def other(self, data):
        return data


def test_fingerprint_of_bound_methods_sees_the_object():
    assert fingerprint(Scaler(2.0).transform) != fingerprint(Scaler(3.0).transform)
    assert fingerprint(Scaler(2.0).transform) == fingerprint(Scaler(2.0).transform)
    assert fingerprint(Scaler(2.0).transform) != fingerprint(Scaler(2.0).other)


# ------------------------------------------------------------- synthetic data

def edges_of(face):
    return np.concatenate([face[:, [0, 1]], face[:, [1, 2]], face[:, [2, 0]]])


def reflection_mismatch(pos, num_planes=300, quantile=0.95):
    """Smallest, over reflection planes through the centroid, ``quantile`` of
    the distances from reflected vertices to their nearest original vertex,
    in typical edge lengths (a high quantile, since a body that is symmetric
    apart from its limbs still matches mostly)."""
    pos = pos - pos.mean(0)
    tree = cKDTree(pos)
    edge = np.median(tree.query(pos, k=2)[0][:, 1])
    i = np.arange(num_planes) + 0.5
    z, phi = i / num_planes, np.pi * (3 - np.sqrt(5)) * i  # half sphere of normals
    normals = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
    normals = np.concatenate([normals, np.linalg.svd(pos, full_matrices=False)[2]])
    best = np.inf
    for n in normals:
        reflected = pos - 2 * np.outer(pos @ n, n)
        best = min(best, np.quantile(tree.query(reflected)[0], quantile) / edge)
    return best


def test_synthetic_deterministic_and_split_streams():
    a = SyntheticCorrespondence(num_train=5, num_test=3, seed=3)
    b = SyntheticCorrespondence(num_train=8, num_test=3, seed=3)
    c = SyntheticCorrespondence(num_train=5, num_test=3, seed=4)
    test = SyntheticCorrespondence(split='test', num_train=5, num_test=3, seed=3)
    assert len(a) == 5 and len(b) == 8 and len(test) == 3
    for k in range(5):
        assert torch.equal(a[k].pos, b[k].pos)  # example k does not depend on num_train
        assert not torch.equal(a[k].pos, c[k].pos)
    assert not torch.equal(a[0].pos, test[0].pos)
    assert not torch.equal(a[0].pos, a[1].pos)


def test_synthetic_in_memory_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    SyntheticCorrespondence(num_train=2)
    assert list(tmp_path.iterdir()) == []


def test_synthetic_connectivity_and_targets():
    dataset = SyntheticCorrespondence(num_train=4, num_vertices=1200)
    template = dataset.template
    assert template.pos.shape == (1200, 3)
    for data in dataset:
        assert data.pos.shape == (1200, 3) and data.pos.dtype == torch.float32
        assert torch.equal(data.face, template.face) and data.face.dtype == torch.long
        assert torch.equal(data.y, torch.arange(1200))
    batch = next(iter(DataLoader(dataset, batch_size=2)))
    assert batch.pos.shape == (2400, 3) and len(batch.name) == 2


def test_template_is_closed_oriented_manifold_with_decent_triangles():
    pos, face = make_template(1500)
    assert pos.shape == (1500, 3) and face.shape == (2 * 1500 - 4, 3)
    directed = edges_of(face)
    assert len(np.unique(directed, axis=0)) == len(directed)  # consistently oriented
    undirected, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert np.all(counts == 2)  # closed 2-manifold
    assert len(pos) - len(undirected) + len(face) == 2  # genus 0
    p = pos[face]
    signed_volume = np.einsum('ij,ij->i', p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6
    assert signed_volume > 0  # outward normals
    angles = []
    for k in range(3):
        u, v = p[:, (k + 1) % 3] - p[:, k], p[:, (k + 2) % 3] - p[:, k]
        cos = np.einsum('ij,ij->i', u, v) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
        angles.append(np.degrees(np.arccos(cos)))
    assert np.min(angles) > 5 and np.percentile(np.min(angles, axis=0), 5) > 20
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    assert area.max() / area.min() < 50


def test_synthetic_poses_are_near_isometric_but_not_trivial():
    import potpourri3d as pp3d
    dataset = SyntheticCorrespondence(num_train=4)
    template = dataset.template.pos.double().numpy()
    face = dataset.template.face.T.numpy()
    edges = edges_of(face)
    rest = np.linalg.norm(template[edges[:, 0]] - template[edges[:, 1]], axis=1)
    sources = np.arange(0, len(template), 97)
    solver = pp3d.MeshHeatMethodDistanceSolver(template, face)
    rest_geodesic = np.stack([solver.compute_distance(s) for s in sources])
    far = rest_geodesic > 0.3
    for data in dataset:
        pos = data.pos.double().numpy()
        stretch = np.abs(np.linalg.norm(pos[edges[:, 0]] - pos[edges[:, 1]], axis=1) / rest - 1)
        assert stretch.mean() < 0.08 and np.percentile(stretch, 99) < 0.6
        posed = pp3d.MeshHeatMethodDistanceSolver(pos, face)
        geodesic = np.stack([posed.compute_distance(s) for s in sources])
        assert np.abs(geodesic[far] / rest_geodesic[far] - 1).mean() < 0.05
        edge = mean_edge_length(template, face)
        assert np.linalg.norm(pos - template, axis=1).max() > 2.5 * edge  # limbs really moved


def test_synthetic_random_rotation_is_rigid():
    plain = SyntheticCorrespondence(num_train=3, seed=5)
    rotated = SyntheticCorrespondence(num_train=3, seed=5, random_rotation=True)
    template = plain.template.pos.double().numpy()
    for a, b in zip(plain, rotated):
        a, b = a.pos.double().numpy(), b.pos.double().numpy()
        u, _, vt = np.linalg.svd(b.T @ a)  # best rotation b ~ a @ R.T (Kabsch, no centring)
        rotation = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
        np.testing.assert_allclose(a @ rotation.T, b, atol=1e-5)
        assert not np.allclose(rotation, np.eye(3), atol=0.1)
        # Raw coordinates no longer identify vertices.
        assert np.mean(cKDTree(template).query(b)[1] == np.arange(len(b))) < 0.05


def test_articulate_without_bending_or_noise_is_identity():
    pos, face = make_template(500)
    same = articulate(pos, np.random.default_rng(0), max_angle=0.0, noise=0.0)
    np.testing.assert_allclose(same, pos, atol=1e-12)
    noisy = articulate(pos, np.random.default_rng(0), max_angle=0.0, noise=0.1,
                       mean_edge=mean_edge_length(pos, face))
    assert 0.02 < np.linalg.norm(noisy - pos, axis=1).mean() / mean_edge_length(pos, face) < 0.3


def test_template_has_no_mirror_symmetry():
    creature, _ = make_template(1500)
    # Control: the same construction with a mirror-symmetric limb set.
    mirrored = (Limb((0.0, 0.0, 1.0), 0.6, 0.3), Limb((1.0, 0.0, 0.2), 1.0, 0.2),
                Limb((-1.0, 0.0, 0.2), 1.0, 0.2))
    symmetric, _ = make_template(1500, limbs=mirrored, semi_axes=(1.0, 0.75, 0.75))
    control = reflection_mismatch(symmetric)
    assert control < 1.0  # the test can see a symmetry when there is one
    assert reflection_mismatch(creature) > max(2.5 * control, 2.0)


def test_template_has_no_intrinsic_symmetry():
    """An intrinsic symmetry maps each vertex to a distant one with the same
    distribution of geodesic distances to all other vertices."""
    from torch_acs.metrics import heat_geodesic_matrix

    def best_far_profile_match(limbs, semi_axes):
        pos, face = make_template(800, limbs=limbs, semi_axes=semi_axes)
        geodesic = heat_geodesic_matrix(pos, face, progress=False)
        profiles = np.quantile(geodesic, np.linspace(0.05, 1.0, 20), axis=1).T
        gap = np.linalg.norm(profiles[:, None] - profiles[None], axis=2)
        gap[geodesic < 0.25 * geodesic.max()] = np.inf  # partners must be far apart
        return np.quantile(gap.min(1), 0.9) / geodesic.max()

    mirrored = (Limb((0.0, 0.0, 1.0), 0.6, 0.3), Limb((1.0, 0.0, 0.2), 1.0, 0.2),
                Limb((-1.0, 0.0, 0.2), 1.0, 0.2))
    control = best_far_profile_match(mirrored, (1.0, 0.75, 0.75))
    creature = best_far_profile_match(CREATURE_LIMBS, (1.0, 0.75, 0.6))
    assert creature > 2 * control


def test_synthetic_cache_on_disk(tmp_path, monkeypatch):
    first = SyntheticCorrespondence(tmp_path, num_train=3, pre_transform=T.Center())
    files = list((tmp_path / 'processed').glob('train_*.pt'))
    assert len(files) == 1
    import torch_acs.datasets.synthetic as synthetic
    monkeypatch.setattr(synthetic, 'articulate', lambda *a, **k: pytest.fail('regenerated'))
    again = SyntheticCorrespondence(tmp_path, num_train=3, pre_transform=T.Center())
    assert torch.equal(again[2].pos, first[2].pos)
    with pytest.raises(pytest.fail.Exception, match='regenerated'):
        SyntheticCorrespondence(tmp_path, num_train=3, pre_transform=T.NormalizeScale())


def test_pre_filter_keeps_order_and_rejecting_all_is_an_error():
    kept = SyntheticCorrespondence(num_train=5, num_vertices=400,
                                   pre_filter=lambda d: d.name[-1] in '024')
    assert [d.name for d in kept] == ['train_0000', 'train_0002', 'train_0004']
    full = SyntheticCorrespondence(num_train=5, num_vertices=400)
    assert torch.equal(kept[1].pos, full[2].pos)
    with pytest.raises(RuntimeError, match='pre_filter rejected every one'):
        SyntheticCorrespondence(num_train=3, num_vertices=400, pre_filter=lambda d: False)
