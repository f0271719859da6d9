"""Refine saved predictions (PMF or ZoomOut) and score them before and after.

    python -m benchmarks refine runs/acscnn/predictions.npz --method pmf --out runs/acscnn/pmf.json
    python -m benchmarks refine runs/r3a/predictions.npz --dataset faust_r --method zoomout \\
        --out runs/r3a/zoomout.json

Reads ``pred``, ``target`` (``[S, N]``, or flat with ``sizes [S]`` when the
shapes differ in size; ``-1`` targets are unlabelled and not scored) and
``names [S]`` from the predictions file, finds each named shape in the split
``--split`` of the registered dataset ``--dataset`` (default: the run's, from
the ``result.json`` beside the file, else ``faust``; the test dataset of a run
that had one), as read from disk without pre-processing, and refines its map
to the dataset's reference with

* ``pmf``: :func:`torch_acs.refine.product_manifold_filter`, Gaussian kernels
  of geodesic distance (the shape's all-pairs heat-method geodesics are
  computed for it, ~10 s per FAUST shape on one core; the reference's come
  from the geodesic cache, its kernels built once for all shapes), widths
  ``--sigmas`` times the reference's median vertex spacing;
* ``spectral-pmf``: :func:`torch_acs.refine.spectral_product_manifold_filter`
  (heat kernels in ``--k-end`` eigenfunctions);
* ``zoomout``: :func:`torch_acs.refine.zoomout` (``--k-start`` .. ``--k-end``),
* ``symmetric-zoomout``: :func:`torch_acs.refine.symmetric_zoomout`, ZoomOut that
  undoes mirrored parts through the reference's left-right symmetry
  (:func:`torch_acs.refine.reflective_symmetry`, computed once),

the spectral methods on unit-area bases (shape and reference may differ in
scale, as FAUST_r and the FAUST template do). It writes the Princeton scores
(``acc_0``, ``acc_0.01``, mean error, curve) before and after, the timings
and the command to ``--out`` (JSON), and the refined predictions, in the
input's layout, to ``--out-npz`` (default: ``--out`` with the suffix ``.npz``).
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.report import write_json
from torch_acs.utils.files import atomic_write
from torch_acs.metrics import GeodesicDistances, princeton_curve
from torch_acs.geometry.mesh import vertex_masses
from torch_acs.metrics.geodesic import heat_geodesic_matrix
from torch_acs.refine import (gaussian_kernel, laplacian_basis, nearest_spacing,
                              product_manifold_filter, reflective_symmetry,
                              spectral_product_manifold_filter, symmetric_zoomout, zoomout)


def _split_predictions(data):
    """Per-shape ``(pred, target)`` lists from a predictions file."""
    pred, target = np.asarray(data['pred'], np.int64), np.asarray(data['target'], np.int64)
    names = [str(n) for n in data['names']]
    if pred.shape != target.shape:
        raise SystemExit(f'pred and target differ in shape: {pred.shape}, {target.shape}')
    if 'sizes' in data.files:
        sizes = np.asarray(data['sizes'], np.int64)
        if pred.ndim != 1 or sizes.sum() != len(pred) or len(sizes) != len(names):
            raise SystemExit(f'flat predictions need sum(sizes) = len(pred) and one size per '
                             f'name; got {len(pred)}, {sizes.sum()}, {len(sizes)}, {len(names)}')
        cut = np.cumsum(sizes)[:-1]
        return names, np.split(pred, cut), np.split(target, cut)
    if pred.ndim != 2 or len(names) != len(pred):
        raise SystemExit(f'expected pred [S, N] and names [S] (or flat with sizes); got '
                         f'{pred.shape}, {len(names)} names')
    return names, list(pred), list(target)


def _dataset_of(source) -> str:
    if source and source.get('config'):
        cfg = source['config']
        return cfg.get('test_dataset') or cfg.get('dataset') or 'faust'
    return 'faust'


def load_shapes(dataset: str, split: str, names, root=None, reference=None):
    """The named shapes (``pos``, ``face``, as on disk) of one split of a
    registered dataset, in the order of ``names``, and its reference mesh."""
    from torch_acs.experiment import RunConfig, get_dataset

    cfg = RunConfig(dataset=dataset, root=None if root is None else str(root),
                    reference=None if reference is None else str(reference), progress=False)
    shapes, ref, _ = get_dataset(dataset).loader(cfg, split, None, cfg.root)
    by_name = {str(getattr(d, 'name', '')): d for d in shapes}
    missing = [n for n in names if n not in by_name]
    if missing:
        raise SystemExit(f"{len(missing)} predicted shapes are not in the {split} split of "
                         f"{dataset!r} (e.g. {missing[0]!r}); pass --dataset / --split")
    return [by_name[n] for n in names], ref


def _source_run(predictions: Path):
    """Model, dataset, epochs and config of the run that wrote ``predictions``
    (its ``result.json`` beside it), or None."""
    path = Path(predictions).with_name('result.json')
    if not path.exists():
        return None
    res = json.loads(path.read_text(encoding='utf-8'))
    return {key: res.get(key) for key in ('model', 'dataset', 'epochs', 'config', 'command')}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('predictions', type=Path, help='npz with pred, target, names [, sizes]')
    parser.add_argument('--dataset', default=None,
                        help="registered dataset of the shapes (default: the run's test "
                             "dataset from result.json beside the file, else faust)")
    parser.add_argument('--split', default='test', help='split holding the shapes')
    parser.add_argument('--root', type=Path, default=None,
                        help="dataset location (default: the dataset's own)")
    parser.add_argument('--reference', type=Path, default=None,
                        help='reference mesh of datasets that need one (as for train)')
    parser.add_argument('--method', choices=('pmf', 'spectral-pmf', 'zoomout', 'symmetric-zoomout'),
                        default='pmf')
    parser.add_argument('--sigmas', type=float, nargs='+', default=[3.0, 2.0, 1.0],
                        help='pmf: kernel widths in units of the median vertex spacing')
    parser.add_argument('--k-start', type=int, default=20)
    parser.add_argument('--k-end', type=int, default=80)
    parser.add_argument('--step', type=int, default=5)
    parser.add_argument('--geodesic-cache', type=Path, default=None)
    parser.add_argument('--out', type=Path, required=True, help='JSON report')
    parser.add_argument('--out-npz', type=Path, default=None,
                        help='refined predictions (default: --out with suffix .npz)')
    args = parser.parse_args(argv)
    out_npz = args.out_npz or args.out.with_suffix('.npz')

    data = np.load(args.predictions)
    names, preds, targets = _split_predictions(data)
    source = _source_run(args.predictions)
    dataset = args.dataset or _dataset_of(source)
    meshes, reference = load_shapes(dataset, args.split, names, args.root, args.reference)
    for name, mesh, p in zip(names, meshes, preds):
        if len(p) != mesh.num_nodes:
            raise SystemExit(f'{name}: {len(p)} predictions, the mesh has {mesh.num_nodes} '
                             f'vertices')
        if p.size and (p.min() < 0 or p.max() >= reference.num_nodes):
            raise SystemExit(f'{name}: predictions outside the reference\'s '
                             f'{reference.num_nodes} vertices')
    geodesic = GeodesicDistances(reference.pos, reference.face, cache_dir=args.geodesic_cache,
                                 progress=False)
    t0 = time.perf_counter()
    ref_basis = (None if args.method == 'pmf'
                 else laplacian_basis(reference.pos, reference.face, args.k_end, unit_area=True))
    ref_basis_s = time.perf_counter() - t0
    symmetry, symmetry_info = None, None
    if args.method == 'symmetric-zoomout':
        t0 = time.perf_counter()
        symmetry, symmetry_info = reflective_symmetry(reference.pos, reference.face, k=args.k_end,
                                                      return_info=True)
        symmetry_info['seconds'] = time.perf_counter() - t0
    sigmas = ([s * nearest_spacing(geodesic.matrix) for s in args.sigmas]
              if args.method == 'pmf' else None)
    t0 = time.perf_counter()
    ref_kernels = ([gaussian_kernel(geodesic.matrix, s) for s in sigmas]
                   if args.method == 'pmf' else None)
    ref_kernels_s = time.perf_counter() - t0

    def refine(mesh, p):
        if args.method == 'pmf':
            pos, face = mesh.pos.numpy(), mesh.face.numpy().T
            distances = heat_geodesic_matrix(pos, face, progress=False)
            mass = vertex_masses(pos, face, len(pos))
            return product_manifold_filter(p, distances, geodesic.matrix, mass, sigmas=sigmas,
                                           ref_kernels=ref_kernels)
        basis = laplacian_basis(mesh.pos, mesh.face, args.k_end, unit_area=True)
        if args.method == 'spectral-pmf':
            return spectral_product_manifold_filter(p, basis, ref_basis)
        if args.method == 'symmetric-zoomout':
            out, info = symmetric_zoomout(p, mesh.pos, mesh.face, reference.pos, reference.face,
                                          symmetry, basis, ref_basis, args.k_start, args.k_end,
                                          args.step, return_info=True)
            choices.append(info)
            return out
        return zoomout(p, basis, ref_basis, args.k_start, args.k_end, args.step)

    def scores(p, t):
        keep = t >= 0
        r = princeton_curve(p[keep], t[keep], geodesic)
        return {'acc_0': r['acc_0'], 'acc_0.01': r['acc_0.01'], 'mean_error': r['mean_error'],
                'thresholds': r['thresholds'].tolist(), 'curve': r['curve'].tolist()}

    refined, per_shape, choices = [], [], []
    short = ('acc_0', 'acc_0.01', 'mean_error')
    for name, mesh, p, t in zip(names, meshes, preds, targets):
        t0 = time.perf_counter()
        refined.append(np.asarray(refine(mesh, p), np.int64))
        t1 = time.perf_counter()
        before, after = scores(p, t), scores(refined[-1], t)
        per_shape.append({'name': name, 'refine_s': t1 - t0,
                          'before': {key: before[key] for key in short},
                          'after': {key: after[key] for key in short}})
        if choices:
            per_shape[-1]['symmetric_zoomout'] = choices[-1]
        print(f"{name}: acc@0 {before['acc_0']:.4f} -> {after['acc_0']:.4f}, "
              f"acc@0.01 {before['acc_0.01']:.4f} -> {after['acc_0.01']:.4f}, "
              f"mean error {before['mean_error']:.4f} -> {after['mean_error']:.4f} "
              f"({t1 - t0:.1f} s {args.method})", flush=True)

    given = sys.argv[1:] if argv is None else list(argv)
    flat_t = np.concatenate(targets)
    report = {
        'command': ' '.join(shlex.quote(a) for a in ['python', '-m', 'benchmarks', 'refine']
                            + given),
        'predictions': str(args.predictions),
        'source': source,
        'dataset': dataset,
        'split': args.split,
        'method': args.method,
        'parameters': ({'sigmas_in_spacings': args.sigmas, 'sigmas': sigmas}
                       if args.method == 'pmf' else
                       {'k': args.k_end, 'unit_area': True} if args.method == 'spectral-pmf' else
                       {'k_start': args.k_start, 'k_end': args.k_end, 'step': args.step,
                        'unit_area': True}),
        'reference_symmetry': symmetry_info,
        'num_shapes': len(names),
        'reference_basis_s': ref_basis_s,
        'reference_kernels_s': ref_kernels_s,
        'mean_time_per_shape_s': float(np.mean([r['refine_s'] for r in per_shape])),
        'before': scores(np.concatenate(preds), flat_t),
        'after': scores(np.concatenate(refined), flat_t),
        'per_shape': per_shape,
        'refined_predictions': str(out_npz),
    }
    stack = (np.concatenate if 'sizes' in data.files else np.stack)
    arrays = dict(pred=stack(refined).astype(np.int32), target=stack(targets).astype(np.int32),
                  names=np.asarray(names),
                  per_shape_acc_0=np.array([r['after']['acc_0'] for r in per_shape]))
    if 'sizes' in data.files:
        arrays['sizes'] = np.asarray(data['sizes'])
    atomic_write(out_npz, lambda f: np.savez_compressed(f, **arrays))
    write_json(args.out, report)
    b, a = report['before'], report['after']
    print(f"all {len(names)}: acc@0 {b['acc_0']:.4f} -> {a['acc_0']:.4f}, "
          f"acc@0.01 {b['acc_0.01']:.4f} -> {a['acc_0.01']:.4f}, "
          f"mean error {b['mean_error']:.4f} -> {a['mean_error']:.4f}; "
          f"{report['mean_time_per_shape_s']:.1f} s per shape; wrote {args.out}, {out_npz}")
    return report
