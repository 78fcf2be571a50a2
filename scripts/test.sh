#!/usr/bin/env bash
# Set up and run the whole test suite: the CPU build of torch first, then the project.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install -q torch==2.13.0
python -m pip install -q -e '.[dev]'
ruff check .
python -m pytest -q -n 2 --dist loadgroup "$@"
