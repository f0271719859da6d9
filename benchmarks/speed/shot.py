"""SHOT descriptors per mesh (issue 14, target <= 0.5 s per FAUST mesh).

    python -m benchmarks speed shot --reps 5 --out results/shot_speed.json

Times :class:`torch_acs.transforms.SHOTTransform` (default radius, 0.05
sqrt(area)) on FAUST registrations, an independently remeshed FAUST_r shape
and a SCAPE pose (``--meshes`` to choose files), interleaved, median CPU and
wall seconds per mesh, with the neighbour-pair count that sets the cost.
There is no second SHOT implementation on PyPI to time beside it (PCL's is
C++ only), so the figure is compared with the target, not with a competitor.
The descriptor is plain numpy on one thread; BLAS threads play no part.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

from benchmarks.report import script_command, write_json
from benchmarks.speed.meshes import read_meshes
from benchmarks.timing import cpu_model, rotated


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--meshes", nargs="+", default=None, help="mesh files (default: FAUST "
                   "tr_reg_000 and 080, FAUST_r tr_reg_080, SCAPE mesh000)")
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--out", default=None, help="JSON report")
    args = p.parse_args(argv)

    import numpy as np

    from torch_acs.geometry.shot import default_shot_radius, shot_neighbor_pairs
    from torch_acs.transforms import SHOTTransform

    meshes = read_meshes(args.meshes)
    transform = SHOTTransform()
    for data in meshes.values():  # warm-up (imports, first allocations)
        transform(data.clone())
        break
    cpu = {name: [] for name in meshes}
    wall = {name: [] for name in meshes}
    for r in range(args.reps):
        for name in rotated(list(meshes), r):
            data = meshes[name].clone()
            t0, c0 = time.perf_counter(), time.process_time()
            out = transform(data)
            wall[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
            assert out.x.shape == (data.num_nodes, 352)
    rows = []
    for name, data in meshes.items():
        pos = data.pos.double().numpy()
        radius = default_shot_radius(pos, data.face.numpy().T)
        pairs = len(shot_neighbor_pairs(pos, radius)[0])
        rows.append({"mesh": name, "vertices": data.num_nodes, "pairs": pairs,
                     "cpu_s": statistics.median(cpu[name]), "wall_s": statistics.median(wall[name]),
                     "cpu_s_all": cpu[name], "wall_s_all": wall[name]})
        print(f"{name:28s} {data.num_nodes:6d} v {pairs / data.num_nodes:6.1f} pairs/v  "
              f"CPU {rows[-1]['cpu_s']:.3f} s  wall {rows[-1]['wall_s']:.3f} s "
              f"(median of {args.reps})")
    report = {"command": script_command(argv, "speed shot"), "cpu_model": cpu_model(),
              "cpu_count": os.cpu_count(), "load_average": list(os.getloadavg()),
              "numpy": np.__version__, "transform": repr(transform), "reps": args.reps,
              "rows": rows}
    if args.out:
        write_json(args.out, report)
    return report
