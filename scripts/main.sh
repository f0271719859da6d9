#!/usr/bin/env bash
# The main job: on a fresh machine, set up .venv, then run one complete
# correspondence experiment (ACSCNN vs a PyG baseline; FAUST when present,
# else the synthetic dataset) and print the Princeton accuracies.
# Arguments go to `python -m benchmarks main` (see --help).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
exec "${TORCH_ACS_VENV:-.venv}/bin/python" -m benchmarks main "$@"
