"""The remesh cache: a run's remesh with an empty cache against a cache hit.

    python -m benchmarks speed remesh_cache --reps 3 --out results/remesh_cache_speed.json

Times :class:`torch_acs.transforms.RemeshTransform` at ``--vertices`` (4000,
as ``--remesh 4000`` in the experiments), with the closest-point maps of a
test split, on each mesh of ``--meshes`` (default:
:func:`benchmarks.speed.meshes.default_meshes`):
*cold* in a fresh cache folder (the remesher runs, the file is written) and
*warm* in the folder the cold call filled (read back; the closest-point maps
are computed in both). Interleaved; median wall seconds of ``--reps`` per mesh.
A run pre-processing the same meshes again for another model or input feature
pays the warm figure (:func:`torch_acs.experiment.data.remesh_cache_dir`).
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from benchmarks.report import script_command, write_json
from benchmarks.speed.meshes import read_meshes
from benchmarks.timing import cpu_model, rotated


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--meshes", nargs="+", default=None,
                   help="mesh files (default: those of `speed shot`)")
    p.add_argument("--vertices", type=int, default=4000)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--out", default=None, help="JSON report")
    args = p.parse_args(argv)

    from torch_acs.transforms import RemeshTransform

    meshes = read_meshes(args.meshes)
    timings = {(name, kind): [] for name in meshes for kind in ("cold", "warm")}
    sizes = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.reps):
            for i, name in enumerate(rotated(list(meshes), r)):
                folder = Path(tmp) / f"round{r}-mesh{i}"
                outs = []
                for kind in ("cold", "warm"):
                    transform = RemeshTransform(args.vertices, cache_dir=folder,
                                                on_failure="keep")
                    t0 = time.perf_counter()
                    outs.append(transform(meshes[name].clone()))
                    timings[name, kind].append(time.perf_counter() - t0)
                assert outs[0].face.equal(outs[1].face), "a cache hit changed the remesh"
                sizes[name] = outs[0].num_nodes
    rows = []
    for name, data in meshes.items():
        cold, warm = (statistics.median(timings[name, k]) for k in ("cold", "warm"))
        rows.append({"mesh": name, "vertices": data.num_nodes, "remesh_vertices": sizes[name],
                     "cold_s": cold, "warm_s": warm, "cold_over_warm": cold / warm,
                     "cold_s_all": timings[name, "cold"], "warm_s_all": timings[name, "warm"]})
        print(f"{name:28s} {data.num_nodes:6d} -> {sizes[name]:5d} v  cold {cold:.2f} s  "
              f"warm {warm:.2f} s  ({cold / warm:.1f}x, median of {args.reps})")
    report = {"command": script_command(argv, "speed remesh_cache"), "cpu_model": cpu_model(),
              "cpu_count": os.cpu_count(), "load_average": list(os.getloadavg()),
              "vertices": args.vertices, "reps": args.reps, "rows": rows}
    if args.out:
        write_json(args.out, report)
    return report


if __name__ == "__main__":
    main()
