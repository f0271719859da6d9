"""The shipped model's ``predict`` on a dataset's test shapes, with chosen options.

    python -m benchmarks predict --dataset faust_r --remeshes 1 4 \\
        --refine none symmetric-zoomout --out results/remesh/predict_remeshes.json

For every test shape of ``--dataset`` (a registered dataset whose reference is
the FAUST template: ``faust_r``, ``faust``), every ``--remeshes`` value and
every ``--refine`` choice: ``model.predict(shape, remeshes=R, refine=...)``,
scored by the Princeton protocol on the template (errors over sqrt(area);
unlabelled vertices skipped). Rows pool the shapes; ``per_shape`` holds each
shape's mean error; times are medians per shape.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from benchmarks.report import save_result, script_command
from benchmarks.shipped import add_shipped_arguments, load_shipped


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_shipped_arguments(p)
    p.add_argument("--remeshes", type=int, nargs="+", default=[1, 4])
    p.add_argument("--refine", nargs="+", default=["none"],
                   choices=["none", "zoomout", "symmetric-zoomout"])
    p.add_argument("--orient", default="false", choices=["false", "true", "auto", "upright"])
    args = p.parse_args(argv)
    from torch_acs.metrics import princeton_scores

    model, shapes, _, geodesic = load_shipped(args)
    orient = {"false": False, "true": True, "auto": "auto", "upright": "upright"}[args.orient]
    keys = [(r, refine) for r in args.remeshes for refine in args.refine]
    collected = {k: ([], []) for k in keys}
    seconds = {k: [] for k in keys}
    per_shape = []
    for shape in shapes:
        name = str(getattr(shape, "name", "?"))
        target = shape.y.long()
        row = {"name": name, "mean_error": {}}
        for key in keys:
            remeshes, refine = key
            t0 = time.perf_counter()
            pred = model.predict(shape, remeshes=remeshes, orient=orient,
                                 refine=None if refine == "none" else refine)
            seconds[key].append(time.perf_counter() - t0)
            collected[key][0].append(pred)
            collected[key][1].append(target)
            label = f"remeshes={remeshes} refine={refine}"
            row["mean_error"][label] = princeton_scores(pred, target, geodesic)["mean_error"]
            print(f"{name} {label}: mean error {row['mean_error'][label]:.4f} "
                  f"({seconds[key][-1]:.1f} s)", flush=True)
        per_shape.append(row)
    rows = {}
    for key, (preds, targets) in collected.items():
        label = f"remeshes={key[0]} refine={key[1]}"
        rows[label] = princeton_scores(torch.cat(preds), torch.cat(targets), geodesic)
        rows[label]["seconds_per_shape_median"] = float(np.median(seconds[key]))
        print(f"{label}: mean {rows[label]['mean_error']:.4f}, acc@0 "
              f"{100 * rows[label]['acc_0']:.2f} %, acc@0.05 {100 * rows[label]['acc_0.05']:.2f} %, "
              f"{rows[label]['seconds_per_shape_median']:.1f} s per shape")
    result = {"command": script_command(argv, "predict"), "dataset": args.dataset,
              "orient": args.orient, "shapes": [r["name"] for r in per_shape],
              "threads": args.threads, "model": repr(model), "rows": rows,
              "per_shape": per_shape}
    save_result(args.out, result)
    return result


if __name__ == "__main__":
    main()
