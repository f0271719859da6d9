"""The training loop of a correspondence run.

:func:`train` takes a :class:`~torch_acs.experiment.RunConfig`, loads the data
(:func:`~torch_acs.experiment.data.load_data`), builds the registered model,
trains with cross-entropy over the reference vertices (batch of one shape,
shuffled every epoch, Adam, the rate times ``lr_gamma`` from
``lr_decay_epoch`` on), evaluates the exact-hit rate on the test shapes every
``eval_every`` epochs and the full Princeton curve at the end, and writes into
``cfg.out``:

* ``checkpoint.pt`` after every epoch (:mod:`~torch_acs.experiment.checkpoint`);
* ``result.json`` (:func:`~torch_acs.experiment.record.result_record`),
  ``"complete": false`` until the run ends;
* ``predictions.npz`` (``pred``, ``target`` ``[num_test, N]``, ``names``,
  ``per_shape_acc_0``) and ``train.log``.
"""
from __future__ import annotations

import datetime as _dt
import math
import sys
import time
import warnings
from collections import Counter
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from torch_acs.utils.files import atomic_write, write_json

from .checkpoint import (epoch_seed, load_checkpoint, merge_resume, rng_state,
                         save_checkpoint, seed_everything, set_rng_state)
from .config import RunConfig
from .data import ExperimentData, input_channels, load_data
from .record import machine_info, princeton_summary, result_record

__all__ = ["train", "build_run_model", "make_optimiser", "train_epoch", "predict", "targets",
           "exact_hit_rate", "resolve_device", "flush_denormal_enabled", "Logger", "RunError"]


class RunError(RuntimeError):
    """A run cannot start or continue (existing checkpoint, diverged loss, ...)."""


class Logger:
    """Lines to stderr (through tqdm, so bars stay intact) and to ``train.log``."""

    def __init__(self, path: Optional[Path]):
        self.path = path

    def __call__(self, message: str) -> None:
        tqdm.write(f"[{_dt.datetime.now():%H:%M:%S}] {message}", file=sys.stderr)
        if self.path is not None:
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(f"[{_dt.datetime.now().isoformat(timespec='seconds')}] {message}\n")


def resolve_device(name: str) -> torch.device:
    """``"auto"`` (CUDA when available, else CPU) or a device name; an error if CUDA is missing."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise RunError(f"device {name}: CUDA is not available here")
    return device


def flush_denormal_enabled() -> bool:
    """Whether the CPU currently flushes subnormal floats (probed: torch has no getter)."""
    return float(torch.tensor([1e-39], dtype=torch.float32).mul(2.0)) == 0.0


def build_run_model(cfg: RunConfig, num_classes: int) -> torch.nn.Module:
    """The registered model of ``cfg`` with its options, for ``num_classes`` reference vertices."""
    from torch_acs.models import build_model

    return build_model(cfg.model, num_classes, input_channels(cfg.input), **cfg.model_options())


#: Configuration fields that must agree between a run and the weights it starts from.
INIT_MATCH = ("model", "input", "hidden", "layers", "head_hidden", "K", "num_angles",
              "kernel_size", "heads")


def load_initial_weights(model: torch.nn.Module, cfg: RunConfig, num_classes: int,
                         log=None) -> None:
    """Load the network weights of ``cfg.init_weights`` (a file of
    :func:`torch_acs.pretrained.export_weights`) into ``model``; :class:`RunError`
    naming the difference when the file's model, architecture, input or number
    of classes is not the run's."""
    from torch_acs.pretrained.model import read_weights_file

    try:
        stored = read_weights_file(cfg.init_weights)
    except (OSError, ValueError) as error:
        raise RunError(f"--init-weights: {error}") from error
    theirs = RunConfig.from_dict(stored["config"]).resolved()
    differ = [f"{k}: {getattr(theirs, k)!r} in the file, {getattr(cfg, k)!r} here"
              for k in INIT_MATCH if getattr(theirs, k) != getattr(cfg, k)]
    classes = int(stored["info"]["num_classes"])
    if classes != num_classes:
        differ.append(f"classes: {classes} in the file, {num_classes} here")
    if differ:
        raise RunError(f"--init-weights {cfg.init_weights} does not fit this run (" +
                       "; ".join(differ) + ")")
    model.load_state_dict(stored["state_dict"])
    if log is not None:
        log(f"network weights from {cfg.init_weights}")


def _milestones(cfg: RunConfig) -> List[int]:
    # MultiStepLR milestones count completed epochs: epoch e (1-based) runs
    # after e - 1 scheduler steps, so decaying from epoch D needs milestone D - 1.
    decay = cfg.lr_decay_epoch
    return [decay - 1] if decay and decay > 1 else []


