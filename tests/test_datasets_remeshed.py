"""FAUSTRemeshed and SCAPE: labels against the raw files and the geometry of the
real data, the SCAPE split, and both on small hand-made copies of their layouts."""
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from torch_geometric.loader import DataLoader

from conftest import write_off
from torch_acs.datasets import (SCAPE, FAUSTRemeshed, FAUSTRemeshedNotFoundError,
                                SCAPENotFoundError, default_faust_remeshed_root,
                                default_faust_root, default_scape_root, labels_from_samples,
                                load_faust_mesh, scape_split)
from torch_acs.io import read_mesh
from torch_acs.utils.files import is_writable_location

FAUST_R = default_faust_remeshed_root()
SCAPE_ROOT = default_scape_root()
needs_faust_r = pytest.mark.skipif(
    not (FAUST_R / 'vtx_5k' / 'corres' / 'sampleID.vts').is_file(),
    reason=f'FAUST_r not found at {FAUST_R} (set TORCH_ACS_FAUST_R)')
needs_faust = pytest.mark.skipif(  # the template and the registrations
    not (default_faust_root() / 'training' / 'registrations' / 'tr_reg_099.ply').is_file(),
    reason=f'MPI-FAUST not found at {default_faust_root()} (set TORCH_ACS_FAUST)')
needs_scape = pytest.mark.skipif(not (SCAPE_ROOT / 'meshes' / 'mesh000.off').is_file(),
                                 reason=f'SCAPE not found at {SCAPE_ROOT} (set TORCH_ACS_SCAPE)')
SCAPE_TEST_SEED_0 = [6, 8, 13, 14, 15, 30, 32, 34, 40, 41, 42, 46, 49, 50, 53, 56, 58, 59, 61,
                     62, 69]


def tetra(shift=0.0):
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float32) + shift
    return pos, np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])


def fit_scale_translation(source, target):
    """Least-squares s, t with target ~ s * source + t."""
    a, b = source - source.mean(0), target - target.mean(0)
    scale = (a * b).sum() / (a * a).sum()
    return scale, target.mean(0) - scale * source.mean(0)


# ------------------------------------------------------------------ label rule

def test_labels_from_samples_first_sample_wins():
    # vertex 2 carries samples 0, 2 and 4; vertices 1 and 3 none.
    y = labels_from_samples(5, np.array([2, 0, 2, 4, 2]), np.array([10, 11, 12, 13, 14]))
    np.testing.assert_array_equal(y, [11, -1, 10, -1, 13])
    assert y.dtype == np.int64
    with pytest.raises(IndexError):
        labels_from_samples(3, np.array([3]), np.array([0]))


# ------------------------------------------------------------------ FAUST_r, real data

@pytest.fixture(scope='module')
def faust_r_test(tmp_path_factory):
    if not (FAUST_R / 'vtx_5k' / 'corres' / 'sampleID.vts').is_file():
        pytest.skip(f'FAUST_r not found at {FAUST_R}')
    return FAUSTRemeshed(split='test', processed_dir=tmp_path_factory.mktemp('faust_r'), log=False)


def raw_labels(index, suffix='.vts'):
    """Independent reading of the correspondence files: first sample per vertex."""
    corres = FAUST_R / 'vtx_5k' / 'corres'
    template = [int(line) - 1 for line in (corres / 'sampleID.vts').read_text().split()]
    remeshed = [int(line) - 1 for line in (corres / f'tr_reg_{index:03d}{suffix}').read_text().split()]
    labels = {}
    for vertex, target in zip(remeshed, template):
        labels.setdefault(vertex, target)
    return labels


@needs_faust_r
@needs_faust
def test_faust_r_examples_match_the_files(faust_r_test):
    assert len(faust_r_test) == 20 and faust_r_test.num_classes == 6890
    assert faust_r_test.names == [f'tr_reg_{i:03d}' for i in range(80, 100)]
    for k in (0, 13):
        data, index = faust_r_test[k], 80 + k
        raw = read_mesh(FAUST_R / 'vtx_5k' / f'tr_reg_{index:03d}.off')
        assert torch.equal(data.pos, raw.pos) and torch.equal(data.face, raw.face)
        assert 4996 <= data.num_nodes <= 5004 and data.name == f'tr_reg_{index:03d}'
        for key, suffix in (('y', '.vts'), ('y_sym', '.sym.vts')):
            labels = raw_labels(index, suffix)
            expected = np.full(data.num_nodes, -1)
            expected[list(labels)] = list(labels.values())
            np.testing.assert_array_equal(getattr(data, key).numpy(), expected)
            assert getattr(data, key).dtype == torch.long
        unlabelled = int((data.y == -1).sum())
        assert 1400 < unlabelled < 1850  # as documented: ~31 % of the vertices
    reference = faust_r_test.reference
    assert reference.pos.shape == (6890, 3) and reference.face.shape == (3, 13776)
    batch = next(iter(DataLoader(faust_r_test, batch_size=2)))
    assert batch.y.shape == (faust_r_test[0].num_nodes + faust_r_test[1].num_nodes,)


