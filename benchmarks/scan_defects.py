"""The shipped FAUST model (or ``--weights``) on scan defects: holes, debris and partial scans.

    python -m benchmarks scan-defects --out results/remesh/scan_defects.json

Every FAUST test registration of ``--shapes`` is remeshed to about
``--vertices`` vertices (another triangulation than training's, as in
``benchmarks resolution``) and mapped by the shipped model (or that of
``--weights``, e.g. one trained with ``--scan-views``):

- ``closed``: as it is;
- ``holes r=R``: ``--holes`` holes cut at vertices at least ``--hole-spacing``
  apart (seeded), each the faces within ``R`` metres of its centre vertex, the
  vertices left in no face removed; mapped with the model's default hole
  filling (``filled``) and with ``max_hole_perimeter=None`` (``open``);
- ``debris``: a sphere of radius ``--debris-radius`` added 30-50 cm beside the
  body (a second connected piece, as a scanned prop or floor patch); mapped
  with the model's default (``left out``: pieces under a tenth of the largest
  one's area lose their faces) and with ``min_piece_area=None`` (``kept``: the
  sphere is a piece of the input with its own spectrum);
- ``fin``: one triangle hung on an edge of the body, ``--fin-height`` metres
  high (a non-manifold edge of three faces); mapped with the model's default
  (``left out``: :func:`torch_acs.geometry.holes.fins`) and with
  ``min_piece_area=None`` (``kept``: the remesher refuses the mesh, which is
  then mapped unremeshed);
- ``soup``: the body as a triangle soup (every face with its own corners, as
  STL writes them), every corner moved by up to ``--soup-jitter`` metres in
  each coordinate and stored in float32; mapped with the model's default
  (``welded``: ``weld_tolerance``) and with ``weld_tolerance=0`` (``exact
  weld``: only identical positions are one vertex);
- ``noise s=S``: every vertex moved along its (area-weighted) normal by a
  seeded Gaussian offset of standard deviation ``S`` metres, for each ``S`` of
  ``--noise`` (a scanner's depth noise; same triangulation, same labels);
- ``jitter s=S``: every vertex moved by a seeded Gaussian offset of standard
  deviation ``S`` metres in each coordinate, for each ``S`` of ``--jitter``:
  noise off the normal too, whose tangential part skews and can fold the
  triangles (the normal part is as large as that of ``noise s=S``);
- ``spikes h=H p=P``: a seeded fraction ``P`` of the vertices (each ``P`` of
  ``--spikes``), each moved by ``H`` metres (each of ``--spike-height``) along
  its normal, outwards or inwards at random (a scanner's outliers kept in the
  mesh); mapped with the model's default (``moved``: spikes above
  ``max_spike_score`` go to the mean of their neighbours,
  :func:`torch_acs.geometry.spikes.despiked`) and with
  ``max_spike_score=None`` (``kept``);
- ``partial V views``: what ``V`` orthographic views spaced evenly about the
  vertical axis (the first at a seeded random turn) record together, the faces
  each view sees front-on and unoccluded
  (:func:`torch_acs.geometry.scans.scanned_faces`); a single view
  leaves one long rim, more views leave slits at grazing angles and small holes
  where the body hides itself.  Mapped with the model's default (every hole
  closed) and with ``max_hole_perimeter=--partial-limit`` (longer rims open).

Princeton protocol on the template over the body's vertices (errors over
sqrt(area)); labels carried by closest point.  Each condition's row pools its
shapes; ``per_shape`` holds every shape's mean errors and the holes found.
"""
from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
import torch
from torch_geometric.data import Data

from benchmarks.report import save_result, script_command


def spaced_vertices(pos: np.ndarray, count: int, spacing: float, seed: int) -> np.ndarray:
    """``count`` vertex indices, drawn in a seeded random order, each at least
    ``spacing`` from those drawn before (fewer if the mesh has no room)."""
    chosen = []
    for v in np.random.default_rng(seed).permutation(len(pos)):
        if all(np.linalg.norm(pos[v] - pos[c]) >= spacing for c in chosen):
            chosen.append(int(v))
            if len(chosen) == count:
                break
    return np.asarray(chosen, dtype=np.int64)


def cut_holes(pos: np.ndarray, face: np.ndarray, centres: np.ndarray, radius: float):
    """``(pos, face, kept)``: the mesh without the faces that have a vertex within
    ``radius`` of a centre point, and without the vertices then in no face;
    ``kept [N']`` are the original indices of the vertices left."""
    near = np.zeros(len(pos), dtype=bool)
    for c in np.atleast_2d(centres):
        near |= np.linalg.norm(pos - c, axis=1) <= radius
    return face_subset(pos, face, ~near[face].any(axis=1))