def make_optimiser(cfg: RunConfig, model: torch.nn.Module):
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=_milestones(cfg),
                                                 gamma=cfg.lr_gamma)
    if cfg.lr_decay_epoch == 1:  # decayed from the start
        for group in opt.param_groups:
            group["lr"] *= cfg.lr_gamma
    return opt, sched


def autocast(precision: str, device) -> "torch.autocast":
    """The context of a run's ``precision``: ``torch.autocast`` to bfloat16
    for ``"bf16"``, a disabled one for ``"fp32"``."""
    if precision not in ("fp32", "bf16"):
        raise ValueError(f"precision must be 'fp32' or 'bf16', got {precision!r}")
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16,
                          enabled=precision == "bf16")


def train_epoch(model, opt, train: List, epoch: int, seed: int, progress: bool,
                precision: str = "fp32"):
    """One epoch over ``train`` in an order seeded by ``(seed, epoch)``;
    returns ``(mean loss, train exact-hit rate)``.  ``precision``: see
    :func:`autocast` (the loss is computed in float32 either way)."""
    model.train()
    seed_everything(epoch_seed(seed, epoch))
    order = torch.randperm(len(train)).tolist()
    total_loss, correct, count = 0.0, 0, 0
    bar = tqdm(order, desc=f"epoch {epoch}", leave=False, disable=None if progress else True,
               unit="shape", dynamic_ncols=True)
    for index in bar:
        data = train[index]
        opt.zero_grad(set_to_none=True)
        with autocast(precision, data.pos.device):
            out = model(data)
        out = out.float()
        loss = F.cross_entropy(out, data.y, ignore_index=-1)  # -1: unlabelled vertex
        loss.backward()
        opt.step()
        total_loss += float(loss.detach())
        labelled = data.y >= 0
        correct += int((out.detach().argmax(dim=1)[labelled] == data.y[labelled]).sum())
        count += int(labelled.sum())
        bar.set_postfix(loss=f"{total_loss / (bar.n + 1):.4f}")
    bar.close()
    return total_loss / len(train), correct / max(count, 1)


def targets(data) -> torch.Tensor:
    """The labels a shape is scored against: those of its original vertices
    (``orig_y``) when it was remeshed, else ``y``."""
    orig = getattr(data, "orig_y", None)
    return data.y if orig is None else orig


def exact_hit_rate(pred: torch.Tensor, target: torch.Tensor) -> float:
    """Fraction of the labelled vertices (``target >= 0``) whose prediction is exact."""
    labelled = target >= 0
    return float((pred[labelled] == target[labelled]).double().mean())


@torch.no_grad()
def predict(model, shapes, device, progress: bool = False,
            precision: str = "fp32") -> List[torch.Tensor]:
    """Argmax predictions of every shape (int64 on the CPU); for a remeshed
    shape, on its original vertices (class scores carried back barycentrically,
    :func:`torch_acs.transforms.remesh.to_original_vertices`)."""
    from torch_acs.transforms.remesh import to_original_vertices

    model.eval()
    preds = []
    for d in tqdm(shapes, desc="eval", leave=False, disable=None if progress else True,
                  unit="shape"):
        d = d.to(device)
        with autocast(precision, device):
            scores = model(d)
        scores = scores.float()
        if getattr(d, "orig_index", None) is not None:
            scores = to_original_vertices(scores, d.orig_index, d.orig_bary)
        preds.append(scores.argmax(dim=1).cpu())
    return preds


def train(config: RunConfig, *, resume: bool = False, overwrite: bool = False,
          command: Optional[str] = None) -> Dict[str, Any]:
    """Train and evaluate one run; returns the result record (also ``result.json``).

    Args:
        config: The run (unset defaults are resolved here, or taken from the
            checkpoint on a resume).
        resume: Continue ``<out>/checkpoint.pt`` (a fresh start if there is none).
        overwrite: Start afresh even if ``<out>`` holds a checkpoint.
        command: The command line recorded in the result (default: a
            ``python -m benchmarks train`` line rebuilt from ``config``).

    Raises:
        RunError: ``<out>`` holds a checkpoint and neither ``resume`` nor
            ``overwrite`` is set, or the loss diverged.
        ResumeError: The checkpoint cannot be continued with ``config``.

    The process's flush-denormal state is restored on return.
    """
    before = flush_denormal_enabled()
    try:
        return _train(config, resume, overwrite, command)
    finally:
        torch.set_flush_denormal(before)


