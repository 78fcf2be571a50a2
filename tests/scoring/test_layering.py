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


# Named by issue 14 (grader agreement): the only third-party packages beyond numpy, pandas,
# scipy and statsmodels that scoring may use.
ALLOWED_EXTRA = ("krippendorff",)  # quadratic κ is our own formula now (tests compare it with scikit-learn)


def test_grader_agreement_uses_only_the_allowed_extra_packages():
    code = (
        "import sys, numpy as np, scoring; "
        "t = scoring.load_benchmark(scoring.DEFAULT_BENCHMARK).tasks[0]; "
        "r = np.array([[[0, 1], [2, 3], [1, 1]], [[0, 2], [2, 3], [1, 0]]], dtype=float); "
        "scoring.grading_agreement(t, r, ['a', 'b'], seed=0, resamples=5); "
        "print(','.join(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = set(out.stdout.strip().split(","))
    assert set(ALLOWED_EXTRA) <= loaded
    assert not loaded & set(FORBIDDEN), loaded & set(FORBIDDEN)
