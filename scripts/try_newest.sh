#!/usr/bin/env bash
# Report-only: install the newest releases (ignoring constraints.txt) in a fresh venv and run a
# representative quick selection there; prints what breaks, always exits 0. Refresh the pins with
# scripts/lock.sh (then the whole suite runs on them).
# The selection (SQLite only; not slow, browser or postgres tests): the scoring library (numpy,
# scipy, pandas, statsmodels, scikit-learn, choix, hypothesis) and its command line (Typer), the
# service's API, accounts with the sign-in page, and migrations (FastAPI, Starlette, Pydantic,
# SQLModel/SQLAlchemy, Alembic, Jinja2, argon2), and offline datasets and checkpoints (torch,
# safetensors, pyarrow, h5py). Pass pytest arguments (paths) to run another selection.
set -uo pipefail
cd "$(dirname "$0")/.."
dir="$(mktemp -d)"
trap 'rm -rf "$dir"' EXIT
echo "== newest versions: installing into a fresh venv (report only)"
python -m venv "$dir/venv"
py="$dir/venv/bin/python"
if ! { "$py" -m pip install -q torch==2.13.0 && "$py" -m pip install -q -e '.[dev,offline,ray]'; } \
    > "$dir/install.log" 2>&1; then
  echo "== newest versions: the install FAILED:"; tail -20 "$dir/install.log"; exit 0
fi
"$py" -m pip freeze --exclude-editable | sed -E 's/\+cpu$//' | sort > "$dir/newest.txt"
grep -v '^#' constraints.txt | sed -E 's/\+cpu$//' | sort > "$dir/pinned.txt"
echo "== newest versions: packages that differ from constraints.txt:"
comm -13 "$dir/pinned.txt" "$dir/newest.txt" | sed 's/^/   /'
quick=(tests/scoring tests/app/test_service_crud.py tests/app/test_service_auth.py
       tests/app/test_service_migrations.py
       tests/offline/test_offline_datasets.py tests/offline/test_offline_checkpoints.py)
[ $# -gt 0 ] && quick=("$@")
if "$py" -m pytest -q -n 2 -p no:cacheprovider -m "not slow and not browser and not postgres" \
    "${quick[@]}" > "$dir/tests.log" 2>&1; then
  echo "== newest versions: the quick suite passes ($(tail -1 "$dir/tests.log"))"
else
  echo "== newest versions: the quick suite FAILS with them (pins stay; see above what changed):"
  grep -E '^(FAILED|ERROR)' "$dir/tests.log" | head -30
  tail -1 "$dir/tests.log"
fi
exit 0