def _train(requested: RunConfig, resume: bool, overwrite: bool,
           command: Optional[str]) -> Dict[str, Any]:
    cfg = requested.resolved()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path, result_path = out / "checkpoint.pt", out / "result.json"
    log = Logger(out / "train.log")
    commands = [command or _config_command(requested)]

    checkpoint, moved_decay = None, None
    if ckpt_path.exists() and not overwrite:
        if not resume:
            raise RunError(f"{ckpt_path} exists: resume it (--resume) or start again "
                           f"(--overwrite)")
        checkpoint = load_checkpoint(ckpt_path)
        cfg, moved_decay = merge_resume(requested, checkpoint["config"], checkpoint["epoch"])
    elif resume:
        log(f"no checkpoint in {out}; starting afresh")
    if cfg.flush_denormal is None:
        cfg.flush_denormal = "on"

    torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    torch.set_flush_denormal(cfg.flush_denormal == "on")  # a no-op off x86 CPUs
    warnings.filterwarnings("ignore", message=".*non-optimized CPU version of `SplineConv`.*")
    log(commands[-1])
    log(f"model {cfg.model}, dataset {cfg.dataset}, device {device}, {cfg.threads} threads")

    started = time.perf_counter()
    data = load_data(cfg)
    preprocess_s = time.perf_counter() - started
    log(f"data: {data.info['num_train']} train / {data.info['num_test']} test shapes, "
        f"{data.num_classes} classes ({preprocess_s:.1f} s)")

    seed_everything(cfg.seed)
    model = build_run_model(cfg, data.num_classes).to(device)
    if cfg.init_weights and checkpoint is None:
        load_initial_weights(model, cfg, data.num_classes, log)
    opt, sched = make_optimiser(cfg, model)
    num_params = sum(p.numel() for p in model.parameters())
    history: List[Dict[str, Any]] = []
    epoch_done, elapsed = 0, 0.0
    started_at = _dt.datetime.now().isoformat(timespec="seconds")
    if checkpoint is not None:
        model.load_state_dict(checkpoint["model"])
        opt.load_state_dict(checkpoint["optimizer"])
        sched.load_state_dict(checkpoint["scheduler"])
        sched.milestones = Counter(_milestones(cfg))  # the state holds the stored ones
        set_rng_state(checkpoint["rng"])
        history, epoch_done = checkpoint["history"], checkpoint["epoch"]
        elapsed, started_at = checkpoint["elapsed_s"], checkpoint["started_at"]
        commands = checkpoint["commands"] + commands
        log(f"resumed from epoch {epoch_done} ({elapsed:.1f} s trained so far)")
        if moved_decay is not None:
            log(f"lr decay moved from epoch {moved_decay[0] or 'never'} to "
                f"{moved_decay[1] or 'never'} (no epoch had been decayed)")
    log(f"{num_params:,} parameters; lr {cfg.lr:g}, decay x{cfg.lr_gamma:g} from epoch "
        f"{cfg.lr_decay_epoch or 'never'}")

    evaluator = _Evaluator(cfg, data, log)
    # Move every shape once (FAUST's 100 pre-processed shapes take ~0.2 GB).
    data.train = [d.to(device) for d in data.train]
    data.test = [d.to(device) for d in data.test]
    machine = machine_info(device)

    def record(complete: bool, curve=None) -> Dict[str, Any]:
        return result_record(cfg, complete=complete, commands=commands, num_params=num_params,
                             history=history, elapsed=elapsed, preprocess_s=preprocess_s,
                             data_info=data.info, machine=machine, started_at=started_at,
                             curve=curve)

    invocation_epochs, slowest_epoch = 0, 0.0
    invocation_start = time.perf_counter()
    last_pred = None
    while epoch_done < cfg.epochs:
        stop = _stop_reason(cfg, invocation_epochs, time.perf_counter() - invocation_start,
                            slowest_epoch)
        if stop is not None:
            log(f"stopping {stop}; continue with --resume")
            write_json(result_path, record(False))
            return record(False)
        epoch = epoch_done + 1
        t0 = time.perf_counter()
        lr = opt.param_groups[0]["lr"]
        loss, train_acc = train_epoch(model, opt, data.train, epoch, cfg.seed, cfg.progress,
                                      cfg.precision)
        t1 = time.perf_counter()
        if not math.isfinite(loss):
            log(f"epoch {epoch}: loss is {loss}; stopping")
            raise RunError(f"epoch {epoch}: the loss diverged ({loss})")
        evaluate = epoch == cfg.epochs or epoch % max(cfg.eval_every, 1) == 0
        last_pred = (predict(model, data.test, device, precision=cfg.precision)
                     if evaluate else None)
        acc0 = evaluator.exact(last_pred) if evaluate else None
        entry = {"epoch": epoch, "loss": loss, "train_acc": train_acc, "test_acc_0": acc0,
                 "lr": lr, "time_s": t1 - t0, "eval_s": time.perf_counter() - t1}
        if evaluate and cfg.curve_every and epoch % cfg.curve_every == 0 and epoch < cfg.epochs:
            entry["test_acc_0.01"] = evaluator.curve(last_pred)["acc_0.01"]
        sched.step()
        history.append(entry)
        epoch_done = epoch
        invocation_epochs += 1
        epoch_s = time.perf_counter() - t0
        elapsed += epoch_s
        slowest_epoch = max(slowest_epoch, epoch_s)
        save_checkpoint(ckpt_path, {
            "config": cfg.to_dict(), "epoch": epoch_done, "model": model.state_dict(),
            "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "rng": rng_state(),
            "history": history, "elapsed_s": elapsed, "started_at": started_at,
            "commands": commands})
        extra = f" test@0.01 {100 * entry['test_acc_0.01']:.2f}%" if "test_acc_0.01" in entry else ""
        test = f" test@0 {100 * acc0:.2f}%" if evaluate else ""
        log(f"epoch {epoch}/{cfg.epochs}: loss {loss:.4f} train {100 * train_acc:.2f}%"
            f"{test}{extra} lr {lr:.2g} ({entry['time_s']:.1f} s + eval {entry['eval_s']:.1f} s)")
        write_json(result_path, record(False))

    t0 = time.perf_counter()
    if last_pred is None:  # resumed after the last epoch: evaluate the stored model
        last_pred = predict(model, data.test, device, precision=cfg.precision)
    curve = evaluator.curve(last_pred)
    elapsed_eval = time.perf_counter() - t0
    evaluator.save_predictions(out / "predictions.npz", last_pred)
    res = record(True, curve)
    res["final_eval_s"] = elapsed_eval
    res["wall_time_s"] = elapsed + elapsed_eval
    write_json(result_path, res)
    log(f"done: {cfg.model} after {len(history)} epochs: acc@0 {100 * curve['acc_0']:.2f}%, "
        f"acc@0.01 {100 * curve['acc_0.01']:.2f}% (train {res['train_time_s']:.0f} s) -> "
        f"{result_path}")
    return res


