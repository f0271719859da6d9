"""Result files of the benchmarks: JSON written atomically, and the command line that made them."""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np


def _json_default(obj):
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def write_json(path: Path, obj: Any) -> None:
    """``obj`` as indented JSON (numpy scalars/arrays and paths converted), written
    atomically with :func:`torch_acs.datasets.cache.atomic_write`."""
    from torch_acs.utils.files import atomic_write

    text = json.dumps(obj, indent=1, default=_json_default).encode()
    atomic_write(Path(path), lambda f: f.write(text + b"\n"))


def script_command(argv: Optional[Sequence[str]] = None) -> str:
    """``<script name> <arguments>`` of this invocation (``argv`` as passed to ``main``)."""
    return " ".join([Path(sys.argv[0]).name] + list(argv if argv else sys.argv[1:]))
