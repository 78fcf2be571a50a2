"""The comparison rule of the success tables, stated as a question.

"Which policy is best on this task, and which others has the evidence not shown worse?"

- **Best**: the highest success rate among the cells of a task with at least ``min_n``
  trials (default: the median n of the task's cells, and at least 5), so one lucky trial
  cannot be "the best". Equal rates: every such cell is best; the one with most trials is
  the reference the others are tested against.
- **Not shown worse than the best**: a one-sided exact test of H1 "this policy's rate is
  lower than the best's" (Boschloo's, Fisher's for large designs), Holm-adjusted over the
  comparisons of one task by default (``family="task"``: a cell's verdict does not depend on
  which other tasks the table shows) or over the whole table (``family="table"``). The flag
  is ``not_shown_worse``: the test did not reject at α. It is not evidence of equality.
- **Equivalent to the best** (only with ``equivalence_margin`` δ): TOST of |p − p_best| < δ
  (statsmodels' score tests, asymptotic), Holm-adjusted over the same family.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._errors import ScoringError
from ._scores import CellSummary
from ._stats import compare_rates, comparison_method, equivalence_pvalue, holm_adjust

FAMILIES = ("task", "table")


@dataclass(frozen=True)
class ComparisonRule:
    """How "best" and "not shown worse than the best" are decided (see the module docstring)."""

    alpha: float = 0.05
    family: str = "task"
    min_n: int | None = None  # None: the column's median n, at least 5
    equivalence_margin: float | None = None

    def __post_init__(self):
        if self.family not in FAMILIES:
            raise ScoringError(f"comparison family must be one of {', '.join(FAMILIES)}, "
                               f"got '{self.family}'")
        if self.min_n is not None and self.min_n < 1:
            raise ScoringError("the minimum n for 'best' must be at least 1 trial")
        if self.equivalence_margin is not None and not 0 < self.equivalence_margin < 1:
            raise ScoringError("the equivalence margin must be a rate difference between 0 and 1")

    def flags(self) -> tuple[str, ...]:
        """The per-cell keys :func:`mark_best` writes."""
        keys = ("best", "p_value", "p_adj", "not_shown_worse")
        if self.equivalence_margin is not None:
            keys += ("p_equivalence", "equivalent_to_best")
        return keys

    def column_min_n(self, ns: list[int]) -> int:
        """The minimum n a cell needs to be "best" in a column of cells with trials ``ns``."""
        if self.min_n is not None:
            return self.min_n
        return max(5, math.ceil(float(np.median(ns)))) if ns else 5


def mark_best(cells: list[CellSummary], criterion: str,
              rule: ComparisonRule) -> tuple[list[CellSummary], dict]:
    """Flag best cells and test every other cell against its task's best; returns cells + meta.

    The flags are written into each cell's ``extra`` (cells are built fresh per table).
    """
    by_task: dict[str, list[CellSummary]] = {}
    for c in cells:
        by_task.setdefault(c.task, []).append(c)
    refs, min_ns = {}, {}
    for task, col in by_task.items():
        min_ns[task] = rule.column_min_n([c.n for c in col])
        refs[task] = _reference(col, criterion, min_ns[task])
    tested = [c for c in cells if refs[c.task] is not None and c is not refs[c.task]]
    raw = _one_sided(tested, refs, criterion)
    adjusted, reject = _adjust(tested, raw, rule)
    eq = _equivalence(tested, refs, criterion, rule)
    results = {id(c): i for i, c in enumerate(tested)}
    for c in cells:
        _write(c, refs[c.task], min_ns[c.task], criterion, results.get(id(c)), raw, adjusted,
               reject, eq, rule)
    return cells, _meta(rule, min_ns, refs, tested)


def references(cells: list[CellSummary], criterion: str,
               rule: ComparisonRule) -> dict[str, CellSummary | None]:
    """Each task's best cell, the one the others are tested against (None: none eligible)."""
    by_task: dict[str, list[CellSummary]] = {}
    for c in cells:
        by_task.setdefault(c.task, []).append(c)
    return {t: _reference(col, criterion, rule.column_min_n([c.n for c in col]))
            for t, col in by_task.items()}


