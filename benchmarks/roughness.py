"""Roughness and the steps of ``smoothing="auto"`` on clean, noisy and defective meshes (no network).

    python -m benchmarks roughness --out results/remesh/roughness.json

For every mesh: its :func:`torch_acs.geometry.smoothing.roughness`, the
fraction by which one Taubin step lowers it (``drop``) and the steps
:func:`~torch_acs.geometry.smoothing.adaptive_smoothed` takes (the rule of
``CorrespondenceModel(smoothing="auto")``, which smooths only while a step
lowers the roughness by at least ``AUTO_MIN_DROP``). Meshes:

- clean, as they are: the FAUST registrations of ``--registrations``, the
  FAUST_r shapes of ``--faust-r`` (``$TORCH_ACS_FAUST_R``) and the SCAPE poses of
  ``--scape`` (``$TORCH_ACS_SCAPE``);
- the registrations of ``--shapes`` remeshed to each of ``--vertices``
  (``benchmarks resolution``'s remesh, seeded by the shape), clean, with
  normal noise and with isotropic jitter of each ``--noise`` (metres;
  ``benchmarks scan-defects``' defects, same seeds), as the partial scans
  of ``--views`` views, with holes of each ``--hole-radius``, with debris,
  with a fin, and with spikes of each ``--spike-height`` on each fraction
  ``--spikes`` of the vertices, kept and moved by the model's default
  despiking (``scan-defects``' meshes, same settings and seeds).

Each group's row gives the range over its meshes; ``meshes`` every mesh.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--registrations", type=int, nargs="*", default=list(range(100)))
    p.add_argument("--faust-r", type=int, nargs="*", default=list(range(100)))
    p.add_argument("--scape", type=int, nargs="*", default=None,
                   help="SCAPE poses (default: the 70 usable ones)")
    p.add_argument("--shapes", type=int, nargs="*", default=list(range(80, 90)))
    p.add_argument("--vertices", type=int, nargs="*", default=[500, 1000, 3000, 6000, 12000])
    p.add_argument("--noise", type=float, nargs="*", default=[0.001, 0.003, 0.01])
    p.add_argument("--views", type=int, nargs="*", default=[1, 2, 4])
    p.add_argument("--hole-radius", type=float, nargs="*", default=[0.04, 0.06])
    p.add_argument("--spikes", type=float, nargs="*", default=[0.01, 0.05])
    p.add_argument("--spike-height", type=float, nargs="*", default=[0.05, 0.1])
    p.add_argument("--out", default=None, help="JSON report")
    args = p.parse_args(argv)

    from benchmarks.report import save_result, script_command
    from benchmarks.resolution import remeshed_shape
    from benchmarks.scan_defects import (cut_holes, face_subset, spaced_vertices, with_debris,
                                         with_fin, with_jitter, with_normal_noise, with_spikes)
    from torch_acs.datasets.faust import load_faust_mesh
    from torch_acs.datasets.faust_remeshed import FAUSTRemeshed, default_faust_remeshed_root
    from torch_acs.datasets.scape import USABLE, default_scape_root, scape_name
    from torch_acs.geometry.scans import scanned_faces, view_directions
    from torch_acs.geometry.smoothing import (AUTO_MAX_STEPS, AUTO_MIN_DROP, _adaptive_smoothed,
                                              roughness, taubin_smoothed)
    from torch_acs.geometry.spikes import despiked
    from torch_acs.io import read_mesh

    meshes = []
    t0 = time.perf_counter()

    def measure(group, name, pos, face):
        _, steps, before, _ = _adaptive_smoothed(pos, face)  # before: the mesh's roughness
        after = roughness(taubin_smoothed(pos, face, 1), face)
        meshes.append({"group": group, "name": name, "vertices": len(pos),
                       "roughness": before, "drop": 1.0 - after / before, "steps": steps})
        print(f"{group:>22} {name:>14}: {len(pos):6d} vertices, roughness {before:.4f}, "
              f"one step lowers it {100 * (1 - after / before):.1f} %, auto {steps} steps",
              flush=True)

    def mesh_arrays(data):
        return data.pos.double().numpy(), data.face.numpy().T

    for index in args.registrations:
        measure("FAUST registrations", f"tr_reg_{index:03d}", *mesh_arrays(load_faust_mesh(index)))
    if args.faust_r:
        folder = FAUSTRemeshed.find(default_faust_remeshed_root())
        for index in args.faust_r:
            mesh = read_mesh(folder / f"tr_reg_{index:03d}.off", dtype=torch.float64)
            measure("FAUST_r", f"tr_reg_{index:03d}", *mesh_arrays(mesh))
    scape = USABLE if args.scape is None else args.scape
    if scape:
        root = default_scape_root()
        folder = root / "meshes" if (root / "meshes").is_dir() else root
        for index in scape:
            mesh = read_mesh(folder / f"{scape_name(index)}.off", dtype=torch.float64)
            measure("SCAPE", scape_name(index), *mesh_arrays(mesh))
    for index in args.shapes:
        pos, face = mesh_arrays(load_faust_mesh(index))
        yaw = np.random.default_rng(index).uniform(0, 2 * np.pi)
        for vertices in args.vertices:
            remeshed, _ = remeshed_shape(pos, face, vertices, seed=index)
            mpos, mface = mesh_arrays(remeshed)
            name = f"tr_reg_{index:03d}"
            measure(f"{vertices}: clean", name, mpos, mface)
            for sigma in args.noise:
                measure(f"{vertices}: noise {sigma:g}", name,
                        with_normal_noise(mpos, mface, sigma, index), mface)
                measure(f"{vertices}: jitter {sigma:g}", name, with_jitter(mpos, sigma, index),
                        mface)
            for views in args.views:
                seen = scanned_faces(mpos, mface, view_directions(views, yaw))
                part_pos, part_face, _ = face_subset(mpos, mface, seen)
                measure(f"{vertices}: {views} views", name, part_pos, part_face)
            centres = mpos[spaced_vertices(mpos, 3, 0.3, index)]
            for radius in args.hole_radius:
                cut_pos, cut_face, _ = cut_holes(mpos, mface, centres, radius)
                measure(f"{vertices}: holes r={radius:g}", name, cut_pos, cut_face)
            measure(f"{vertices}: debris", name, *with_debris(mpos, mface, 0.03, index))
            measure(f"{vertices}: fin", name, *with_fin(mpos, mface, 0.03, index))
            for height in args.spike_height:
                for fraction in args.spikes:
                    spiked, _ = with_spikes(mpos, mface, fraction, height, index)
                    group = f"{vertices}: spikes {100 * height:g} cm on {100 * fraction:g} %"
                    measure(group + ", kept", name, spiked, mface)
                    measure(group + ", moved", name, despiked(spiked, mface).pos, mface)
    groups = {}
    for m in meshes:
        groups.setdefault(m["group"], []).append(m)
    rows = {group: {"meshes": len(ms),
                    "roughness": [min(m["roughness"] for m in ms), max(m["roughness"] for m in ms)],
                    "drop": [min(m["drop"] for m in ms), max(m["drop"] for m in ms)],
                    "steps": [min(m["steps"] for m in ms), max(m["steps"] for m in ms)]}
            for group, ms in groups.items()}
    for group, r in rows.items():
        print(f"{group:>22}: {r['meshes']:3d} meshes, roughness {r['roughness'][0]:.3f}-"
              f"{r['roughness'][1]:.3f}, one step lowers it {100 * r['drop'][0]:.1f} to "
              f"{100 * r['drop'][1]:.1f} %, auto {r['steps'][0]}-{r['steps'][1]} steps")
    result = {"command": script_command(argv, "roughness"), "auto_min_drop": AUTO_MIN_DROP,
              "auto_max_steps": AUTO_MAX_STEPS, "registrations": args.registrations,
              "faust_r": args.faust_r, "scape": list(scape), "shapes": args.shapes,
              "vertices": args.vertices, "noise": args.noise, "views": args.views,
              "hole_radius": args.hole_radius, "spikes": args.spikes,
              "spike_height": args.spike_height,
              "seconds": time.perf_counter() - t0, "rows": rows, "meshes": meshes}
    save_result(args.out, result)
    return result


if __name__ == "__main__":
    main()
