"""Score a run's checkpoint on the test shapes, whole or cut (partial shapes).

    python -m benchmarks evaluate runs/acscnn_full_s0
    python -m benchmarks evaluate runs/acscnn_full_s0 --partial 0.3 --seed 0

Loads ``<run>/checkpoint.pt`` (any epoch: a run still training, or one stopped
early), rebuilds the model from the configuration stored in it, predicts every
test shape and writes ``<run>/eval_epochE[_partialF].json`` (Princeton curve,
accuracies, epoch) and the matching ``.npz`` of per-vertex predictions.

``--partial F`` cuts each test mesh with a random plane (seeded) so that about
a fraction ``F`` of its vertices is removed, drops the faces on that side,
re-runs the dataset's pre-transform (ALBO included) on what is left, and scores
the remaining vertices against their original indices — a model trained on full
shapes predicting on partial ones (issue: partial shapes).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch_geometric.data import Data

from torch_acs.experiment import (RunConfig, build_run_model, load_checkpoint, load_data,
                                  machine_info, predict, princeton_summary, with_input)
from torch_acs.experiment.data import pre_transform_for
from torch_acs.experiment.training import exact_hit_rate, targets
from torch_acs.geometry.mesh import without_unused_vertices
from torch_acs.utils.files import atomic_write, write_json


def cut_with_plane(data: Data, fraction: float, rng: np.random.Generator) -> Data:
    """Remove the vertices on one side of a random plane (about ``fraction`` of them).

    The plane's normal is uniform on the sphere; its offset is the quantile of
    the projected vertices that removes ``fraction`` of them. Faces touching a
    removed vertex go; vertices left in no face go too. ``y`` keeps the
    original correspondence targets of the vertices that remain.
    """
    pos = data.pos.double().numpy()
    face = data.face.numpy().T
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    height = pos @ normal
    keep_vertex = height >= np.quantile(height, fraction)
    keep_face = keep_vertex[face].all(axis=1)
    cut_pos, cut_face, used = without_unused_vertices(pos, face[keep_face])
    return Data(pos=torch.tensor(cut_pos, dtype=torch.float32),
                face=torch.tensor(cut_face.T.copy()),
                y=data.y[torch.from_numpy(used)], name=f"{data.name}_cut")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks evaluate",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="run folder holding checkpoint.pt")
    p.add_argument("--partial", type=float, default=0.0,
                   help="fraction of each test shape to cut away (0: whole shapes)")
    p.add_argument("--seed", type=int, default=0, help="seed of the cutting planes")
    p.add_argument("--test-dataset", default=None,
                   help="score on the test split of this registered dataset instead (its "
                        "reference must be the run's)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=None)
    args = p.parse_args(argv)
    if not 0.0 <= args.partial < 0.9:
        raise SystemExit("--partial must lie in [0, 0.9)")
    if args.threads:
        torch.set_num_threads(args.threads)

    run = Path(args.run)
    ckpt = load_checkpoint(run / "checkpoint.pt")
    cfg = RunConfig.from_dict(ckpt["config"])
    cfg.progress, cfg.reprocess = False, False
    if args.test_dataset:
        cfg.test_dataset = None if args.test_dataset == cfg.dataset else args.test_dataset
    data = load_data(cfg)
    model = build_run_model(cfg, data.num_classes)
    model.load_state_dict(ckpt["model"])
    device = torch.device(args.device)
    model.to(device)

    tests = data.test
    if args.partial > 0:
        pre = pre_transform_for(cfg)
        rng = np.random.default_rng(args.seed)
        tests = [with_input(pre(cut_with_plane(d, args.partial, rng)), cfg.input) for d in tests]

    from torch_acs.metrics import GeodesicDistances

    geodesic = GeodesicDistances(data.reference.pos, data.reference.face,
                                 cache_dir=cfg.geodesic_cache, progress=False)
    t0 = time.perf_counter()
    preds = predict(model, tests, device, precision=cfg.precision)
    pred = torch.cat(preds)
    target = torch.cat([targets(d).cpu() for d in tests])
    labelled = target >= 0
    curve = princeton_summary(pred[labelled], target[labelled], geodesic, cfg.normalise)
    tag = (f"eval_epoch{ckpt['epoch']}" + (f"_{args.test_dataset}" if args.test_dataset else "")
           + (f"_partial{args.partial:g}" if args.partial else ""))
    res = {
        "run": str(run), "checkpoint_epoch": ckpt["epoch"], "epochs_planned": cfg.epochs,
        "model": cfg.model, "test_dataset": cfg.test_dataset or cfg.dataset,
        "partial_fraction": args.partial, "cut_seed": args.seed,
        "num_test_shapes": len(tests), "num_scored_vertices": int(target.numel()),
        "acc_0": curve["acc_0"], "acc_0.01": curve["acc_0.01"], "princeton": curve,
        "per_shape_acc_0": [exact_hit_rate(p_, targets(d).cpu()) for p_, d in zip(preds, tests)],
        "eval_s": time.perf_counter() - t0, "machine": machine_info(device),
        "command": "python -m benchmarks evaluate " + " ".join(argv or []),
    }
    write_json(run / f"{tag}.json", res)
    sizes = [len(p_) for p_ in preds]
    # whole shapes: [S, N] like the training run's predictions.npz; cut shapes: flat + sizes
    shape = (len(preds), sizes[0]) if len(set(sizes)) == 1 else (-1,)
    atomic_write(run / f"{tag}.npz", lambda f: np.savez_compressed(
        f, pred=pred.numpy().astype(np.int32).reshape(shape),
        target=target.numpy().astype(np.int32).reshape(shape),
        sizes=np.array(sizes), names=np.array([str(d.name) for d in tests])))
    print(json.dumps({k: res[k] for k in ("checkpoint_epoch", "partial_fraction", "acc_0",
                                          "acc_0.01", "num_scored_vertices")}))
    return 0
