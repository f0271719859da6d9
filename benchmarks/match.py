"""The shipped model's ``match``: a dataset's test shapes mapped to its reference mesh, or to each other.

    python -m benchmarks match --dataset scape --up +x --orient true \\
        --refine none zoomout symmetric-zoomout --out results/scape/match_shipped.json

For every test shape of ``--dataset`` (any registered dataset; for SCAPE the
reference is ``mesh000``, for FAUST_r the template ``tr_reg_000``) and every
``--refine`` choice: ``model.match(shape, reference, refine=..., orient=...)``,
a map to the reference's vertices *without training on the dataset*, scored by
the dataset's Princeton protocol (geodesic error on the reference over
sqrt(area); unlabelled vertices skipped). ``--up`` first turns every mesh, the
reference included, by the rotation of
:data:`torch_acs.pretrained.model.UP_TURNS` that takes that axis to +y (the
dataset's up axis, known to whoever has the data; ``--orient upright`` finds it
per mesh instead). ``--pairs`` (``consecutive``) maps test shape ``i`` to test
shape ``i + 1`` (cyclically: every shape once as source and once as target),
``--pairs all`` every test shape ``i`` to every later one ``j > i`` (190 pairs
for FAUST_r's 20), instead; pairs are scored on the target, the vertices that
carry the same reference label being the truth (:func:`same_label_vertex`).
``--scan-views V`` replaces every test shape (not the reference) by a raw
simulated scan of it, what ``V`` orthographic views record
(:class:`torch_acs.transforms.SimulatedScan` with nothing repaired, the first
view at a turn seeded by ``--scan-seed`` and the shape's place in the test
list, so a shape is the same scan as source and as target): ``match`` gets the
holed scans, as a user's scanner writes them, and repairs them itself (the
model's defaults); errors are measured on the closed shapes, over the source
vertices whose true counterpart the target's scan recorded (``scored`` gives
their share). Rows pool the shapes; ``per_shape`` holds each shape's mean
error; times are medians per shape (both meshes' network passes included
unless the target's was kept from the last pair; the remeshes are cached, as
in training runs, unless ``--no-remesh-cache``).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from torch_geometric.data import Data

from benchmarks.report import save_result, script_command

REFINES = ("none", "zoomout", "symmetric-zoomout")


def same_label_vertex(source_labels: torch.Tensor, target_labels: torch.Tensor) -> torch.Tensor:
    """``[N_source]``: for every source vertex, the lowest target vertex with the
    same reference label, ``-1`` where the source vertex is unlabelled or no
    target vertex has its label (both left out of the scores)."""
    target_labels = target_labels.numpy()
    labelled = np.flatnonzero(target_labels >= 0)
    labels, first = np.unique(target_labels[labelled], return_index=True)  # lowest vertex
    source_labels = source_labels.numpy()
    out = np.full(len(source_labels), -1, dtype=np.int64)
    if len(labels):
        at = np.searchsorted(labels, source_labels).clip(max=len(labels) - 1)
        found = (source_labels >= 0) & (labels[at] == source_labels)
        out[found] = labelled[first[at[found]]]
    return torch.from_numpy(out)


def scanned(shape: Data, num_views: int, seed: int, up: int = 1):
    """``(scan, recorded)``: the raw scan (pos, face) of ``shape`` that
    ``num_views`` views record about the vertical axis ``up`` (0, 1, 2: x, y, z;
    nothing repaired) and ``recorded [N_scan]``, the vertex of ``shape`` that
    each scan vertex is."""
    from torch_acs.transforms import SimulatedScan

    scan = SimulatedScan(num_views, up, min_piece_area=None, max_hole_perimeter=None,
                         seed=seed)(
        Data(pos=shape.pos.double(), face=shape.face, y=torch.arange(shape.num_nodes)))
    recorded = scan.y.long()
    if (recorded < 0).any():  # pragma: no cover - only closed holes get new vertices
        raise RuntimeError("the unrepaired scan has vertices that the shape lacks")
    return Data(pos=scan.pos, face=scan.face), recorded


def pair_jobs(count: int, pairs: str):
    """``[(source, target)]`` test-list indices: ``consecutive``, ``i -> i + 1``
    cyclically; ``all``, ``i -> j`` for every ``i < j``, grouped by target (so
    each target's network pass and geodesics serve all its sources)."""
    if pairs == "consecutive":
        return [(i, (i + 1) % count) for i in range(count)]
    if pairs == "all":
        return [(i, j) for j in range(count) for i in range(j)]
    raise ValueError(f"pairs must be 'consecutive' or 'all', got {pairs!r}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dataset", default="scape")
    p.add_argument("--limit", type=int, default=None, help="first N test shapes only")
    p.add_argument("--weights", default=None, help="weights file (default: the shipped one)")
    p.add_argument("--up", default="+y", choices=["+y", "-y", "+x", "-x", "+z", "-z"],
                   help="the meshes' up axis, turned to +y before matching")
    p.add_argument("--orient", default="false", choices=["false", "true", "auto", "upright"])
    p.add_argument("--pairs", nargs="?", const="consecutive", default=None,
                   choices=["consecutive", "all"],
                   help="map test shapes to each other instead of to the reference: shape i "
                        "to i + 1 (consecutive, cyclically; the default of a bare --pairs) or "
                        "to every j > i (all)")
    p.add_argument("--scan-views", type=int, default=0,
                   help="replace each test shape by its raw simulated scan from this many "
                        "views (default 0: the whole shapes)")
    p.add_argument("--scan-seed", type=int, default=0)
    p.add_argument("--refine", nargs="+", default=["zoomout"], choices=REFINES)
    p.add_argument("--no-remesh-cache", action="store_true",
                   help="remesh every time (default: cache the remeshes as training runs do)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="JSON report")
    args = p.parse_args(argv)
    if args.scan_views < 0:
        p.error("--scan-views must be >= 0")
    torch.set_num_threads(args.threads)
    from torch_acs.experiment import RunConfig, get_dataset
    from torch_acs.experiment.data import remesh_cache_dir
    from torch_acs.metrics import GeodesicDistances, error_scores, geodesic_errors
    from torch_acs.pretrained import faust_correspondence, load_weights
    from torch_acs.pretrained.model import UP_TURNS, turned_about_centroid

    model = faust_correspondence() if args.weights is None else load_weights(args.weights)
    if not args.no_remesh_cache:  # each shape is remeshed once for all --refine choices
        model.remesh_cache = remesh_cache_dir(RunConfig())
    shapes, reference, _ = get_dataset(args.dataset).loader(
        RunConfig(dataset=args.dataset, progress=False), "test", None, None)
    shapes = shapes[:args.limit] if args.limit else shapes
    turn = torch.tensor(UP_TURNS[args.up], dtype=torch.float64)
    up_axis = "xyz".index(args.up[1])
    scans = [scanned(shape, args.scan_views, args.scan_seed + i, up_axis) if args.scan_views else
             (shape, torch.arange(shape.num_nodes)) for i, shape in enumerate(shapes)]

    def upright(mesh):
        pos = mesh.pos.double()
        return Data(pos=pos if args.up == "+y" else turned_about_centroid(pos, turn),
                    face=mesh.face)

    if args.pairs:  # truth: the target's vertices labelled alike, errors on the target
        jobs = pair_jobs(len(shapes), args.pairs)
    else:  # one target for every shape: its geodesics and turn once
        jobs = [(i, None) for i in range(len(shapes))]
        geodesic = GeodesicDistances(reference.pos, reference.face, progress=False)
        upright_target, target_recorded = upright(reference), None
    orient = {"false": False, "true": True, "auto": "auto", "upright": "upright"}[args.orient]
    errors = {r: [] for r in args.refine}
    seconds = {r: [] for r in args.refine}
    per_shape, scored, last_target = [], [], None
    for i, j in jobs:
        shape, (scan, recorded) = shapes[i], scans[i]
        name = str(getattr(shape, "name", "?"))
        truth = shape.y.long()[recorded]
        if j is not None:
            target, (target_scan, target_recorded) = shapes[j], scans[j]
            name += " -> " + str(getattr(target, "name", "?"))
            truth = same_label_vertex(truth, target.y.long())
            seen = torch.zeros(target.num_nodes, dtype=torch.bool)
            seen[target_recorded] = True
            truth[(truth >= 0) & ~seen[truth.clamp(min=0)]] = -1  # not in the target's scan
            if j != last_target:
                geodesic = GeodesicDistances(target.pos, target.face, progress=False)
                upright_target, last_target = upright(target_scan), j
        scored.append(float((truth >= 0).float().mean()))
        source = upright(scan)
        row = {"name": name, "vertices": int(scan.num_nodes), "scored": scored[-1],
               "mean_error": {}}
        for refine in args.refine:
            t0 = time.perf_counter()
            pred = model.match(source, upright_target, orient=orient,
                               refine=None if refine == "none" else refine)
            seconds[refine].append(time.perf_counter() - t0)
            if target_recorded is not None:
                pred = target_recorded[pred]  # a vertex of the target's scan -> of the target
            errors[refine].append(geodesic_errors(pred, truth, geodesic))
            row["mean_error"][refine] = float(errors[refine][-1].mean())
            print(f"{name} refine={refine}: mean error {row['mean_error'][refine]:.4f} "
                  f"({seconds[refine][-1]:.1f} s)", flush=True)
        per_shape.append(row)
    rows = {}
    for refine in args.refine:
        rows[refine] = error_scores(np.concatenate(errors[refine]))
        rows[refine]["seconds_per_shape_median"] = float(np.median(seconds[refine]))
        r = rows[refine]
        print(f"refine={refine}: mean {r['mean_error']:.4f}, acc@0 {100 * r['acc_0']:.2f} %, "
              f"acc@0.05 {100 * r['acc_0.05']:.2f} %, {r['seconds_per_shape_median']:.1f} s "
              f"per shape")
    result = {"command": script_command(argv, "match"), "dataset": args.dataset,
              "pairs": args.pairs or False, "scan_views": args.scan_views,
              "scan_seed": args.scan_seed if args.scan_views else None,
              "up": args.up, "orient": args.orient,
              "threads": args.threads, "reference_vertices": int(reference.num_nodes),
              "scored_share_mean": float(np.mean(scored)),
              "shapes": [r["name"] for r in per_shape], "model": repr(model), "rows": rows,
              "per_shape": per_shape}
    save_result(args.out, result)
    return result


if __name__ == "__main__":
    main()