def face_subset(pos: np.ndarray, face: np.ndarray, keep: np.ndarray):
    """``(pos, face, kept)``: the mesh of the faces where ``keep [F]`` holds, without
    the vertices then in no face; ``kept [N']`` are the original indices of the
    vertices left."""
    from torch_acs.geometry.mesh import without_unused_vertices

    return without_unused_vertices(pos, face[keep])


def with_debris(pos: np.ndarray, face: np.ndarray, radius: float, seed: int):
    """``(pos, face)`` with an icosphere of ``radius`` placed 30-50 cm beyond the
    body along a seeded random horizontal direction (+y is up); the body's
    vertices and faces come first."""
    from torch_acs.geometry import primitives

    rng = np.random.default_rng(seed)
    angle = rng.uniform(0, 2 * np.pi)
    direction = np.array([np.cos(angle), 0.0, np.sin(angle)])
    far = pos[np.argmax(pos @ direction)]
    centre = far + direction * (radius + rng.uniform(0.3, 0.5))
    sphere_pos, sphere_face = primitives.icosphere(3)
    return (np.concatenate([pos, centre + radius * sphere_pos]),
            np.concatenate([face, sphere_face + len(pos)]))


def with_fin(pos: np.ndarray, face: np.ndarray, height: float, seed: int):
    """``(pos, face)`` with one triangle on an edge of a seeded face: its third
    corner ``height`` above the edge's midpoint along the face's normal; the
    body's vertices and faces come first."""
    rng = np.random.default_rng(seed)
    a, b, c = face[rng.integers(len(face))]
    normal = np.cross(pos[b] - pos[a], pos[c] - pos[a])
    tip = (pos[a] + pos[b]) / 2 + height * normal / np.linalg.norm(normal)
    return np.concatenate([pos, [tip]]), np.concatenate([face, [[a, b, len(pos)]]])


def triangle_soup(pos: np.ndarray, face: np.ndarray, jitter: float, seed: int):
    """``(pos [3F, 3], face [F, 3])``: every face with its own three corners, each
    moved by a seeded uniform offset of up to ``jitter`` in every coordinate."""
    rng = np.random.default_rng(seed)
    corners = pos[face.ravel()] + rng.uniform(-jitter, jitter, (face.size, 3))
    return corners, np.arange(face.size).reshape(-1, 3)


