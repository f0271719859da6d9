"""The shipped FAUST model on test shapes remeshed to other resolutions.

    python -m benchmarks resolution --shapes 80-99 --vertices 1500 3000 6000 12000 \\
        --out results/remesh/resolution.json

For every FAUST test registration of ``--shapes`` and every ``--vertices`` count
``n``: the registration remeshed isotropically to about ``n`` vertices
(:func:`torch_acs.geometry.remesh.isotropic_remesh`, deterministic), labelled by
closest point on the registration (the template vertex of the nearest corner),
its vertices shuffled; then ``torch_acs.pretrained.faust_correspondence()
.predict`` (and, with ``--refine``, ``predict(..., refine="zoomout")``), scored
with the Princeton protocol on the template (errors over sqrt(area)).  The
registration itself (6,890 vertices, its own labels) is the row ``as is``.
The model remeshes every input to about 4000 vertices itself, so this measures
the whole pipeline at input resolutions it was not trained on.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from torch_geometric.data import Data

from benchmarks.report import save_result, script_command
from torch_acs.metrics import princeton_scores


def parse_shapes(text: str):
    """``"80-99"`` or ``"80,85,90"`` -> list of ints."""
    out = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def remeshed_shape(pos: np.ndarray, face: np.ndarray, vertices: int, seed: int,
                   scale: float = 1.0, shift=(0.0, 0.0, 0.0)):
    """``(Data(pos, face), labels)``: the mesh remeshed to about ``vertices``
    vertices, shuffled (order seeded by ``seed``), with the template vertex of
    every new vertex; positions ``scale * p + shift`` (in float64, then float32)."""
    from torch_acs.geometry.remesh import (carry_labels, closest_point_map, isotropic_remesh,
                                           resolution_edge_length)

    new_pos, new_face = isotropic_remesh(pos, face, resolution_edge_length(pos, face, vertices))
    fi, bary = closest_point_map(pos, face, new_pos)
    labels = carry_labels(np.arange(len(pos)), face, fi, bary)
    order = np.random.default_rng(seed).permutation(len(new_pos))
    mesh = Data(pos=torch.tensor(scale * new_pos[order] + np.asarray(shift), dtype=torch.float32),
                face=torch.tensor(np.argsort(order)[new_face].T.copy()))
    return mesh, torch.as_tensor(labels[order])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--shapes", default="80-99", help="FAUST registrations, e.g. 80-99")
    p.add_argument("--vertices", type=int, nargs="+", default=[1500, 3000, 6000, 12000])
    p.add_argument("--refine", action="store_true", help="also score refine='zoomout'")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="JSON report")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    from torch_acs.datasets.faust import load_faust_mesh
    from torch_acs.metrics import GeodesicDistances
    from torch_acs.pretrained import faust_correspondence

    model = faust_correspondence()
    template = load_faust_mesh(0)
    geodesic = GeodesicDistances(template.pos, template.face, progress=False)
    shapes = parse_shapes(args.shapes)
    settings = ["as is"] + [int(n) for n in args.vertices]
    methods = ["raw"] + (["zoomout"] if args.refine else [])
    collected = {str(s): {m: ([], []) for m in methods} for s in settings}
    sizes = {str(s): [] for s in settings}
    seconds = {str(s): {m: [] for m in methods} for s in settings}
    for index in shapes:
        reg = load_faust_mesh(index)
        pos, face = reg.pos.double().numpy(), reg.face.numpy().T
        for setting in settings:
            if setting == "as is":
                mesh, target = Data(pos=reg.pos, face=reg.face), torch.arange(reg.num_nodes)
            else:
                mesh, target = remeshed_shape(pos, face, setting, seed=index)
            key = str(setting)
            sizes[key].append(mesh.num_nodes)
            for method in methods:
                t0 = time.perf_counter()
                pred = model.predict(mesh, refine=None if method == "raw" else method)
                seconds[key][method].append(time.perf_counter() - t0)
                collected[key][method][0].append(pred)
                collected[key][method][1].append(target)
            print(f"tr_reg_{index:03d} {key}: {mesh.num_nodes} vertices, "
                  + ", ".join(f"{m} {np.median(seconds[key][m][-1:]):.1f} s" for m in methods),
                  flush=True)
    rows = {}
    for key in collected:
        rows[key] = {"vertices_median": int(np.median(sizes[key])),
                     "vertices_range": [int(min(sizes[key])), int(max(sizes[key]))]}
        for method in methods:
            preds, targets = collected[key][method]
            rows[key][method] = princeton_scores(torch.cat(preds), torch.cat(targets), geodesic)
            rows[key][method]["seconds_per_mesh_median"] = float(np.median(seconds[key][method]))
        print(f"{key:>6}: " + "; ".join(
            f"{m} mean {rows[key][m]['mean_error']:.4f}, acc@0.05 "
            f"{100 * rows[key][m]['acc_0.05']:.2f} %" for m in methods))
    result = {"command": script_command(argv, "resolution"), "shapes": shapes,
              "threads": args.threads, "model": repr(model), "rows": rows}
    save_result(args.out, result)
    return result
