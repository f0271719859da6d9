"""Export a finished run as bundled weights for :mod:`torch_acs.pretrained`.

    python -m benchmarks export runs/r3a_best --out torch_acs/pretrained/weights/faust_correspondence.pt
    python -m benchmarks export runs/acscnn_paper_s0 --out torch_acs/pretrained/weights/faust_acscnn_paper.pt --fixed-connectivity ../shared/data/MPI-FAUST/training/registrations/tr_reg_000.ply

Writes the network's weights with the run's configuration and, as ``info``,
its training command, epochs, wall time, machine and the test accuracies of
its ``result.json`` (the Princeton figures on the run's test dataset).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from torch_acs.experiment import RunConfig, build_run_model, load_checkpoint
from torch_acs.pretrained import export_weights


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks export",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="run folder with checkpoint.pt and a complete result.json")
    p.add_argument("--out", required=True, help="weights file to write")
    p.add_argument("--trained-on", default=None, help="description (default: the dataset)")
    p.add_argument("--fixed-connectivity", metavar="MESH", default=None,
                   help="the network is valid only on this mesh file's triangulation (a "
                        "constant-input model of the FAUST registrations): record its "
                        "connectivity_signature, so that predict refuses other meshes")
    args = p.parse_args(argv)
    run = Path(args.run)
    result = json.loads((run / "result.json").read_text())
    if not result.get("complete"):
        raise SystemExit(f"{run}: the run has not finished")
    ckpt = load_checkpoint(run / "checkpoint.pt")
    cfg = RunConfig.from_dict(ckpt["config"])
    num_classes = int(result["data"]["num_nodes"])
    net = build_run_model(cfg, num_classes)
    net.load_state_dict(ckpt["model"])
    curve = result["princeton"]
    thresholds = curve["thresholds"]
    at = {r: curve["curve"][min(range(len(thresholds)), key=lambda i: abs(thresholds[i] - r))]
          for r in (0.0, 0.01, 0.02, 0.05, 0.1)}
    info = {"num_classes": num_classes, "trained_on": args.trained_on or result["dataset"],
            "epochs": result["epochs"], "commands": result["commands"],
            "wall_time_s": result["wall_time_s"], "machine": result["machine"]["cpu_model"],
            "test_dataset": result["data"].get("test", {}).get("name", result["dataset"]),
            "test_accuracy": {f"r={r:g}": v for r, v in at.items()},
            "test_mean_error": curve.get("mean_error")}
    if args.fixed_connectivity:
        from torch_acs.io import read_mesh
        from torch_acs.pretrained import connectivity_signature

        mesh = read_mesh(args.fixed_connectivity)
        if mesh.num_nodes != num_classes:
            raise SystemExit(f"{args.fixed_connectivity} has {mesh.num_nodes} vertices, the "
                             f"network predicts {num_classes} classes")
        info["connectivity"] = connectivity_signature(mesh.face, mesh.num_nodes)
    export_weights(args.out, net, cfg.to_dict(), info)
    size = Path(args.out).stat().st_size
    print(f"{args.out}: {size / 2 ** 20:.1f} MiB, {sum(v.numel() for v in net.state_dict().values()):,} "
          f"values; info {json.dumps(info['test_accuracy'])}")
    return 0
