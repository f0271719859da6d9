"""Result files of the benchmarks: JSON written atomically
(:func:`torch_acs.utils.files.write_json`), and the command line that made them."""
from __future__ import annotations

import sys
from typing import Optional, Sequence

from torch_acs.utils.files import write_json

__all__ = ["write_json", "script_command"]


def script_command(argv: Optional[Sequence[str]] = None, name: Optional[str] = None) -> str:
    """``python -m benchmarks <name> <arguments>`` of this invocation (``argv`` as
    passed to ``main``, ``None`` for this process's command line; ``name``, e.g.
    ``"speed layer"``, defaults to the subcommand being run)."""
    name = name or _current_command()
    return " ".join(["python -m benchmarks", name] + list(sys.argv[2:] if argv is None else argv))


def _current_command() -> str:
    return sys.argv[1] if len(sys.argv) > 1 else "?"
