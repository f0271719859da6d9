"""The main job: one command, one complete correspondence experiment.

    bash scripts/main.sh                      # fresh machine: sets up .venv, then this
    python -m benchmarks main                 # FAUST if present, else the synthetic data
    python -m benchmarks main --dataset synthetic --epochs 30
    python -m benchmarks main --models acscnn,gcn,cheb --epochs 4

It trains ACSCNN in a reduced configuration (4 angles, K = 8, 4 layers of
width 32, head 256, constant input, Adam 1e-3) and the baselines named in
``--models`` (default: GCN) with the same backbone size, the same data and the
same number of epochs at a constant learning rate (no decay in so short a
budget), one :class:`torch_acs.experiment.RunConfig` and
:func:`torch_acs.experiment.train` call per model (one sub-folder of ``--out`` each, with its checkpoint, ``result.json`` and
predictions), then prints a table of the Princeton accuracies at r = 0 and
r = 0.01 and writes it, with a plot of the curves, to ``--out``.

Data: FAUST from ``--root``, ``$TORCH_ACS_FAUST`` or ``../shared/data/MPI-FAUST``
(never downloaded); when it is not there, the generated
:class:`~torch_acs.datasets.synthetic.SyntheticCorrespondence`.  Defaults are
sized for about ten minutes on two CPU cores including pre-processing (FAUST:
3 epochs over the 80 training shapes; synthetic: 20 epochs over 40 shapes);
``--epochs`` trades time for accuracy.  Re-running the same command continues
interrupted runs and reuses finished ones (``--fresh`` starts again).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Dict, Optional, Sequence

from torch_acs.experiment import RunConfig, train
from torch_acs.models import MODELS

DEFAULT_EPOCHS = {"faust": 3, "synthetic": 20}

#: The reduced ACSCNN configuration, shared by the baselines where it applies.
REDUCED = {"num_angles": 4, "K": 8, "hidden": 32, "layers": 4, "head_hidden": 256,
           "input": "const", "lr": 1e-3}
#: A configuration for smoke tests: seconds, not minutes.
QUICK = {"num_angles": 2, "K": 3, "hidden": 8, "layers": 2, "head_hidden": 32,
         "input": "const", "lr": 1e-3}
QUICK_DATA = {"synthetic_vertices": 300, "synthetic_train": 4, "synthetic_test": 2}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks main",
                                description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--dataset", choices=("auto", "faust", "synthetic"), default="auto",
                   help="auto: FAUST when found, else synthetic")
    p.add_argument("--root", default=None, help="FAUST location")
    p.add_argument("--models", default="acscnn,gcn",
                   help="comma-separated, from acscnn,gcn,cheb,spline,feast,gmm")
    p.add_argument("--epochs", type=int, default=None,
                   help=f"epochs per model (default: {DEFAULT_EPOCHS})")
    p.add_argument("--out", default=None, help="default: runs/main_<dataset>")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--device", default="auto")
    p.add_argument("--train-limit", type=int, default=None)
    p.add_argument("--test-limit", type=int, default=None)
    p.add_argument("--cache", default=None, help="processed-dataset folder")
    p.add_argument("--fresh", action="store_true", help="discard earlier runs in --out")
    p.add_argument("--reprocess", action="store_true", help="rebuild the processed dataset cache")
    p.add_argument("--quick", action="store_true",
                   help="tiny synthetic smoke test (a few seconds per model)")
    for key, value in REDUCED.items():
        flag = "--" + key.replace("_", "-")
        kind = type(value)
        p.add_argument(flag, type=kind, default=None, help=f"(default: {value}; --quick: {QUICK[key]})")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    return p


def choose_dataset(args) -> str:
    if args.quick:
        return "synthetic"
    if args.dataset != "auto":
        return args.dataset
    from torch_acs.datasets.faust import FAUSTNotFoundError, FAUSTSource, default_faust_root
    try:
        FAUSTSource(args.root or default_faust_root())
        return "faust"
    except FAUSTNotFoundError:
        return "synthetic"


def run_config(model: str, args, dataset: str, epochs: int, out: Path) -> RunConfig:
    """The :class:`RunConfig` of one model's run."""
    base = QUICK if args.quick else REDUCED
    arch = {k: (getattr(args, k) if getattr(args, k) is not None else v) for k, v in base.items()}
    values = dict(model=model, dataset=dataset, epochs=epochs, seed=args.seed,
                  out=str(out / model), lr_decay_epoch=0, device=args.device,
                  root=args.root if dataset == "faust" else None, threads=args.threads,
                  train_limit=args.train_limit, test_limit=args.test_limit, cache=args.cache,
                  reprocess=bool(args.reprocess and model == args.first_model),
                  progress=args.progress, **arch)
    if args.quick:
        values.update(QUICK_DATA)
    return RunConfig(**values)


def summary_table(results: Sequence[Dict]) -> str:
    lines = ["| model | acc@0 | acc@0.01 | epochs | s/epoch | params |",
             "| --- | --- | --- | --- | --- | --- |"]
    for res in results:
        lines.append(f"| {res['model']} | {100 * res['acc_0']:.2f} % | "
                     f"{100 * res['acc_0.01']:.2f} % | {res['epochs']} | "
                     f"{res['time_per_epoch_s']:.1f} | {res['num_parameters'] / 1e6:.2f} M |")
    return "\n".join(lines) + "\n"


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    started = time.perf_counter()
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    unknown = [m for m in models if m not in MODELS]
    if unknown or not models:
        raise SystemExit(f"--models: unknown {unknown}; choose from {', '.join(MODELS)}")
    args.first_model = models[0]
    dataset = choose_dataset(args)
    epochs = args.epochs if args.epochs is not None else (2 if args.quick else DEFAULT_EPOCHS[dataset])
    out = Path(args.out or f"runs/main_{'quick' if args.quick else dataset}")
    print(f"main: {dataset}, models {', '.join(models)}, {epochs} epoch(s) each -> {out}",
          file=sys.stderr)
    if dataset == "synthetic" and args.dataset == "auto" and not args.quick:
        print("main: FAUST not found (set TORCH_ACS_FAUST or --root); using the synthetic "
              "dataset", file=sys.stderr)

    results = []
    for model in models:
        results.append(train(run_config(model, args, dataset, epochs, out),
                             resume=not args.fresh, overwrite=args.fresh))
    total = time.perf_counter() - started

    table = summary_table(results)
    header = (f"Correspondence on {dataset} ({results[0]['data']['num_train']} train / "
              f"{results[0]['data']['num_test']} test shapes, {epochs} epoch(s) each, "
              f"{results[0]['machine']['cpu_model']}, {results[0]['machine']['torch_threads']} "
              f"threads, device {results[0]['machine']['device']}); total wall time "
              f"{total:.0f} s\n\n")
    commands = "\nCommands:\n\n" + "".join(f"    {r['command']}\n" for r in results)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.md").write_text(header + table + commands, encoding="utf-8")
    try:
        from benchmarks.results.curves import plot_curves
        for res in results:
            res["_path"] = res["config"]["out"]
        plot_curves(results, str(out / "curves.png"), f"Princeton benchmark, {dataset}")
    except ImportError:  # matplotlib is optional
        pass
    print()
    print(header + table, end="")
    print(f"\n(summary: {out / 'summary.md'}, curves: {out / 'curves.png'})")
    return 0
