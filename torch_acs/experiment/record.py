"""What a run records: the machine, the Princeton summary of predictions, and
the result record written to ``result.json``.

The record's keys (format ``torch_acs-correspondence-result/1``) are read by
the results table and the curve plots; every committed result file keeps them.
"""
from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
from pathlib import Path
from typing import Any, Dict, List, Optional

import torch

from torch_acs.utils.machine import available_cores, cpu_model

from .config import RunConfig

__all__ = ["RESULT_FORMAT", "machine_info", "cpu_model", "princeton_summary", "result_record"]

RESULT_FORMAT = "torch_acs-correspondence-result/1"


def machine_info(device: torch.device) -> Dict[str, Any]:
    """Platform, CPU, threads, library versions, GPU and git commit, for result files."""
    import torch_geometric

    import torch_acs

    info = {
        "platform": platform.platform(), "hostname": platform.node(),
        "python": platform.python_version(), "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(), "cores_available": available_cores(),
        "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
        "torch_geometric": torch_geometric.__version__, "torch_acs": torch_acs.__version__,
        "device": str(device),
    }
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                info["memory_gib"] = round(int(line.split()[1]) / 2 ** 20, 1)
    except OSError:
        pass
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    from torch_acs.datasets.base import source_checkout

    checkout, info["git_commit"] = source_checkout(), None
    if checkout is not None:  # an installed package has no commit to record
        try:
            info["git_commit"] = subprocess.run(
                ["git", "rev-parse", "HEAD"], cwd=checkout, capture_output=True, text=True,
                timeout=10).stdout.strip() or None
        except (OSError, subprocess.SubprocessError):
            pass
    return info


def princeton_summary(pred: torch.Tensor, target: torch.Tensor, geodesic,
                      normalise: str) -> Dict[str, Any]:
    """The Princeton curve of ``pred`` against ``target`` as stored in result files."""
    from torch_acs.metrics import princeton_curve

    res = princeton_curve(pred, target, geodesic, normalise=normalise)
    return {"thresholds": [round(float(t), 6) for t in res["thresholds"]],
            "curve": [float(c) for c in res["curve"]],
            "acc_0": res["acc_0"], "acc_0.01": res["acc_0.01"],
            "mean_error": res["mean_error"], "normalise": normalise, "scale": res["scale"]}


def result_record(cfg: RunConfig, *, complete: bool, commands: List[str], num_params: int,
                  history: List[Dict[str, Any]], elapsed: float, preprocess_s: float,
                  data_info: Dict[str, Any], machine: Dict[str, Any], started_at: str,
                  curve: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """The ``result.json`` record of a run (``complete=False`` while it trains)."""
    epochs_run = len(history)
    train_time = sum(h["time_s"] for h in history)
    acc0 = next((h["test_acc_0"] for h in reversed(history) if h["test_acc_0"] is not None), None)
    return {
        "format": RESULT_FORMAT, "complete": complete,
        "model": cfg.model, "dataset": data_info["name"],
        # the invocation that started the run, then every resume
        "command": commands[0], "commands": commands, "config": cfg.to_dict(),
        "epochs": epochs_run, "num_parameters": num_params,
        "acc_0": curve["acc_0"] if curve else acc0,
        "acc_0.01": curve["acc_0.01"] if curve else None,
        "princeton": curve,
        "wall_time_s": elapsed, "train_time_s": train_time,
        "time_per_epoch_s": train_time / epochs_run if epochs_run else None,
        "preprocess_s_last_invocation": preprocess_s,
        "history": history, "data": data_info, "machine": machine,
        "started_at": started_at,
        "updated_at": _dt.datetime.now().isoformat(timespec="seconds"),
    }
