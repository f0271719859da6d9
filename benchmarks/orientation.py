"""The shipped FAUST model on test shapes turned about the vertical axis.

    python -m benchmarks orientation --dataset faust_r --yaw 0 90 180 --zoomout-of raw orient \\
        --zoomout-yaw 0 180 --out results/remesh/orientation_auto.json

For every test shape of ``--dataset`` (a registered dataset whose reference is
the FAUST template: ``faust_r``, ``faust``) and every angle of ``--yaw``
(degrees; the shape turned about the vertical axis through its centroid,
:func:`torch_acs.pretrained.model.rotate_about_y`): the shipped model's map
as is (``raw``) and with ``orient=True`` (``orient``: four first passes from
turns of 0, 90, 180, 270 degrees estimate the turn from the torso, the last
pass sees the shape turned to face like the template), and for the angles of
``--zoomout-yaw`` the maps of ``--zoomout-of`` refined by ZoomOut
(``zoomout``, ``orient+zoomout``, the settings of
``predict(refine="zoomout")``; with ``--refine symmetric-zoomout`` by
:func:`torch_acs.refine.symmetric_zoomout` instead, keys ``symmetric-zoomout``,
``orient+symmetric-zoomout``); ``auto`` (and, when both are refined,
``auto+zoomout``) is what ``predict(orient="auto")`` returns: of the network's
two maps the one that tears fewer edges (:func:`torch_acs.metrics.tear_fraction`:
chosen without ground truth), refined or not.
Princeton protocol on the template (errors over sqrt(area); unlabelled
vertices skipped); ``per_shape`` in the JSON holds every map's mean error and
tear fraction. ``--weights`` scores another weights file.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch
from torch_geometric.data import Data

from benchmarks.report import save_result, script_command
from benchmarks.shipped import add_shipped_arguments, load_shipped
from torch_acs.metrics import princeton_scores, tear_fraction


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_shipped_arguments(p)
    p.add_argument("--yaw", type=float, nargs="+", default=[0, 90, 180, 270])
    p.add_argument("--zoomout-yaw", type=float, nargs="*", default=[0])
    p.add_argument("--zoomout-of", nargs="*", default=["raw", "orient"],
                   choices=["raw", "orient"], help="maps refined at --zoomout-yaw")
    p.add_argument("--refine", default="zoomout", choices=["zoomout", "symmetric-zoomout"],
                   help="refinement of the maps of --zoomout-of (as predict(refine=...))")
    args = p.parse_args(argv)
    from torch_acs.pretrained.model import ZOOMOUT_K, rotate_about_y, turned_is_less_torn
    from torch_acs.refine import laplacian_basis, symmetric_zoomout, zoomout

    model, shapes, template, geodesic = load_shipped(args)
    ref_basis = model._reference_basis(None)
    start, end, step = ZOOMOUT_K
    symmetry = model._reference_symmetry(None) if args.refine == "symmetric-zoomout" else None

    def refine(pred, shape, basis):
        if symmetry is None:
            return zoomout(pred, basis, ref_basis, start, end, step)
        return symmetric_zoomout(pred, shape.pos, shape.face, template.pos, template.face,
                                 symmetry, basis, ref_basis, start, end, step)

    collected, seconds, yaw_found, per_shape = {}, {}, {}, []
    for shape in shapes:
        name = str(getattr(shape, "name", "?"))
        target = shape.y.long()
        basis = None
        for yaw in args.yaw:
            mesh = Data(pos=rotate_about_y(shape.pos, math.radians(yaw)), face=shape.face)
            t0 = time.perf_counter()
            raw = model.predict(mesh)
            t1 = time.perf_counter()
            turned = model.oriented(mesh)
            oriented = model.scores(turned).argmax(dim=1)
            t2 = time.perf_counter()
            turn = turned_is_less_torn(shape, template.pos, raw, oriented)
            preds = {"raw": raw, "orient": oriented, "auto": oriented if turn else raw}
            if yaw in args.zoomout_yaw:
                if basis is None:  # intrinsic: the same for every turn
                    basis = laplacian_basis(shape.pos, shape.face, end, unit_area=True)
                name_of = {"raw": args.refine, "orient": f"orient+{args.refine}"}
                for method in args.zoomout_of:
                    preds[name_of[method]] = torch.from_numpy(
                        refine(preds[method].numpy(), shape, basis))
                if set(name_of.values()) <= set(preds):
                    preds[f"auto+{args.refine}"] = preds[name_of["orient" if turn else "raw"]]
            per_shape.append({"name": name, "yaw": yaw, "methods": {
                k: {"mean_error": princeton_scores(v, target, geodesic)["mean_error"],
                    "tear_fraction": tear_fraction(shape.pos, shape.face, template.pos, v)}
                for k, v in preds.items()}})
            for method, pred in preds.items():
                collected.setdefault(f"{yaw:g}", {}).setdefault(method, ([], []))
                collected[f"{yaw:g}"][method][0].append(pred)
                collected[f"{yaw:g}"][method][1].append(target)
            seconds.setdefault(f"{yaw:g}", {"raw": [], "orient": []})
            seconds[f"{yaw:g}"]["raw"].append(t1 - t0)
            seconds[f"{yaw:g}"]["orient"].append(t2 - t1)
            found = math.degrees(getattr(turned, "yaw", float("nan")))
            yaw_found.setdefault(f"{yaw:g}", []).append(found)
            print(f"{name} yaw {yaw:g}: orient turned it by {found:.0f} deg", flush=True)
    rows = {}
    for yaw, methods in collected.items():
        rows[yaw] = {"turn_found_deg": yaw_found[yaw],
                     "seconds_per_shape_median": {m: float(np.median(v))
                                                  for m, v in seconds[yaw].items()}}
        for method, (preds, targets) in methods.items():
            rows[yaw][method] = princeton_scores(torch.cat(preds), torch.cat(targets), geodesic)
        print(f"yaw {yaw:>4}: " + "; ".join(
            f"{m} mean {rows[yaw][m]['mean_error']:.4f}, acc@0.05 "
            f"{100 * rows[yaw][m]['acc_0.05']:.2f} %" for m in methods))
    result = {"command": script_command(argv, "orientation"), "dataset": args.dataset,
              "shapes": [str(getattr(s, "name", "?")) for s in shapes],
              "threads": args.threads, "refine": args.refine, "model": repr(model), "rows": rows,
              "per_shape": per_shape}
    save_result(args.out, result)
    return result
