"""Pictures of FAUST correspondences and of the ALBO, one sub-command each.

    python -m benchmarks pictures transfer --pred PRED.npz --out pictures/
    python -m benchmarks pictures errors   --pred PRED.npz --out pictures/
    python -m benchmarks pictures curves   --pred A.npz B.npz --label A B --out pictures/
    python -m benchmarks pictures kernel   --out pictures/

``PRED.npz`` holds the per-vertex predictions on the test shapes:

* ``pred``   ``[S, N]`` int: the reference vertex each test vertex is mapped to;
* ``target`` ``[S, N]`` int: the true reference vertex (optional; default
  ``arange(N)``, FAUST's registrations share one vertex order);
* ``names``  ``[S]`` str: FAUST mesh names (``tr_reg_080`` ...), read from
  ``--faust`` (default ``$TORCH_ACS_FAUST`` or ``../shared/data/MPI-FAUST``).

``transfer`` colours the reference ``tr_reg_000`` by position and carries the
colours to each test shape through ``pred``; ``errors`` colours each test
shape by the geodesic error on the reference of its vertices' predictions
(:mod:`torch_acs.metrics`, normalised by sqrt(area) unless ``--normalise``);
``curves`` plots the Princeton accuracy curves of several runs (delegates to
``python -m benchmarks curves`` when given result JSON files); ``kernel``
draws the oriented ALBO kernels at one vertex for several angles (the paper's
Figure 1). ``--backend open3d`` needs Open3D with an off-screen (EGL or
Vulkan) driver; ``auto`` uses it when it works, else matplotlib.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np


from torch_acs.viz import figures  # noqa: E402
from torch_acs.viz.render import View  # noqa: E402

# A vertex on the front of the left thigh of tr_reg_000 (SMPL topology: the
# same vertex on every FAUST registration).
THIGH_VERTEX = 946


def load_predictions(path):
    """``(pred [S, N], target [S, N], names [S])`` from a prediction ``.npz``."""
    with np.load(path, allow_pickle=False) as z:
        if "pred" not in z:
            raise KeyError(f"{path}: no 'pred' array (found {sorted(z.files)})")
        pred = np.asarray(z["pred"], dtype=np.int64)
        if pred.ndim == 1:
            pred = pred[None]
        target = (np.asarray(z["target"], dtype=np.int64).reshape(pred.shape)
                  if "target" in z else np.broadcast_to(np.arange(pred.shape[1]), pred.shape))
        names = ([str(n) for n in z["names"]] if "names" in z
                 else [f"tr_reg_{80 + i:03d}" for i in range(len(pred))])
    if len(names) != len(pred):
        raise ValueError(f"{path}: {len(names)} names for {len(pred)} prediction rows")
    return pred, target, names


def _faust_reader(root):
    from torch_acs.datasets.faust import FAUSTSource, default_faust_root

    return FAUSTSource(default_faust_root() if root is None else root)


def _mesh_index(name: str) -> int:
    return int(str(name).rsplit("_", 1)[-1])


def _read_meshes(root, names):
    with _faust_reader(root).open() as read:
        meshes = [read(_mesh_index(n)) for n in names]
    return [m[0] for m in meshes], meshes[0][1]


def _select(args, count):
    if args.shapes is None:
        return list(range(min(count, args.max_shapes)))
    sel = [int(s) for s in args.shapes.split(",") if s.strip()]
    bad = [s for s in sel if not 0 <= s < count]
    if bad:
        raise SystemExit(f"--shapes {bad} out of range 0..{count - 1}")
    return sel


def _view(args):
    return View(azimuth=args.azimuth, elevation=args.elevation)


def cmd_transfer(args):
    pred, _, names = load_predictions(args.pred)
    sel = _select(args, len(pred))
    ref_name = f"tr_reg_{args.reference:03d}"
    shapes, face = _read_meshes(args.faust, [ref_name] + [names[i] for i in sel])
    out = Path(args.out) / "transfer.png"
    figures.transfer_figure(out, shapes[0], face, shapes[1:], [pred[i] for i in sel],
                            [names[i] for i in sel], ncols=args.ncols, view=_view(args),
                            backend=args.backend, reference_name=f"{ref_name} (reference)",
                            title=args.title)
    return [out]


def geodesic_errors_for(pred, target, ref_pos, face, normalise="sqrt_area", cache_dir=None):
    """Per-vertex errors ``[S, N]`` on the reference (:mod:`torch_acs.metrics`)."""
    from torch_acs.metrics import GeodesicDistances, geodesic_errors

    geo = GeodesicDistances(ref_pos, face, cache_dir=cache_dir)
    norm = None if normalise == "none" else normalise
    return geodesic_errors(pred, target, geo, norm).reshape(pred.shape), geo


def cmd_errors(args):
    pred, target, names = load_predictions(args.pred)
    sel = _select(args, len(pred))
    ref_name = f"tr_reg_{args.reference:03d}"
    shapes, face = _read_meshes(args.faust, [ref_name] + [names[i] for i in sel])
    errors, _ = geodesic_errors_for(pred[sel], target[sel], shapes[0], face, args.normalise,
                                    args.geodesic_cache)
    unit = {"sqrt_area": "geodesic error / sqrt(area)", "diameter": "geodesic error / diameter",
            "none": "geodesic error (mesh units)"}[args.normalise]
    out = Path(args.out) / "errors.png"
    figures.error_figure(out, shapes[1:], face, list(errors), [names[i] for i in sel],
                         vmax=args.vmax, ncols=args.ncols, view=_view(args),
                         backend=args.backend, label=unit, title=args.title)
    return [out]


def cmd_curves(args):
    out = Path(args.out) / "curves.png"
    if args.results:
        if args.label:
            raise SystemExit("--label is for --pred files; result JSONs carry their own labels")
        from benchmarks.results import curves

        curves.main([*args.results, "--out", str(out)] + (["--title", args.title]
                                                           if args.title else []))
        return [out]
    if not args.pred:
        raise SystemExit("give result JSON files or --pred NPZ files")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torch_acs.metrics import GeodesicDistances, princeton_curve

    labels = args.label or [Path(p).stem for p in args.pred]
    if len(labels) != len(args.pred):
        raise SystemExit(f"{len(labels)} labels for {len(args.pred)} prediction files")
    with _faust_reader(args.faust).open() as read:
        ref_pos, face = read(args.reference)
    geo = GeodesicDistances(ref_pos, face, cache_dir=args.geodesic_cache)
    fig, ax = plt.subplots(figsize=(4.5, 3.4), dpi=110)
    summary = {}
    for path, label in zip(args.pred, labels):
        pred, target, _ = load_predictions(path)
        res = princeton_curve(pred, target, geo, args.normalise)
        ax.plot(res["thresholds"], 100 * res["curve"], label=f"{label} ({100 * res['acc_0']:.1f}%)")
        summary[label] = {"acc_0": res["acc_0"], "acc_0.01": res["acc_0.01"],
                          "mean_error": res["mean_error"]}
    ax.set_xlabel("geodesic error / sqrt(area)" if args.normalise == "sqrt_area"
                  else f"geodesic error ({args.normalise})")
    ax.set_ylabel("% correspondences")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    print(json.dumps(summary, indent=1))
    return [out]


def cmd_kernel(args):
    with _faust_reader(args.faust).open() as read:
        pos, face = read(args.mesh)
    out = Path(args.out) / "kernel.png"
    what = (f"$T_{{{args.order}}}(\\tilde L_\\theta)\\,\\delta_x$" if args.order is not None
            else f"{args.K}-term Chebyshev heat filter (t={args.t:g})")
    title = args.title or (f"ALBO kernels at a thigh vertex of tr_reg_{args.mesh:03d}: {what}, "
                           f"$\\alpha$={args.alpha:g}; arrow: fast-diffusion axis")
    data = figures.kernel_figure(out, pos, face, args.vertex, alpha=args.alpha,
                                 num_angles=args.angles, K=args.K, t=args.t,
                                 radius=args.radius, order=args.order,
                                 curvature_smoothing=args.curvature_smoothing,
                                 backend=args.backend, title=title)
    for h, th in enumerate(data["theta"]):
        cos = abs(float(data["major_axis"][h] @ data["fast_axis"][h]))
        print(f"theta={np.degrees(th):6.1f} deg  elongation {data['elongation'][h]:.2f}  "
              f"|cos(kernel major axis, fast axis)| {cos:.3f}")
    print(f"isotropic          elongation {data['isotropic_elongation']:.2f}")
    return [out]


def build_parser():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp):
        sp.add_argument("--out", default="pictures", help="output folder (default: pictures)")
        sp.add_argument("--faust", default=None, help="MPI-FAUST root (default: "
                        "$TORCH_ACS_FAUST or ../shared/data/MPI-FAUST)")
        sp.add_argument("--backend", default="auto", choices=["auto", "matplotlib", "open3d"])
        sp.add_argument("--title", default=None)

    def shapes(sp):
        sp.add_argument("--pred", required=True, help="prediction .npz (pred, target, names)")
        sp.add_argument("--shapes", default=None,
                        help="comma-separated rows of the npz to draw (default: the first "
                             "--max-shapes)")
        sp.add_argument("--max-shapes", type=int, default=5)
        sp.add_argument("--ncols", type=int, default=6)
        sp.add_argument("--reference", type=int, default=0, help="reference mesh number")
        sp.add_argument("--azimuth", type=float, default=0.0)
        sp.add_argument("--elevation", type=float, default=0.0)

    t = sub.add_parser("transfer", help="colour transfer through the predicted map")
    common(t), shapes(t)
    t.set_defaults(func=cmd_transfer)

    e = sub.add_parser("errors", help="per-vertex geodesic error heat maps")
    common(e), shapes(e)
    e.add_argument("--vmax", type=float, default=0.1, help="top of the colour scale")
    e.add_argument("--normalise", default="sqrt_area", choices=["sqrt_area", "diameter", "none"])
    e.add_argument("--geodesic-cache", default=None)
    e.set_defaults(func=cmd_errors)

    c = sub.add_parser("curves", help="Princeton accuracy curves of several runs")
    common(c)
    c.add_argument("results", nargs="*", help="result JSON files (via python -m benchmarks curves)")
    c.add_argument("--pred", nargs="*", default=None, help="prediction .npz files")
    c.add_argument("--label", nargs="*", default=None)
    c.add_argument("--reference", type=int, default=0)
    c.add_argument("--normalise", default="sqrt_area", choices=["sqrt_area", "diameter", "none"])
    c.add_argument("--geodesic-cache", default=None)
    c.set_defaults(func=cmd_curves)

    k = sub.add_parser("kernel", help="oriented ALBO kernels at one vertex (Figure 1)")
    common(k)
    k.add_argument("--mesh", type=int, default=0, help="FAUST mesh number")
    k.add_argument("--vertex", type=int, default=THIGH_VERTEX)
    k.add_argument("--alpha", type=float, default=10.0)
    k.add_argument("--angles", type=int, default=4, help="number of angles H")
    k.add_argument("--K", type=int, default=16, help="Chebyshev terms of the heat filter")
    k.add_argument("--t", type=float, default=4.0, help="heat-filter time")
    k.add_argument("--order", type=int, default=None,
                   help="draw the single polynomial T_order instead of the heat filter")
    k.add_argument("--radius", type=float, default=0.17, help="zoom half-height (metres)")
    k.add_argument("--curvature-smoothing", type=int, default=10)
    k.set_defaults(func=cmd_kernel)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    start = time.perf_counter()
    outs = args.func(args)
    for o in outs:
        print(f"wrote {o} ({os.path.getsize(o) / 1024:.0f} KB) in "
              f"{time.perf_counter() - start:.1f} s")
    return outs
