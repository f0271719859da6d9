"""Experiments and timings of torch_acs; run them as ``python -m benchmarks <command>``
from the repository root (see :mod:`benchmarks.__main__`)."""
from pathlib import Path

#: The repository root (result files default to ``REPO / "results"``).
REPO = Path(__file__).resolve().parents[1]
