#!/usr/bin/env bash
# Refresh constraints.txt: resolve the newest versions of everything in a fresh venv, then freeze.
# Run it, then `bash scripts/test.sh`, and commit constraints.txt when the suite passes.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="$(mktemp -d)/venv"
python -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip
"$venv/bin/python" -m pip install -q torch==2.13.0
"$venv/bin/python" -m pip install -q -e '.[dev,offline,ray]'
{
  echo "# What CI installs (pip constraints): the versions the suite last passed with."
  echo "# Refresh with: bash scripts/lock.sh   (fresh venv, newest versions, then pip freeze)"
  echo "# torch is the CPU build from the machine's disk: pip install torch==2.13.0 first."
  "$venv/bin/python" -m pip freeze --exclude-editable | sed -E 's/^torch==([0-9.]+)\+cpu$/torch==\1/'
} > constraints.txt
rm -rf "$(dirname "$venv")"
echo "constraints.txt: $(grep -vc '^#' constraints.txt) pinned packages"
