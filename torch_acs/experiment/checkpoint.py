"""The checkpoint of a run and the rules of ``--resume``.

``checkpoint.pt`` holds the model, optimiser and scheduler states, the RNG
states, the epoch, the history, the elapsed time, the configuration and every
command of the run.  It is written atomically after each epoch; each epoch's
randomness is seeded from ``(seed, epoch)``, so stopping at any point and
resuming gives the numbers of an uninterrupted run (bit for bit on the CPU).

:func:`merge_resume` decides whether a new configuration may continue a stored
one (see :mod:`torch_acs.experiment.config` for the per-field policy) and
returns the configuration the resumed run uses, or raises :class:`ResumeError`
saying which fields differ.
"""
from __future__ import annotations

import dataclasses
import random
from pathlib import Path
from typing import Any, Dict, Optional, Tuple

import numpy as np
import torch

from torch_acs.utils.files import atomic_save

from .config import RunConfig

__all__ = ["CHECKPOINT_FORMAT", "ResumeError", "save_checkpoint", "load_checkpoint",
           "merge_resume", "decay_ahead", "epoch_seed", "seed_everything", "rng_state",
           "set_rng_state"]

CHECKPOINT_FORMAT = "torch_acs-correspondence-checkpoint/1"


class ResumeError(ValueError):
    """A checkpoint cannot be continued with the given configuration."""


def save_checkpoint(path: Path, state: Dict[str, Any]) -> None:
    atomic_save({"format": CHECKPOINT_FORMAT, **state}, Path(path))


def load_checkpoint(path: Path) -> Dict[str, Any]:
    """Read ``path``; :class:`ResumeError` if it is not a run checkpoint."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ResumeError(f"{path} is not a {CHECKPOINT_FORMAT} file")
    return state


def decay_ahead(decay_epoch: Optional[int], epochs_done: int) -> bool:
    """Whether a decay from ``decay_epoch`` (0: never) leaves every epoch done
    so far and the next one at the undecayed rate."""
    return not decay_epoch or decay_epoch > epochs_done + 1


def merge_resume(requested: RunConfig, stored: Dict[str, Any],
                 epochs_done: int) -> Tuple[RunConfig, Optional[Tuple[int, int]]]:
    """The configuration with which ``requested`` continues a checkpoint.

    Args:
        requested: The new invocation's configuration, *before*
            :meth:`~RunConfig.resolved` (``None`` = "not given").
        stored: The checkpoint's configuration (a dict, as saved).
        epochs_done: Epochs the checkpoint has completed.

    Returns:
        ``(config, moved_decay)``: the resolved configuration to run with, and
        ``(old, new)`` when the decay epoch moved (else ``None``).

    Raises:
        ResumeError: A ``fixed`` field differs.
    """
    # runs from before the option existed computed with denormals kept
    stored = dict(stored, flush_denormal=stored.get("flush_denormal") or "off")
    fill = {k: stored[k] for k in ("lr", "lr_decay_epoch", "kernel_size", "flush_denormal")
            if getattr(requested, k) is None and k in stored}
    cfg = dataclasses.replace(requested, **fill).resolved()
    old_cfg = RunConfig.from_dict(stored)
    moved = None
    if cfg.lr_decay_epoch != old_cfg.lr_decay_epoch:
        if decay_ahead(old_cfg.lr_decay_epoch, epochs_done) and \
                decay_ahead(cfg.lr_decay_epoch, epochs_done):
            moved = (old_cfg.lr_decay_epoch, cfg.lr_decay_epoch)
        else:
            raise ResumeError(f"lr_decay_epoch cannot move from {old_cfg.lr_decay_epoch} to "
                              f"{cfg.lr_decay_epoch} after {epochs_done} epoch(s): an epoch done "
                              f"or next would change its learning rate")
    old, new = old_cfg.identity(), cfg.identity()
    diff = {k: (old[k], new[k]) for k in new if old[k] != new[k]}
    if diff:
        raise ResumeError("resume with a different configuration than the checkpoint: "
                          + ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in diff.items()))
    return cfg, moved


# --------------------------------------------------------------------------- randomness
def epoch_seed(seed: int, epoch: int) -> int:
    return (int(seed) * 1_000_003 + int(epoch) * 7_919) % (2 ** 63)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2 ** 32))
    torch.manual_seed(seed)


def rng_state() -> Dict[str, Any]:
    np_state = np.random.get_state()
    state = {"torch": torch.get_rng_state(),
             "numpy": {"key": torch.from_numpy(np_state[1].astype(np.int64)),
                       "pos": int(np_state[2]), "has_gauss": int(np_state[3]),
                       "gauss": float(np_state[4])},
             "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["key"].numpy().astype(np.uint32), n["pos"],
                         n["has_gauss"], n["gauss"]))
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
