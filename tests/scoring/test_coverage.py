"""A small version of ``bench/coverage.py``: every printed interval keeps its 95% from n = 2."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location(
    "coverage_bench", Path(__file__).parents[2] / "bench" / "coverage.py")
cov = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cov)

REPS = 400
FLOOR = 0.95 - 2.5 * np.sqrt(0.95 * 0.05 / REPS)  # nominal, less Monte-Carlo noise


@pytest.fixture(scope="module")
def populations(paper_trials):
    pops = cov.hns_populations(paper_trials)
    keep = ["peg_insertion/ViTacFormer", "book_flip/DP", "make_hamburger/ACT", "skewed",
            "all ones", "lattice uniform"]
    return {k: pops[k] for k in keep}


@pytest.mark.parametrize("n", [2, 3, 5, 10])
def test_hns_and_delta_hns_intervals_cover(populations, n):
    rng = np.random.default_rng(n)
    for name, pop in populations.items():
        assert cov.betting_coverage(pop, n, REPS, rng) >= FLOOR, name
    ours = populations["peg_insertion/ViTacFormer"]
    for name in ("book_flip/DP", "skewed"):
        assert cov.diff_coverage(ours, populations[name], n, REPS, rng) >= FLOOR, name


@pytest.mark.parametrize("n", [2, 3, 5, 10, 30])
def test_success_intervals_cover_exactly(n):
    for p in (0.02, 0.1, 0.4, 0.7, 0.9, 1.0):
        assert cov.rate_coverage(p, n, "cp") >= 0.95
        assert cov.rate_diff_coverage(1.0 if p < 1 else 0.9, p, n, "cp") >= 0.95
    # the intervals we stopped printing do not: this is why
    assert min(cov.rate_coverage(p, 10, "wilson") for p in (0.7, 0.9)) < 0.95
