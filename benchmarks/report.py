"""Result files of the benchmarks: JSON written atomically
(:func:`torch_acs.utils.files.write_json`), and the command line that made them."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Optional, Sequence, Union

from torch_acs.utils.files import write_json

__all__ = ["write_json", "save_result", "script_command"]


def save_result(path: Optional[Union[str, Path]], result: Any) -> None:
    """``result`` written as JSON to ``path`` and the path printed; nothing when
    ``path`` is empty (a benchmark run without ``--out``)."""
    if path:
        write_json(path, result)
        print(f"wrote {path}")


def script_command(argv: Optional[Sequence[str]] = None, name: Optional[str] = None) -> str:
    """``python -m benchmarks <name> <arguments>`` of this invocation (``argv`` as
    passed to ``main``, ``None`` for this process's command line; ``name``, e.g.
    ``"speed layer"``, defaults to the subcommand being run)."""
    name = name or _current_command()
    return " ".join(["python -m benchmarks", name] + list(sys.argv[2:] if argv is None else argv))


def _current_command() -> str:
    return sys.argv[1] if len(sys.argv) > 1 else "?"