def _stop_reason(cfg: RunConfig, epochs: int, spent: float, slowest: float) -> Optional[str]:
    if cfg.stop_after is not None and epochs >= cfg.stop_after:
        return f"after {epochs} epoch(s) as asked (--stop-after)"
    if cfg.time_budget is not None and epochs and spent + slowest > cfg.time_budget:
        return (f"after {epochs} epoch(s): {spent:.0f} s spent, another epoch "
                f"(up to {slowest:.0f} s) would pass --time-budget {cfg.time_budget:g} s")
    return None


class _Evaluator:
    """Scores test predictions against the targets (geodesics built on first use).

    Shapes may differ in vertex count; vertices labelled ``-1`` are not scored."""

    def __init__(self, cfg: RunConfig, data: ExperimentData, log: Logger):
        self.cfg, self.data, self.log = cfg, data, log
        self.targets = [targets(d).cpu() for d in data.test]
        self.names = [str(d.name) for d in data.test]
        self._geodesic = None

    def exact(self, pred: List[torch.Tensor]) -> float:
        return exact_hit_rate(torch.cat(pred), torch.cat(self.targets))

    def geodesic(self):
        if self._geodesic is None:
            from torch_acs.metrics import GeodesicDistances
            t0 = time.perf_counter()
            ref = self.data.reference
            self._geodesic = GeodesicDistances(ref.pos, ref.face,
                                               cache_dir=self.cfg.geodesic_cache,
                                               progress=self.cfg.progress)
            self.log(f"reference geodesics ready ({time.perf_counter() - t0:.1f} s)")
        return self._geodesic

    def curve(self, pred: List[torch.Tensor]) -> Dict[str, Any]:
        p, t = torch.cat(pred), torch.cat(self.targets)
        labelled = t >= 0
        return princeton_summary(p[labelled], t[labelled], self.geodesic(), self.cfg.normalise)

    def save_predictions(self, path: Path, pred: List[torch.Tensor]) -> None:
        """``pred``, ``target`` as ``[S, N]`` when every shape has N vertices,
        else flat with ``sizes [S]``; ``names``, ``per_shape_acc_0``."""
        dtype = np.int32 if self.data.num_classes < 2 ** 31 else np.int64
        sizes = [len(p_) for p_ in pred]
        same = len(set(sizes)) == 1
        stack = (lambda xs: torch.stack(xs)) if same else (lambda xs: torch.cat(xs))
        per_shape = [exact_hit_rate(p_, t) for p_, t in zip(pred, self.targets)]
        arrays = dict(pred=stack(pred).numpy().astype(dtype),
                      target=stack(self.targets).numpy().astype(dtype),
                      names=np.array(self.names), per_shape_acc_0=np.array(per_shape))
        if not same:
            arrays["sizes"] = np.array(sizes)
        atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def _config_command(cfg: RunConfig) -> str:
    from .cli import command_line

    return command_line(cfg)
