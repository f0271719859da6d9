"""Refine saved FAUST predictions (PMF or ZoomOut) and score them before and after.

    python -m benchmarks refine runs/acscnn/predictions.npz --method pmf --out runs/acscnn/pmf.json
    python -m benchmarks refine runs/acscnn/predictions.npz --method zoomout --out runs/acscnn/zoomout.json

Reads ``pred [S, N]``, ``target [S, N]`` and ``names [S]`` (``tr_reg_XXX``)
from the predictions file and refines every shape's map with

* ``pmf``: :func:`torch_acs.refine.product_manifold_filter`, Gaussian kernels
  of geodesic distance (the shape's all-pairs heat-method geodesics are
  computed for it, ~10 s per FAUST shape on one core; the reference's come
  from the geodesic cache, its kernels built once for all shapes), widths
  ``--sigmas`` times the reference's median vertex spacing;
* ``spectral-pmf``: :func:`torch_acs.refine.spectral_product_manifold_filter`
  (heat kernels in ``--k-end`` eigenfunctions);
* ``zoomout``: :func:`torch_acs.refine.zoomout` (``--k-start`` .. ``--k-end``),

then writes the Princeton
scores (``acc_0``, ``acc_0.01``, mean error, curve) before and after, the
timings and the command to ``--out`` (JSON), and the refined predictions to
``--out-npz`` (default: ``--out`` with the suffix ``.npz``).
"""
from __future__ import annotations

import argparse
import json
import re
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.report import write_json
from torch_acs.utils.files import atomic_write
from torch_acs.datasets.faust import default_faust_root, load_faust_mesh
from torch_acs.metrics import GeodesicDistances, princeton_curve
from torch_acs.geometry.mesh import vertex_masses
from torch_acs.metrics.geodesic import heat_geodesic_matrix
from torch_acs.refine import (gaussian_kernel, laplacian_basis, nearest_spacing,
                              product_manifold_filter, spectral_product_manifold_filter, zoomout)

REFERENCE = 0


def _mesh_index(name: str) -> int:
    match = re.fullmatch(r'tr_reg_(\d{3})', str(name))
    if match is None:
        raise ValueError(f"cannot read a FAUST mesh index from the name '{name}'")
    return int(match.group(1))


def _source_run(predictions: Path):
    """Model, dataset, epochs and config of the run that wrote ``predictions``
    (its ``result.json`` beside it), or None."""
    path = Path(predictions).with_name('result.json')
    if not path.exists():
        return None
    res = json.loads(path.read_text(encoding='utf-8'))
    return {key: res.get(key) for key in ('model', 'dataset', 'epochs', 'config', 'command')}


def _scores(pred, target, geodesic):
    r = princeton_curve(pred, target, geodesic)
    return {'acc_0': r['acc_0'], 'acc_0.01': r['acc_0.01'], 'mean_error': r['mean_error'],
            'thresholds': r['thresholds'].tolist(), 'curve': r['curve'].tolist()}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('predictions', type=Path, help='npz with pred, target, names')
    parser.add_argument('--root', type=Path, default=None,
                        help='MPI-FAUST folder or zip (default: default_faust_root())')
    parser.add_argument('--method', choices=('pmf', 'spectral-pmf', 'zoomout'), default='pmf')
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
    root = default_faust_root() if args.root is None else args.root

    data = np.load(args.predictions)
    pred, target = np.asarray(data['pred'], np.int64), np.asarray(data['target'], np.int64)
    names = [str(n) for n in data['names']]
    if pred.shape != target.shape or pred.ndim != 2 or len(names) != len(pred):
        raise SystemExit(f'expected pred [S, N], target [S, N], names [S]; got '
                         f'{pred.shape}, {target.shape}, {len(names)}')
    indices = [_mesh_index(n) for n in names]

    reference = load_faust_mesh(REFERENCE, root)
    if pred.shape[1] != reference.num_nodes:
        raise SystemExit(f'predictions have N={pred.shape[1]}, FAUST has {reference.num_nodes}')
    geodesic = GeodesicDistances(reference.pos, reference.face, cache_dir=args.geodesic_cache,
                                 progress=False)
    t0 = time.perf_counter()
    ref_basis = (None if args.method == 'pmf'
                 else laplacian_basis(reference.pos, reference.face, args.k_end))
    ref_basis_s = time.perf_counter() - t0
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
        basis = laplacian_basis(mesh.pos, mesh.face, args.k_end)
        if args.method == 'spectral-pmf':
            return spectral_product_manifold_filter(p, basis, ref_basis)
        return zoomout(p, basis, ref_basis, args.k_start, args.k_end, args.step)

    refined = np.empty_like(pred)
    per_shape = []
    for s, (name, index) in enumerate(zip(names, indices)):
        mesh = load_faust_mesh(index, root)
        t0 = time.perf_counter()
        refined[s] = refine(mesh, pred[s])
        t1 = time.perf_counter()
        before = princeton_curve(pred[s], target[s], geodesic)
        after = princeton_curve(refined[s], target[s], geodesic)
        row = {'name': name, 'refine_s': t1 - t0,
               'before': {key: before[key] for key in ('acc_0', 'acc_0.01', 'mean_error')},
               'after': {key: after[key] for key in ('acc_0', 'acc_0.01', 'mean_error')}}
        per_shape.append(row)
        print(f"{name}: acc@0 {before['acc_0']:.4f} -> {after['acc_0']:.4f}, "
              f"acc@0.01 {before['acc_0.01']:.4f} -> {after['acc_0.01']:.4f}, "
              f"mean error {before['mean_error']:.4f} -> {after['mean_error']:.4f} "
              f"({t1 - t0:.1f} s {args.method})", flush=True)

    given = sys.argv[1:] if argv is None else list(argv)
    report = {
        'command': ' '.join(shlex.quote(a) for a in ['python', '-m', 'benchmarks.refine'] + given),
        'predictions': str(args.predictions),
        'source': _source_run(args.predictions),
        'method': args.method,
        'parameters': ({'sigmas_in_spacings': args.sigmas, 'sigmas': sigmas}
                       if args.method == 'pmf' else
                       {'k': args.k_end} if args.method == 'spectral-pmf' else
                       {'k_start': args.k_start, 'k_end': args.k_end, 'step': args.step}),
        'num_shapes': len(names),
        'reference_basis_s': ref_basis_s,
        'reference_kernels_s': ref_kernels_s,
        'mean_time_per_shape_s': float(np.mean([r['refine_s'] for r in per_shape])),
        'before': _scores(pred, target, geodesic),
        'after': _scores(refined, target, geodesic),
        'per_shape': per_shape,
        'refined_predictions': str(out_npz),
    }
    atomic_write(out_npz, lambda f: np.savez_compressed(
        f, pred=refined.astype(np.int32), target=target.astype(np.int32),
        names=np.asarray(names), per_shape_acc_0=np.array([r['after']['acc_0'] for r in per_shape])))
    write_json(args.out, report)
    b, a = report['before'], report['after']
    print(f"all {len(names)}: acc@0 {b['acc_0']:.4f} -> {a['acc_0']:.4f}, "
          f"acc@0.01 {b['acc_0.01']:.4f} -> {a['acc_0.01']:.4f}, "
          f"mean error {b['mean_error']:.4f} -> {a['mean_error']:.4f}; "
          f"{report['mean_time_per_shape_s']:.1f} s per shape; wrote {args.out}, {out_npz}")
    return report