@needs_faust_r
@needs_faust
@pytest.mark.parametrize('k', [0, 19])  # tr_reg_080 and tr_reg_099
def test_faust_r_labels_agree_with_the_registration_geometry(faust_r_test, k):
    data = faust_r_test[k]
    registration = load_faust_mesh(80 + k).pos.double().numpy()
    pos, y = data.pos.double().numpy(), data.y.numpy()
    labelled = y >= 0
    scale, shift = fit_scale_translation(pos[labelled], registration[y[labelled]])
    # Another frame: scaled (height ~1) and moved, not the registrations' metres.
    assert 1.5 < scale < 2.4 and np.linalg.norm(shift) > 0.1
    aligned = scale * pos + shift
    distance = np.linalg.norm(aligned[labelled] - registration[y[labelled]], axis=1)
    assert np.median(distance) < 0.01 and np.percentile(distance, 99) < 0.025  # FAUST edge: 0.017
    # Control: the same check with labels shuffled among labelled vertices fails clearly.
    shuffled = np.random.default_rng(0).permutation(y[labelled])
    scale, shift = fit_scale_translation(pos[labelled], registration[shuffled])
    wrong = np.linalg.norm(scale * pos[labelled] + shift - registration[shuffled], axis=1)
    assert np.median(wrong) > 0.2


@needs_faust_r
@needs_faust
def test_faust_r_symmetric_labels_are_mirror_images(faust_r_test):
    template = faust_r_test.reference.pos.double().numpy()
    for k in (0, 19):
        data = faust_r_test[k]
        both = (data.y >= 0) & (data.y_sym >= 0)
        a, b = template[data.y[both]], template[data.y_sym[both]]
        # Pairs straddle the sagittal plane x = const and match in height and depth.
        assert np.std((a[:, 0] + b[:, 0]) / 2) < 0.1 * np.std(template[:, 0])
        assert np.median(np.abs(a[:, 1:] - b[:, 1:])) < 0.01
        assert np.median(np.abs(a[:, 0] - b[:, 0])) > 0.1


@needs_faust_r
def test_faust_r_read_only_data_gets_a_cache_elsewhere(tmp_path, monkeypatch):
    monkeypatch.setenv('TORCH_ACS_CACHE', str(tmp_path / 'cache'))
    before = sorted(os.listdir(FAUST_R / 'vtx_5k'))
    dataset = FAUSTRemeshed(FAUST_R / 'vtx_5k', split='test', log=False)
    assert len(dataset) == 20 and dataset.num_classes == 6890
    if not is_writable_location(FAUST_R / 'vtx_5k' / 'processed'):  # as in shared/ and CI
        assert Path(dataset.processed_dir).is_relative_to(tmp_path / 'cache' / 'faust_r')
    assert sorted(os.listdir(FAUST_R / 'vtx_5k')) == before


# ------------------------------------------------------------------ FAUST_r layout

def fake_faust_r(root):
    """vtx_5k/ with 4-vertex shapes 080..099 and 3 samples on a 6890-vertex template."""
    corres = root / 'vtx_5k' / 'corres'
    corres.mkdir(parents=True)
    (corres / 'sampleID.vts').write_text('7\n1\n6890\n')
    for index in range(80, 100):
        write_off(root / 'vtx_5k' / f'tr_reg_{index:03d}.off', *tetra(index))
        (corres / f'tr_reg_{index:03d}.vts').write_text('2\n2\n4\n')   # samples 0, 1 on vertex 1
        (corres / f'tr_reg_{index:03d}.sym.vts').write_text('3\n1\n3\n')


