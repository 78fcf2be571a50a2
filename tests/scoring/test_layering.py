"""The scoring library stays pure: no web, database, template, plotting or torch imports."""

from __future__ import annotations

import subprocess
import sys

import scoring

FORBIDDEN = ("app", "fastapi", "starlette", "sqlmodel", "sqlalchemy", "jinja2", "plotly",
             "torch", "pydantic", "uvicorn")


def test_importing_scoring_pulls_in_no_application_library():
    code = (
        "import sys, scoring, scoring._audit, scoring._export; "
        "print(','.join(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = set(out.stdout.strip().split(","))
    assert "scoring" in loaded
    assert not loaded & set(FORBIDDEN), loaded & set(FORBIDDEN)


def test_public_api_is_sorted_and_complete():
    public = {n for n in dir(scoring) if not n.startswith("_")
              and not isinstance(getattr(scoring, n), type(scoring))}
    # isort-style order: CONSTANTS, then Classes, then functions, each alphabetical.
    def kind(n: str) -> tuple[int, str]:
        return (0 if n.isupper() else 1 if n[0].isupper() else 2, n)

    assert scoring.__all__ == sorted(scoring.__all__, key=kind)
    assert set(scoring.__all__) == public
