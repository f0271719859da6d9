"""``python -m benchmarks refine`` on a dataset other than FAUST: a folder of
meshes at different scales, flat predictions with sizes, unlabelled vertices."""
import json

import numpy as np
import pytest

from benchmarks import refine
from conftest import write_off
from torch_acs.geometry.mesh import mesh_edges
from torch_acs.geometry.primitives import icosphere


@pytest.fixture(scope='module')
def folder(tmp_path_factory):
    """reference.off (bumpy sphere) and two permuted copies (scale 1 and 5) whose
    labels are the true map, with a fifth of the vertices unlabelled in one."""
    root = tmp_path_factory.mktemp('shapes')
    pos, face = icosphere(3)
    x, y, z = pos.T
    pos = pos * (1 + 0.25 * x * y + 0.15 * z ** 3 + 0.1 * x)[:, None]
    write_off(root / 'reference.off', pos, face)
    rng = np.random.default_rng(0)
    truth = {}
    for name, scale in (('a', 1.0), ('b', 5.0)):
        perm = rng.permutation(len(pos))
        write_off(root / f'{name}.off', scale * pos[perm] + 0.5, np.argsort(perm)[face])
        labels = perm.copy()
        if name == 'b':
            labels[rng.choice(len(pos), len(pos) // 5, replace=False)] = -1
        np.save(root / f'{name}.labels.npy', labels)
        truth[name] = (perm, labels)
    (root / 'splits.json').write_text(json.dumps({'train': ['reference'], 'test': ['a', 'b']}))
    neighbours = [[] for _ in range(len(pos))]
    for i, j in mesh_edges(face)[0]:
        neighbours[i].append(j)
        neighbours[j].append(i)
    return root, truth, neighbours


def test_zoomout_refines_a_folder_dataset(folder, tmp_path):
    root, truth, neighbours = folder
    rng = np.random.default_rng(1)
    preds, targets = [], []
    for name in ('a', 'b'):
        perm, labels = truth[name]
        noisy = perm.copy()
        wrong = rng.choice(len(perm), len(perm) // 5, replace=False)
        noisy[wrong] = [rng.choice(neighbours[perm[i]]) for i in wrong]
        preds.append(noisy)
        targets.append(labels)
    sizes = [len(p) for p in preds]
    npz = tmp_path / 'predictions.npz'
    np.savez(npz, pred=np.concatenate(preds), target=np.concatenate(targets),
             names=np.array(['a', 'b']), sizes=np.array(sizes))
    out = tmp_path / 'zoomout.json'
    args = [str(npz), '--dataset', 'folder', '--root', str(root), '--reference',
            str(root / 'reference.off'), '--method', 'zoomout', '--k-start', '10',
            '--k-end', '40', '--geodesic-cache', str(tmp_path / 'geo'), '--out', str(out)]
    report = refine.main(args)
    assert report['dataset'] == 'folder' and report['num_shapes'] == 2
    assert report['before']['acc_0'] == pytest.approx(0.8, abs=0.02)
    assert report['after']['acc_0'] > 0.97
    assert report['after']['mean_error'] < report['before']['mean_error']
    # the scaled copy is refined as well as the unscaled one (unit-area bases)
    per_shape = {r['name']: r['after']['acc_0'] for r in report['per_shape']}
    assert per_shape['b'] > 0.97 and per_shape['a'] > 0.97
    saved = np.load(out.with_suffix('.npz'))
    assert saved['pred'].shape == (sum(sizes),) and list(saved['sizes']) == sizes
    refined = np.split(saved['pred'], np.cumsum(sizes)[:-1])
    for name, r in zip(('a', 'b'), refined):
        assert np.mean(r == truth[name][0]) > 0.97
    assert json.loads(out.read_text())['after']['acc_0'] == report['after']['acc_0']


def test_unknown_shape_names_are_refused(folder, tmp_path):
    root, truth, _ = folder
    perm = truth['a'][0]
    npz = tmp_path / 'p.npz'
    np.savez(npz, pred=perm[None], target=perm[None], names=np.array(['nope']))
    with pytest.raises(SystemExit, match="not in the test split"):
        refine.main([str(npz), '--dataset', 'folder', '--root', str(root), '--reference',
                     str(root / 'reference.off'), '--method', 'zoomout', '--out',
                     str(tmp_path / 'o.json')])