def test_faust_r_layout_collisions_and_errors(tmp_path, monkeypatch):
    fake_faust_r(tmp_path / 'FAUST_r')
    monkeypatch.setenv('TORCH_ACS_FAUST_R', str(tmp_path / 'FAUST_r'))
    assert default_faust_remeshed_root() == tmp_path / 'FAUST_r'
    dataset = FAUSTRemeshed(split='test', log=False)
    assert Path(dataset.processed_dir) == tmp_path / 'FAUST_r' / 'vtx_5k' / 'processed'
    np.testing.assert_array_equal(dataset[0].y.numpy(), [-1, 6, -1, 6889])
    np.testing.assert_array_equal(dataset[0].y_sym.numpy(), [0, -1, 6, -1])
    np.testing.assert_array_equal(dataset[5].pos.numpy(), tetra(85)[0])
    # The vtx_5k folder itself works too.
    inner = FAUSTRemeshed(tmp_path / 'FAUST_r' / 'vtx_5k', split='test', log=False)
    assert inner.processed_path == dataset.processed_path
    with pytest.raises(FAUSTRemeshedNotFoundError, match='TORCH_ACS_FAUST_R'):
        FAUSTRemeshed(tmp_path / 'nowhere', log=False)
    with pytest.raises(ValueError, match='split'):
        FAUSTRemeshed(split='val', log=False)
    with pytest.raises(FAUSTRemeshedNotFoundError, match='tr_reg_000.off'):
        FAUSTRemeshed(split='train', log=False)  # only 080..099 exist
    (tmp_path / 'FAUST_r' / 'vtx_5k' / 'corres' / 'tr_reg_090.vts').write_text('2\n9\n4\n')
    with pytest.raises(ValueError, match=r'tr_reg_090\.vts.*outside 1\.\.4'):
        FAUSTRemeshed(split='test', force_reload=True, log=False)


# ------------------------------------------------------------------ SCAPE

def test_scape_split_is_deterministic_and_documented():
    split = scape_split()
    assert split == scape_split(0, 0.7)
    assert len(split['train']) == 49 and len(split['test']) == 21
    assert split['test'] == SCAPE_TEST_SEED_0
    assert 0 in split['train'] and 51 not in split['train'] + split['test']
    assert sorted(split['train'] + split['test']) == [i for i in range(71) if i != 51]
    other = scape_split(1)
    assert other['test'] != split['test'] and 0 in other['train'] and len(other['test']) == 21
    assert len(scape_split(0, 0.5)['train']) == 35
    with pytest.raises(ValueError, match='train_fraction'):
        scape_split(0, 1.0)
    import torch_acs.datasets.scape as scape
    listed = ', '.join(f'{i:03d}' for i in SCAPE_TEST_SEED_0)
    assert ' '.join(listed.split()) in ' '.join(scape.SCAPE.__doc__.split())


@needs_scape
def test_scape_real_test_split(tmp_path):
    assert not (SCAPE_ROOT / 'meshes' / 'mesh051.off').exists()
    dataset = SCAPE(split='test', processed_dir=tmp_path, log=False)
    assert len(dataset) == 21 and dataset.num_classes == 12500
    assert dataset.names == [f'mesh{i:03d}' for i in SCAPE_TEST_SEED_0]
    first = dataset[0]
    raw = read_mesh(SCAPE_ROOT / 'meshes' / 'mesh006.off')
    assert torch.equal(first.pos, raw.pos) and torch.equal(first.face, raw.face)
    assert torch.equal(first.y, torch.arange(12500))
    reference = dataset.reference
    assert reference.name == 'mesh000' and reference.pos.shape == (12500, 3)
    # Each mesh keeps its own triangulation.
    assert not torch.equal(first.face, reference.face)
    assert not torch.equal(dataset[1].face, first.face)


def test_scape_layout_skips_mesh051_and_reports_gaps(tmp_path, monkeypatch):
    meshes = tmp_path / 'SCAPE' / 'meshes'
    for index in range(71):
        write_off(meshes / f'mesh{index:03d}.off', *tetra(index))
    write_off(meshes / 'mesh051.off', *tetra(0)[:1], np.zeros((0, 3), int))  # the odd one
    monkeypatch.setenv('TORCH_ACS_SCAPE', str(tmp_path / 'SCAPE'))
    everything = SCAPE(split='all', log=False)
    assert len(everything) == 70 and 'mesh051' not in everything.names
    train = SCAPE(meshes, split='train', split_seed=3, log=False)
    assert train.names == [f'mesh{i:03d}' for i in scape_split(3)['train']]
    np.testing.assert_array_equal(train[0].pos.numpy(), tetra(0)[0])
    assert torch.equal(train[0].y, torch.arange(4))
    (meshes / 'mesh007.off').unlink()  # (a cache already built is still used: re-process)
    with pytest.raises(SCAPENotFoundError, match='mesh007.off'):
        SCAPE(split='all', force_reload=True, log=False)
    write_off(meshes / 'mesh007.off', np.zeros((5, 3)), [[0, 1, 2]])
    with pytest.raises(ValueError, match='mesh007.off: 5 vertices, but mesh000 has 4'):
        SCAPE(split='all', force_reload=True, log=False)
    with pytest.raises(SCAPENotFoundError, match='TORCH_ACS_SCAPE'):
        SCAPE(tmp_path / 'nowhere', log=False)