def with_normal_noise(pos: np.ndarray, face: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    """``[N, 3]``: every vertex moved along its area-weighted unit normal by a
    seeded Gaussian offset of standard deviation ``sigma``."""
    from torch_acs.geometry.mesh import vertex_normals

    normals = vertex_normals(pos, face)
    offsets = np.random.default_rng(seed).normal(0.0, sigma, len(pos))
    return pos + offsets[:, None] * normals


def with_jitter(pos: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    """``[N, 3]``: every coordinate moved by a seeded Gaussian offset of standard
    deviation ``sigma``."""
    return pos + np.random.default_rng(seed).normal(0.0, sigma, pos.shape)


def with_spikes(pos: np.ndarray, face: np.ndarray, fraction: float, height: float,
                seed: int):
    """``(pos [N, 3], moved [M])``: ``M = round(fraction N)`` seeded distinct vertices,
    each moved by ``height`` along its area-weighted unit normal, with a seeded sign."""
    from torch_acs.geometry.mesh import vertex_normals

    rng = np.random.default_rng(seed)
    moved = np.sort(rng.choice(len(pos), int(round(fraction * len(pos))), replace=False))
    signs = rng.choice([-1.0, 1.0], len(moved))
    out = pos.copy()
    out[moved] += (height * signs)[:, None] * vertex_normals(pos, face)[moved]
    return out, moved


def _steps_or_auto(text: str):
    return text if text == "auto" else int(text)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--shapes", type=int, nargs="+", default=list(range(80, 90)),
                   help="FAUST registrations (test shapes are 80-99)")
    p.add_argument("--vertices", type=int, default=3000)
    p.add_argument("--holes", type=int, default=3)
    p.add_argument("--hole-radius", type=float, nargs="+", default=[0.04, 0.06])
    p.add_argument("--hole-spacing", type=float, default=0.3)
    p.add_argument("--debris-radius", type=float, default=0.03)
    p.add_argument("--views", type=int, nargs="+", default=[1, 2, 4],
                   help="partial scans: the number of views of each")
    p.add_argument("--partial-limit", type=float, default=2.0,
                   help="partial scans are also mapped with max_hole_perimeter = this")
    p.add_argument("--fin-height", type=float, default=0.03)
    p.add_argument("--soup-jitter", type=float, default=1e-7)
    p.add_argument("--noise", type=float, nargs="+", default=[0.001, 0.003, 0.01],
                   help="normal noise: standard deviations in metres")
    p.add_argument("--jitter", type=float, nargs="+", default=[0.001, 0.003],
                   help="isotropic noise: standard deviations in metres per coordinate")
    p.add_argument("--spikes", type=float, nargs="+", default=[0.01, 0.05],
                   help="spikes: fractions of the vertices moved")
    p.add_argument("--spike-height", type=float, nargs="+", default=[0.05, 0.1],
                   help="spikes: heights in metres")
    defects = ["holes", "debris", "partial", "fin", "soup", "noise", "jitter", "spikes"]
    p.add_argument("--defects", nargs="+", choices=defects, default=defects)
    p.add_argument("--hole-filling", choices=["fan", "ears"], default=None,
                   help="the model's hole_filling (default: the model's own)")
    p.add_argument("--max-hole-perimeter", type=float, default=None,
                   help="the model's default max_hole_perimeter (default: the model's own)")
    p.add_argument("--max-spike-score", type=float, default=None,
                   help="the model's default max_spike_score (default: the model's own)")
    p.add_argument("--smoothing", type=_steps_or_auto, default=None,
                   help="the model's smoothing: Taubin steps of the input positions, or "
                        "'auto' (default: the model's own)")
    p.add_argument("--weights", default=None,
                   help="weights file of another model (default: the shipped one)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="JSON report")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    from benchmarks.resolution import remeshed_shape
    from torch_acs.datasets.faust import load_faust_mesh
    from torch_acs.geometry import face_areas
    from torch_acs.geometry.holes import boundary_loops, loop_length, unpinched
    from torch_acs.geometry.scans import scanned_faces, view_directions
    from torch_acs.metrics import GeodesicDistances, princeton_scores
    from torch_acs.pretrained import faust_correspondence, load_weights

    model = faust_correspondence() if args.weights is None else load_weights(args.weights)
    if args.hole_filling:
        model.hole_filling = args.hole_filling
    if args.max_hole_perimeter is not None:
        model.max_hole_perimeter = args.max_hole_perimeter
    if args.max_spike_score is not None:
        model.max_spike_score = args.max_spike_score
    if args.smoothing is not None:
        model.smoothing = args.smoothing
    defaults = (model.max_hole_perimeter, model.min_piece_area, model.weld_tolerance,
                model.max_spike_score)
    _, template = model._reference(None)
    geodesic = GeodesicDistances(template.pos, template.face, progress=False)
    collected, per_shape, seconds = {}, [], []

    def run(key, name, pos, face, target, body=None, fill=True, drop=True, weld=True,
            despike=True):
        model.max_hole_perimeter = (defaults[0] if fill is True else None if fill is False
                                    else fill)
        model.min_piece_area = defaults[1] if drop else None
        model.weld_tolerance = defaults[2] if weld else 0.0
        model.max_spike_score = defaults[3] if despike else None
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pred = model.predict(Data(pos=torch.tensor(pos, dtype=torch.float32),
                                      face=torch.from_numpy(face.T.copy())))
        seconds.append(time.perf_counter() - t0)
        pred = pred if body is None else pred[:body]
        collected.setdefault(key, ([], []))
        collected[key][0].append(pred)
        collected[key][1].append(target)
        error = princeton_scores(pred, target, geodesic)["mean_error"]
        print(f"{name} {key}: mean error {error:.4f}", flush=True)
        return error

    for index in args.shapes:
        reg = load_faust_mesh(index)
        mesh, labels = remeshed_shape(reg.pos.double().numpy(), reg.face.numpy().T,
                                      args.vertices, seed=args.seed + index)
        pos, face = mesh.pos.double().numpy(), mesh.face.numpy().T
        name = f"tr_reg_{index:03d}"
        row = {"name": name, "vertices": len(pos), "mean_error": {}, "holes": {},
               "partial": {}}
        row["mean_error"]["closed"] = run("closed", name, pos, face, labels)
        centres = pos[spaced_vertices(pos, args.holes, args.hole_spacing, args.seed + index)]
        for radius in args.hole_radius if "holes" in args.defects else ():
            cut_pos, cut_face, kept = cut_holes(pos, face, centres, radius)
            loops = boundary_loops(cut_face, len(cut_pos))
            row["holes"][f"r={radius:g}"] = {"loops": len(loops),
                                             "vertices_removed": len(pos) - len(kept)}
            for fill in (True, False):
                key = f"holes r={radius:g} " + ("filled" if fill else "open")
                row["mean_error"][key] = run(key, name, cut_pos, cut_face, labels[kept],
                                             fill=fill)
        yaw = np.random.default_rng(args.seed + index).uniform(0, 2 * np.pi)
        for views in args.views if "partial" in args.defects else ():
            seen = scanned_faces(pos, face, view_directions(views, yaw))
            part_pos, part_face, kept = face_subset(pos, face, seen)
            loops = boundary_loops(part_face[unpinched(part_pos, part_face)], len(part_pos))
            row["partial"][f"{views} views"] = {
                "yaw_degrees": float(np.degrees(yaw)), "vertices": len(kept),
                "loops": len(loops),
                "longest_loop_over_sqrt_area": float(
                    max(loop_length(part_pos, loop) for loop in loops)
                    / np.sqrt(face_areas(pos, face).sum())) if loops else 0.0}
            for fill in (True, args.partial_limit):
                key = f"partial {views} views" + (
                    "" if fill is True else f", rims over {fill:g} sqrt(area) open")
                row["mean_error"][key] = run(key, name, part_pos, part_face, labels[kept],
                                             fill=fill)
        debris_pos, debris_face = with_debris(pos, face, args.debris_radius, args.seed + index)
        for drop in (True, False) if "debris" in args.defects else ():
            key = "debris " + ("left out" if drop else "kept")
            row["mean_error"][key] = run(key, name, debris_pos, debris_face, labels,
                                         body=len(pos), drop=drop)
        if "fin" in args.defects:
            fin_pos, fin_face = with_fin(pos, face, args.fin_height, args.seed + index)
            for drop in (True, False):
                key = "fin " + ("left out" if drop else "kept")
                row["mean_error"][key] = run(key, name, fin_pos, fin_face, labels,
                                             body=len(pos), drop=drop)
        if "soup" in args.defects:
            soup_pos, soup_face = triangle_soup(pos, face, args.soup_jitter, args.seed + index)
            for weld in (True, False):
                key = "soup " + ("welded" if weld else "exact weld")
                row["mean_error"][key] = run(key, name, soup_pos, soup_face,
                                             labels[face.ravel()], weld=weld)
        for sigma in args.noise if "noise" in args.defects else ():
            noisy = with_normal_noise(pos, face, sigma, args.seed + index)
            row["mean_error"][f"noise s={sigma:g}"] = run(f"noise s={sigma:g}", name, noisy,
                                                          face, labels)
        for sigma in args.jitter if "jitter" in args.defects else ():
            jittered = with_jitter(pos, sigma, args.seed + index)
            row["mean_error"][f"jitter s={sigma:g}"] = run(f"jitter s={sigma:g}", name,
                                                           jittered, face, labels)
        for height in args.spike_height if "spikes" in args.defects else ():
            for fraction in args.spikes:
                spiked, _ = with_spikes(pos, face, fraction, height, args.seed + index)
                for despike in (True, False):
                    key = f"spikes h={height:g} p={fraction:g} " + ("moved" if despike
                                                                    else "kept")
                    row["mean_error"][key] = run(key, name, spiked, face, labels,
                                                 despike=despike)
        per_shape.append(row)
    (model.max_hole_perimeter, model.min_piece_area, model.weld_tolerance,
     model.max_spike_score) = defaults
    rows = {key: princeton_scores(torch.cat(preds), torch.cat(targets), geodesic)
            for key, (preds, targets) in collected.items()}
    for key, r in rows.items():
        print(f"{key:>22}: mean {r['mean_error']:.4f}, acc@0 {100 * r['acc_0']:.2f} %, "
              f"acc@0.05 {100 * r['acc_0.05']:.2f} %")
    result = {"command": script_command(argv, "scan-defects"), "shapes": args.shapes,
              "vertices": args.vertices, "holes": args.holes, "hole_radius": args.hole_radius,
              "hole_spacing": args.hole_spacing, "debris_radius": args.debris_radius,
              "views": args.views, "partial_limit": args.partial_limit,
              "fin_height": args.fin_height, "soup_jitter": args.soup_jitter,
              "noise": args.noise, "jitter": args.jitter, "spikes": args.spikes,
              "spike_height": args.spike_height,
              "defects": args.defects, "weights": args.weights, "smoothing": model.smoothing,
              "seed": args.seed, "threads": args.threads, "model": repr(model),
              "seconds_per_map_median": float(np.median(seconds)), "rows": rows,
              "per_shape": per_shape}
    save_result(args.out, result)
    return result


if __name__ == "__main__":
    main()
