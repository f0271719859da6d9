"""The one entry point of the benchmarks: ``python -m benchmarks <command> ...``.

``python -m benchmarks`` lists the commands; ``python -m benchmarks <command>
--help`` gives each one's options.  Under torchrun:
``torchrun --standalone --nproc_per_node=2 -m benchmarks ddp ...``.
"""
from __future__ import annotations

import importlib
import sys
from typing import Dict, Optional, Sequence, Tuple

#: command -> (module, one-line description)
COMMANDS: Dict[str, Tuple[str, str]] = {
    "train": ("benchmarks.train", "train and evaluate one model (any registered dataset/model)"),
    "main": ("benchmarks.main", "the main job: ACSCNN vs baselines, one complete experiment"),
    "evaluate": ("benchmarks.evaluate", "score a run's checkpoint on whole or cut test shapes"),
    "refine": ("benchmarks.refine", "refine saved predictions (PMF, ZoomOut) and re-score"),
    "export": ("benchmarks.export", "export a finished run as torch_acs.pretrained weights"),
    "resolution": ("benchmarks.resolution", "the shipped FAUST model on test shapes at other resolutions"),
    "orientation": ("benchmarks.orientation", "the shipped FAUST model on test shapes turned about the vertical axis, with and without orient=True"),
    "predict": ("benchmarks.predict", "the shipped FAUST model's predict on a dataset's test shapes (remeshes, refine, orient)"),
    "match": ("benchmarks.match", "the shipped FAUST model's match: a dataset's test shapes mapped to its reference mesh, no training on it"),
    "upright": ("benchmarks.upright", "the shipped FAUST model on test shapes that are not +y up: the torso-fit warning and orient='upright'"),
    "scan-defects": ("benchmarks.scan_defects", "the shipped FAUST model on scans with holes (filled or open), debris and partial views"),
    "roughness": ("benchmarks.roughness", "roughness and the steps of smoothing='auto' on clean, noisy and defective meshes"),
    "stability": ("benchmarks.stability", "how much first-layer features depend on the triangulation"),
    "device-check": ("benchmarks.device_check", "layer, transform and a training step on a GPU vs the CPU"),
    "ddp": ("benchmarks.ddp", "train with DistributedDataParallel (torchrun)"),
    "pictures": ("benchmarks.pictures", "kernel, transfer and error pictures"),
    "table": ("benchmarks.results.table", "markdown table of result files"),
    "curves": ("benchmarks.results.curves", "plot Princeton curves of result files"),
    "seeds": ("benchmarks.results.seeds", "per-epoch mean over seeds of result files"),
    "speed": ("benchmarks.speed", "timings: layer, epoch, albo, hparams, robustness, spline, shot, lambda_bound"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: python -m benchmarks <command> [options]   (<command> --help for options)",
             "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    rc = module.main(rest)
    return rc if isinstance(rc, int) else 0  # some commands return their result


if __name__ == "__main__":
    sys.exit(main())
