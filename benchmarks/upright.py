"""The shipped FAUST model on test shapes that are not +y up: the torso-fit warning and ``orient="upright"``.

    python -m benchmarks upright --shapes 80 81 82 83 84 --out results/remesh/upright.json

Every FAUST test registration of ``--shapes`` is remeshed to about
``--vertices`` vertices (as in ``benchmarks resolution``) and rotated about its
centroid by each turn of ``--turns``: ``as-given``, ``yaw90`` / ``yaw180`` /
``yaw270`` (about +y), ``z-up`` (its +y becomes +z, as many scanners write
bodies), ``upside-down``, ``x-up``, ``tilt30`` (30 degrees about x). For each:
the map of ``predict(mesh)``, its torso-fit residual and the angle of the fitted
rotation (:func:`torch_acs.pretrained.model.torso_fit`) and whether ``predict``
warned (residual over :data:`~torch_acs.pretrained.model.UPRIGHT_RESIDUAL`, or
a turn over :data:`~torch_acs.pretrained.model.TURNED_DEGREES`); for the
turns of ``--upright-turns`` also the map of ``predict(mesh, orient="upright")``
(25 network passes), and for those of ``--oriented-turns`` that of
``predict(mesh, orient=True)`` (5 passes, turns about +y only). Princeton protocol on the template (errors over sqrt(area)),
labels carried by closest point; ``per_shape`` holds every map's figures.
"""
from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
import torch
from torch_geometric.data import Data

from benchmarks.report import save_result, script_command

TURNS = ("as-given", "yaw90", "yaw180", "yaw270", "z-up", "upside-down", "x-up", "tilt30")


def turn_matrix(name: str) -> np.ndarray:
    """The rotation ``R`` (``R @ p``) of turn ``name`` (see the module's docstring)."""
    from torch_acs.pretrained.model import UP_TURNS

    def about(axis, degrees):
        a = np.radians(degrees)
        c, s = np.cos(a), np.sin(a)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        r = np.eye(3)
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
        return r

    if name.startswith("yaw"):
        return about(1, float(name[3:]))
    if name == "tilt30":
        return about(0, 30.0)
    # the inverse (transpose) of the turn that brings that axis back to +y
    up = {"as-given": "+y", "z-up": "+z", "upside-down": "-y", "x-up": "+x"}[name]
    return np.array(UP_TURNS[up], dtype=np.float64).T


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--shapes", type=int, nargs="+", default=list(range(80, 90)))
    p.add_argument("--vertices", type=int, default=3000)
    p.add_argument("--turns", nargs="+", choices=TURNS, default=list(TURNS))
    p.add_argument("--upright-turns", nargs="*", choices=TURNS,
                   default=["as-given", "yaw180", "z-up", "upside-down", "tilt30"])
    p.add_argument("--oriented-turns", nargs="*", choices=TURNS, default=[])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default=None, help="JSON report")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    from benchmarks.resolution import remeshed_shape
    from torch_acs.datasets.faust import load_faust_mesh
    from torch_acs.metrics import GeodesicDistances, princeton_scores
    from torch_acs.pretrained import faust_correspondence
    from torch_acs.pretrained.model import (TURNED_DEGREES, UPRIGHT_RESIDUAL,
                                            rotation_degrees, torso_fit, torso_mask,
                                            turned_about_centroid)

    model = faust_correspondence()
    _, template = model._reference(None)
    mask = torso_mask(template.pos)
    geodesic = GeodesicDistances(template.pos, template.face, progress=False)
    collected, per_shape, seconds = {}, [], []

    def score(key, pred, target):
        collected.setdefault(key, ([], []))
        collected[key][0].append(pred)
        collected[key][1].append(target)
        return princeton_scores(pred, target, geodesic)["mean_error"]

    for index in args.shapes:
        reg = load_faust_mesh(index)
        mesh, labels = remeshed_shape(reg.pos.double().numpy(), reg.face.numpy().T,
                                      args.vertices, seed=args.seed + index)
        row = {"name": f"tr_reg_{index:03d}", "vertices": mesh.num_nodes}
        for turn in args.turns:
            shape = Data(pos=turned_about_centroid(mesh.pos, turn_matrix(turn)), face=mesh.face)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                pred = model.predict(shape)
            warned = [w for w in caught if "reference's torso" in str(w.message)]
            residual, degrees = float("inf"), None
            if int(mask[pred].sum()) >= 10:
                residual, rotation = torso_fit(shape.pos, template.pos, pred, mask)
                degrees = rotation_degrees(rotation)
            cell = {"mean_error": score(f"{turn} plain", pred, labels),
                    "torso_residual": residual, "torso_turn_degrees": degrees,
                    "warned": bool(warned),
                    "warned_as": ("turned" if warned and "turned by" in str(warned[0].message)
                                  else "residual" if warned else None)}
            if turn in args.upright_turns:
                t0 = time.perf_counter()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    up = model.predict(shape, orient="upright")
                seconds.append(time.perf_counter() - t0)
                cell["upright_mean_error"] = score(f"{turn} upright", up, labels)
            if turn in args.oriented_turns:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    facing = model.predict(shape, orient=True)
                cell["oriented_mean_error"] = score(f"{turn} oriented", facing, labels)
            row[turn] = cell
            print(f"{row['name']} {turn}: plain {cell['mean_error']:.4f} (residual "
                  f"{residual:.3f}, turn {degrees or 0:.0f} deg, warned {cell['warned_as']})"
                  + "".join(f", {how} {cell[how + '_mean_error']:.4f}"
                            for how in ("upright", "oriented") if how + "_mean_error" in cell),
                  flush=True)
        per_shape.append(row)
    rows = {key: princeton_scores(torch.cat(preds), torch.cat(targets), geodesic)
            for key, (preds, targets) in collected.items()}
    warned = {turn: int(sum(r[turn]["warned"] for r in per_shape)) for turn in args.turns}
    warned_as_turned = {turn: int(sum(r[turn]["warned_as"] == "turned" for r in per_shape))
                        for turn in args.turns}
    for key, r in rows.items():
        print(f"{key:>20}: mean {r['mean_error']:.4f}, acc@0.05 {100 * r['acc_0.05']:.2f} %")
    print("warned (of", len(per_shape), "shapes):", warned, "of which as turned:",
          warned_as_turned)
    result = {"command": script_command(argv, "upright"), "shapes": args.shapes,
              "vertices": args.vertices, "turns": args.turns,
              "upright_turns": args.upright_turns, "oriented_turns": args.oriented_turns,
              "seed": args.seed, "threads": args.threads,
              "upright_residual": UPRIGHT_RESIDUAL, "turned_degrees": TURNED_DEGREES,
              "model": repr(model),
              "seconds_per_upright_map_median": float(np.median(seconds)) if seconds else None,
              "rows": rows, "warned": warned, "warned_as_turned": warned_as_turned,
              "per_shape": per_shape}
    save_result(args.out, result)
    return result


if __name__ == "__main__":
    main()
