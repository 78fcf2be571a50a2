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


_cmp_spec = importlib.util.spec_from_file_location(
    "comparisons", Path(__file__).parents[2] / "bench" / "comparisons.py")
cmp_bench = importlib.util.module_from_spec(_cmp_spec)
_cmp_spec.loader.exec_module(cmp_bench)


@pytest.mark.slow
def test_the_comparison_bench_runs_small(paper_trials):
    """bench/comparisons.py at a reduced size: exact sizes ≤ α, the paper's comparisons found."""
    out = cmp_bench.report(paper_trials, [2, 5], 30, exact_coverage_max=5, print_=lambda *_: None)
    assert all(row["boschloo"] <= 0.05 + 1e-12 for row in out["size"])
    assert all(row["success"] >= 0.95 - 1e-9 for row in out["coverage"])
    floor = 0.05 + 3 * np.sqrt(0.05 * 0.95 / 30)  # α plus Monte Carlo noise
    assert all(row["hns"] <= floor for row in out["size"])
    # the unequal-spread nulls counted exactly (an arm of no spread at 5 vs 5 used to reject)
    assert all(row["hns_half_coin"] <= 0.05 and row["hns_narrow_wide"] <= 0.05
               and row["hns_constant_coin"] <= 0.05 for row in out["size"])
    paper = out["paper"]
    assert paper["comparisons"] == 30
    assert paper["Δ HNS permutation"] >= 16 > paper["Δ HNS betting (Bonferroni)"]
    assert paper["success Boschloo"] > paper["success CP (Bonferroni)"]
    assert all(row["hns"] >= row["hns_bonferroni"] for row in out["power"])


@pytest.mark.parametrize("policy", ["ACT", "HATO", "ViTacFormer w/o Two-Stage"])
def test_delta_hns_interval_keeps_95_percent_where_the_arms_differ_in_shape(paper_trials, policy):
    """Peg Insertion, ViTacFormer (HNS 1.0 in 7 trials of 10, else 7/9) against a policy whose
    HNS is mostly low but sometimes 1.0, 5 trials per arm, every pair of samples enumerated: with
    each arm's own variance in Hsu's floor these intervals covered 0.931–0.938 (a sample that
    misses the rare 1.0s has its mean and its spread off together); the pseudo-trials of every
    arm bring them above 95%."""
    pair = cmp_bench.paper_pairs(paper_trials)[("peg_insertion", policy)]
    assert cmp_bench.exact_hns_coverage(pair, 5) >= 0.95


@pytest.mark.slow
def test_delta_hns_interval_keeps_95_percent_on_every_paper_pair_exactly(paper_trials):
    """README: ViTacFormer against each other policy of the four short tasks (28 pairs), 5 trials
    per arm, exactly: the smallest coverage is at least 95% (at 10 trials too, which takes about
    ten minutes: ``bench/comparisons.py --exact-coverage 5,10``)."""
    (row,) = cmp_bench.exact_coverage_report(paper_trials, [5], before=False, print_=lambda *_: None)
    assert row["now"] >= 0.95, row
