"""Plot the Princeton curves of several correspondence results into one PNG.

    python -m benchmarks curves runs/*/result.json --out results/faust_curves.png

Each result JSON is one curve (% of correspondences with normalised geodesic
error <= r, r in [0, 0.1]); the legend gives the model, epochs, acc@0 and
acc@0.01.  Incomplete runs (no curve yet) are skipped with a message.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Iterable, List, Optional, Sequence


def load_results(paths: Iterable[str]) -> List[dict]:
    """Read result JSONs (a folder stands for its ``result.json``)."""
    results = []
    for path in paths:
        path = Path(path)
        if path.is_dir():
            path = path / "result.json"
        with open(path, encoding="utf-8") as f:
            res = json.load(f)
        if "method" in res and "after" in res:  # a benchmarks.refine report
            res = refined_result(res, path)
        res["_path"] = str(path)
        results.append(res)
    return results


def refined_result(report: dict, path: Path) -> dict:
    """A :mod:`benchmarks.refine` report as a result: the refined map's curve,
    labelled with the training run it refines and the method."""
    source = report.get("source")
    train_json = Path(report.get("predictions", "")).with_name("result.json")
    if source is None and train_json.exists():
        source = json.loads(train_json.read_text(encoding="utf-8"))
    after = report["after"]
    res = dict(source or {}, complete=True, command=report.get("command"),
               acc_0=after["acc_0"], **{"acc_0.01": after["acc_0.01"]},
               princeton={"thresholds": after["thresholds"], "curve": after["curve"],
                          "normalise": (source or {}).get("config", {}).get("normalise",
                                                                             "sqrt_area")})
    res["label"] = (describe(source) if source else "predictions") + f" + {report['method']}"
    res.setdefault("dataset", "faust")
    return res


def describe(res: dict) -> str:
    """Model name with the configuration that tells runs apart, e.g.
    ``acscnn H=4 K=8 4x32 robust`` or ``cheb K=8 4x32``."""
    if res.get("label"):
        return res["label"]
    cfg, model = res.get("config") or {}, res.get("model", "?")
    if not cfg:
        return model
    parts = [model]
    if model == "acscnn":
        parts.append(f"H={cfg.get('num_angles')} K={cfg.get('K')}")
    elif model == "cheb":
        parts.append(f"K={cfg.get('K')}")
    parts.append(f"{cfg.get('layers')}x{cfg.get('hidden')}")
    if model == "acscnn":
        parts.append("alpha=0" if cfg.get("alpha") == 0 else cfg.get("directions", "?"))
    if cfg.get("input", "const") != "const":
        parts.append(f"input={cfg['input']}")
    return " ".join(str(x) for x in parts)


def label(res: dict, with_dataset: bool = False) -> str:
    name = describe(res)
    if with_dataset:
        name = f"{name} [{res.get('dataset', '?')}]"
    acc0, acc1 = res.get("acc_0"), res.get("acc_0.01")
    parts = [f"{name} ({res.get('epochs', '?')} ep)"]
    if acc0 is not None:
        parts.append(f"@0 {100 * acc0:.2f}%")
    if acc1 is not None:
        parts.append(f"@0.01 {100 * acc1:.2f}%")
    return ", ".join(parts)


def plot_curves(results: Sequence[dict], out: str, title: Optional[str] = None) -> int:
    """Write the PNG; returns the number of curves drawn."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6), dpi=150)
    drawn = 0
    normalise = set()
    several = len({res.get("dataset") for res in results if res.get("princeton")}) > 1
    colours = plt.get_cmap("tab20" if len(results) > 10 else "tab10").colors
    for res in results:
        curve = res.get("princeton")
        if not curve:
            print(f"skipping {res['_path']}: no Princeton curve (run incomplete?)", file=sys.stderr)
            continue
        ax.plot(curve["thresholds"], [100 * c for c in curve["curve"]], label=label(res, several),
                linewidth=1.6, color=colours[drawn % len(colours)])
        normalise.add(curve.get("normalise", "sqrt_area"))
        drawn += 1
    unit = " / ".join(sorted(normalise)) or "sqrt_area"
    ax.set_xlabel(f"geodesic error r (divided by {unit.replace('_', ' ')})")
    ax.set_ylabel("% correspondences with error ≤ r")
    ax.set_xlim(0, 0.1)
    ax.set_ylim(0, 100)
    ax.grid(True, alpha=0.3)
    datasets = sorted({res.get("dataset", "?") for res in results if res.get("princeton")})
    ax.set_title(title or f"Princeton benchmark ({', '.join(datasets) or 'no results'})")
    if drawn:  # beside the axes: many curves crowd the top-left corner
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return drawn


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks curves", description=__doc__.split("\n\n")[0])
    p.add_argument("results", nargs="+", help="result JSON files or run folders")
    p.add_argument("--out", default="princeton_curves.png")
    p.add_argument("--title", default=None)
    args = p.parse_args(argv)
    drawn = plot_curves(load_results(args.results), args.out, args.title)
    print(f"{drawn} curve(s) -> {args.out}")
    return 0 if drawn else 1
