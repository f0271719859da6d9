"""A markdown table of correspondence results.

    python -m benchmarks table runs/*/result.json [--out results/faust.md]

One row per result JSON: model, dataset, acc@0, acc@0.01, epochs, train wall
time and time per epoch, parameters, machine (CPU model / GPU, threads), torch
version, and the exact commands that produced it (the first and every resume).  Rows are sorted by
dataset, then acc@0 (best first).  Runs stopped before their last epoch are
marked ``(incomplete)``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, List, Optional, Sequence

from benchmarks.results.curves import describe, load_results

COLUMNS = ["model", "dataset", "acc@0", "acc@0.01", "epochs", "wall time", "s/epoch", "params",
           "machine", "torch", "command"]


def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:.2f} %"


def _duration(seconds) -> str:
    if seconds is None:
        return "–"
    seconds = float(seconds)
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


def _machine(m: dict) -> str:
    if not m:
        return "–"
    where = m.get("gpu") or m.get("cpu_model", "?")
    if m.get("gpu"):
        return where
    return f"{where}, {m.get('torch_threads', '?')} threads / {m.get('cores_available', '?')} cores"


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def row(res: dict) -> List[str]:
    machine = res.get("machine", {})
    model = describe(res) + ("" if res.get("complete") else " (incomplete)")
    return [model, res.get("dataset", "?"), _pct(res.get("acc_0")), _pct(res.get("acc_0.01")),
            str(res.get("epochs", "?")), _duration(res.get("wall_time_s")),
            "–" if res.get("time_per_epoch_s") is None else f"{res['time_per_epoch_s']:.1f}",
            f"{res['num_parameters'] / 1e6:.2f} M" if res.get("num_parameters") else "–",
            _machine(machine), machine.get("torch", "–"), _commands(res)]


def _commands(res: dict) -> str:
    """The starting command, then each ``--resume`` that followed (a resume may
    lengthen the run or move its lr decay, so the first alone can mislead)."""
    commands = res.get("commands") or [res.get("command", "?")]
    text = f"`{commands[0]}`"
    if len(commands) > 1:
        text += "; resumed as " + ", ".join(f"`{c}`" for c in commands[1:])
    return text


def results_table(results: Sequence[dict]) -> str:
    """The markdown table (header, separator, one line per result)."""
    ordered = sorted(results, key=lambda r: (r.get("dataset", ""), -(r.get("acc_0") or 0.0)))
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "|".join(" --- " for _ in COLUMNS) + "|"]
    for res in ordered:
        lines.append("| " + " | ".join(_cell(c) for c in row(res)) + " |")
    return "\n".join(lines) + "\n"


def table_cli(argv: Optional[Sequence[str]], prog: str, description: str,
              make_table: Callable[[List[dict]], str]) -> int:
    """Command line shared by the result tables: result files in, markdown out
    (stdout, and ``--out`` when given)."""
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("results", nargs="+", help="result JSON files or run folders")
    p.add_argument("--out", default=None, help="also write the table to this file")
    args = p.parse_args(argv)
    table = make_table(load_results(args.results))
    sys.stdout.write(table)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(table, encoding="utf-8")
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    return table_cli(argv, "python -m benchmarks table", __doc__.split("\n\n")[0],
                     results_table)
