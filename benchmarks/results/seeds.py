"""Runs that differ only in their seed, summarised: test accuracy per epoch.

    python -m benchmarks seeds runs/dirs_*_s* [--out results/faust/directions.md]

Groups result JSONs (or run folders) by :func:`benchmarks.results.curves.describe`
and the number of epochs, and writes a markdown table: per group, the seeds,
the test accuracy at r = 0 after every epoch (mean over seeds, then each seed)
and the final acc@0 / acc@0.01 as mean and range.
"""
from __future__ import annotations

import statistics
from collections import defaultdict
from typing import Dict, List, Optional, Sequence, Tuple

from benchmarks.results.curves import describe
from benchmarks.results.table import table_cli


def _pct(x: Optional[float]) -> str:
    return "–" if x is None else f"{100 * x:.1f}"


def group_runs(results: Sequence[dict]) -> Dict[Tuple[str, str], List[dict]]:
    groups: Dict[Tuple[str, str], List[dict]] = defaultdict(list)
    for res in results:
        groups[(describe(res), res.get("dataset", "?"))].append(res)
    for runs in groups.values():
        runs.sort(key=lambda r: (r.get("config") or {}).get("seed", 0))
    return dict(groups)


def _spread(values: List[Optional[float]]) -> str:
    values = [v for v in values if v is not None]
    if not values:
        return "–"
    mean = statistics.fmean(values)
    if len(values) == 1:
        return f"{100 * mean:.2f} %"
    return f"{100 * mean:.2f} % ({100 * min(values):.2f}–{100 * max(values):.2f})"


def summary_table(results: Sequence[dict]) -> str:
    lines = ["| runs | dataset | seeds | epochs | test acc@0 per epoch, mean (per seed) | "
             "final acc@0 mean (range) | final acc@0.01 mean (range) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for (name, dataset), runs in sorted(group_runs(results).items()):
        seeds = [str((r.get("config") or {}).get("seed", "?")) for r in runs]
        epochs = min(len(r.get("history") or []) for r in runs)
        per_epoch = []
        for e in range(epochs):
            accs = [r["history"][e].get("test_acc_0") for r in runs]
            known = [a for a in accs if a is not None]
            mean = _pct(statistics.fmean(known)) if known else "–"
            per_epoch.append(f"{mean} ({'/'.join(_pct(a) for a in accs)})" if len(runs) > 1
                             else mean)
        incomplete = "" if all(r.get("complete") for r in runs) else " (incomplete)"
        lines.append(f"| {name}{incomplete} | {dataset} | {', '.join(seeds)} | {epochs} | "
                     f"{', '.join(per_epoch)} | {_spread([r.get('acc_0') for r in runs])} | "
                     f"{_spread([r.get('acc_0.01') for r in runs])} |")
    return "\n".join(lines) + "\n"


def main(argv: Optional[Sequence[str]] = None) -> int:
    return table_cli(argv, "python -m benchmarks seeds", __doc__.split("\n\n")[0],
                     summary_table)
