#!/usr/bin/env bash
# Set up and run the whole test suite on this machine: system packages the suite needs
# (Chromium, pdflatex, a running PostgreSQL), the CPU build of torch, the project pinned
# by constraints.txt, then ruff and every test, printing the 25 slowest (where CI's time goes).
# A test that would be skipped fails instead.
#   VITACEVAL_UNPINNED=1  install the newest versions instead of constraints.txt
set -euo pipefail
cd "$(dirname "$0")/.."

missing=()
command -v chromium >/dev/null 2>&1 || missing+=(chromium)
command -v pdflatex >/dev/null 2>&1 || missing+=(texlive-latex-base texlive-latex-recommended)
command -v pg_isready >/dev/null 2>&1 || missing+=(postgresql)
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "installing system packages the suite needs: ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q && apt-get install -y -q "${missing[@]}"
  else
    echo "error: the suite needs these system packages: ${missing[*]}" >&2
    echo "       install them with: sudo apt-get install -y ${missing[*]}" >&2
    exit 2
  fi
fi

# PostgreSQL for the database tests (trust auth on 127.0.0.1:5432, or VITACEVAL_TEST_POSTGRES).
if [ -z "${VITACEVAL_TEST_POSTGRES:-}" ] && ! pg_isready -h 127.0.0.1 -p 5432 -q 2>/dev/null; then
  if command -v pg_ctlcluster >/dev/null 2>&1 && [ -d /etc/postgresql ]; then
    pg_ctlcluster --skip-systemctl-redirect "$(ls /etc/postgresql | head -1)" main start || true
  fi
  for _ in $(seq 1 30); do pg_isready -h 127.0.0.1 -p 5432 -q && break; sleep 1; done
  if ! pg_isready -h 127.0.0.1 -p 5432 -q; then
    echo "error: no PostgreSQL answers on 127.0.0.1:5432 (trust auth, user postgres)." >&2
    echo "       start one (pg_ctlcluster <version> main start) or set VITACEVAL_TEST_POSTGRES to its URL" >&2
    exit 2
  fi
fi

pins=(-c constraints.txt)
[ "${VITACEVAL_UNPINNED:-0}" = 1 ] && pins=()
python -m pip install -q torch==2.13.0
python -m pip install -q "${pins[@]}" -e '.[dev,offline,ray]'
ruff check .
VITACEVAL_NO_SKIPS=1 python -m pytest -q -n 2 --dist loadgroup --durations=25 "$@"
