"""Helpers shared by the benchmarks: machine description and interleaved timing.

Only the standard library is imported at module level, so scripts that must
limit BLAS/OpenMP threads before numpy or torch load can import this first.
"""
from __future__ import annotations

import time
from typing import Callable, List, Sequence, Tuple, TypeVar

T = TypeVar("T")


def cpu_model() -> str:
    """The CPU's model name (:func:`torch_acs.utils.machine.cpu_model`, imported
    only when called, so this module stays free of torch at import)."""
    from torch_acs.utils.machine import cpu_model as _cpu_model

    return _cpu_model()


def synchronize(device) -> None:
    """Wait for queued CUDA work on ``device`` (a no-op on the CPU)."""
    if getattr(device, "type", str(device)) == "cuda":
        import torch

        torch.cuda.synchronize(device)


def timed(fn: Callable[[], T], device=None) -> Tuple[float, T]:
    """``(seconds, fn())``, with the device synchronised on both sides."""
    if device is not None:
        synchronize(device)
    t0 = time.perf_counter()
    out = fn()
    if device is not None:
        synchronize(device)
    return time.perf_counter() - t0, out


def rotated(names: Sequence[str], round_index: int) -> List[str]:
    """``names`` rotated by ``round_index``: the order of one interleaved round.

    Rotating the order each round keeps any drift of a noisy machine (turbo,
    caches, other jobs) from always favouring the implementation timed first.
    """
    names = list(names)
    if not names:
        return names
    k = round_index % len(names)
    return names[k:] + names[:k]