def _reference(col: list[CellSummary], criterion: str, min_n: int) -> CellSummary | None:
    eligible = [c for c in col if c.n >= min_n]
    if not eligible:
        return None
    return max(eligible, key=lambda c: (c.success[criterion].rate, c.n))


def _one_sided(tested, refs, criterion) -> np.ndarray:
    if not tested:
        return np.array([])
    mine = [c.success[criterion] for c in tested]
    top = [refs[c.task].success[criterion] for c in tested]
    return compare_rates([r.k for r in mine], [r.n for r in mine], [b.k for b in top],
                         [b.n for b in top], alternative="less")


def _adjust(tested, raw: np.ndarray, rule: ComparisonRule) -> tuple[np.ndarray, np.ndarray]:
    """Holm over one task's comparisons (family "task") or over all of them (family "table")."""
    adjusted = np.full(len(raw), np.nan)
    reject = np.zeros(len(raw), dtype=bool)
    by_task: dict[str, list[int]] = {}
    for i, c in enumerate(tested):
        by_task.setdefault(c.task, []).append(i)
    groups = [np.arange(len(raw))] if rule.family == "table" else [np.array(g) for g in by_task.values()]
    for idx in groups:
        if len(idx):
            adjusted[idx], reject[idx] = holm_adjust(raw[idx], rule.alpha)
    return adjusted, reject


def _equivalence(tested, refs, criterion, rule: ComparisonRule):
    if rule.equivalence_margin is None or not tested:
        return None
    mine = [c.success[criterion] for c in tested]
    top = [refs[c.task].success[criterion] for c in tested]
    p = equivalence_pvalue([r.k for r in mine], [r.n for r in mine], [b.k for b in top],
                           [b.n for b in top], rule.equivalence_margin)
    return _adjust(tested, p, rule)


def _write(c, ref, min_n, criterion, i, raw, adjusted, reject, eq, rule: ComparisonRule) -> None:
    """Write best, p_value, p_adj, not_shown_worse (and the equivalence keys) into c.extra."""
    c.extra["best"] = bool(ref is not None and c.n >= min_n
                           and c.success[criterion].rate == ref.success[criterion].rate)
    c.extra["p_value"] = None if i is None else float(raw[i])
    c.extra["p_adj"] = None if i is None else float(adjusted[i])
    c.extra["not_shown_worse"] = None if ref is None else bool(i is None or not reject[i])
    if rule.equivalence_margin is not None:
        c.extra["p_equivalence"] = None if i is None or eq is None else float(eq[0][i])
        c.extra["equivalent_to_best"] = (None if ref is None or i is None or eq is None
                                         else bool(eq[1][i]))


def _meta(rule: ComparisonRule, min_ns: dict, refs: dict, tested) -> dict:
    """The rule in words (``comparison``) and as data (``comparison_rule``) for a table's meta."""
    test = comparison_method([(c.n, refs[c.task].n) for c in tested])
    family = "the comparisons of each task" if rule.family == "task" else "every comparison in the table"
    ns = sorted(set(min_ns.values()))
    words = (f"best is the highest rate among cells with at least {', '.join(map(str, ns))} trials"
             f"{' (the column median, at least 5)' if rule.min_n is None else ''}; each other cell "
             f"gets a one-sided {test} of 'worse than the best', Holm-adjusted over {family}, "
             f"α = {rule.alpha}; 'not shown worse' means that test did not reject, not that the "
             f"rates are equal")
    if rule.equivalence_margin is not None:
        words += (f"; 'equivalent' means a TOST of |difference| < {rule.equivalence_margin} "
                  f"(asymptotic score tests, Holm over the same family) rejected")
    no_best = [t for t, r in refs.items() if r is None]
    if no_best:
        words += f"; no cell has enough trials to be best in: {', '.join(no_best)}"
    return {"comparison": words, "comparison_rule": {
        "best": "highest rate with n ≥ min_n", "min_n": min_ns, "test": test,
        "sidedness": "one-sided (H1: rate below the best's)", "family": rule.family,
        "adjustment": "Holm", "alpha": rule.alpha, "flag": "not_shown_worse",
        "equivalence_margin": rule.equivalence_margin,
        "equivalence_test": None if rule.equivalence_margin is None
        else "TOST, statsmodels score tests (asymptotic)",
    }}
