r"""Train and evaluate one correspondence model: ACSCNN or a PyG baseline.

    python -m benchmarks train --model acscnn --epochs 100 --out runs/acscnn
    python -m benchmarks train --model spline --epochs 100 --out runs/spline      # PyG example
    python -m benchmarks train --model gcn --dataset synthetic --epochs 5 --out runs/gcn_syn
    python -m benchmarks train --model acscnn --out runs/acscnn --resume         # after a kill

One flag per field of :class:`torch_acs.experiment.RunConfig` (its field docs
are the help below); the run itself is :func:`torch_acs.experiment.train`.
Data: any registered dataset (``--dataset``; FAUST reads ``--root``,
``$TORCH_ACS_FAUST`` or ``../shared/data/MPI-FAUST``).  Outputs in ``--out``:
``checkpoint.pt`` (every epoch; ``--resume`` continues it bit for bit),
``result.json``, ``predictions.npz``, ``train.log``.  A resume may change how
the run executes (threads, device, budgets, reporting) and its length
(``--epochs``, and ``--lr-decay-epoch`` while no epoch done or next has been
decayed); anything else that changes what is computed is refused.
"""
from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path
from typing import Any, Dict, Optional, Sequence

from torch_acs.experiment import ResumeError, RunError, train
from torch_acs.experiment.cli import PROGRAM, add_config_arguments, config_from_args


def build_parser(prog: str = PROGRAM) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                epilog=__doc__.split("\n\n", 2)[2],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--resume", action="store_true", help="continue from <out>/checkpoint.pt")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh even if <out> holds a checkpoint")
    add_config_arguments(p)
    return p


def run(argv: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    """Parse ``argv``, train, and return the result record (also ``<out>/result.json``)."""
    argv = list(argv or [])
    args = build_parser().parse_args(argv)
    cfg = config_from_args(args)
    command = " ".join([PROGRAM] + [shlex.quote(a) for a in argv])
    try:
        return train(cfg, resume=args.resume, overwrite=args.overwrite, command=command)
    except (RunError, ResumeError) as error:
        raise SystemExit(f"train: {error}") from error


def main(argv: Optional[Sequence[str]] = None) -> int:
    res = run(argv)
    if res["complete"]:
        print(json.dumps({"model": res["model"], "epochs": res["epochs"], "acc_0": res["acc_0"],
                          "acc_0.01": res["acc_0.01"], "wall_time_s": round(res["wall_time_s"], 1),
                          "result": str(Path(res["config"]["out"]) / "result.json")}))
    return 0
