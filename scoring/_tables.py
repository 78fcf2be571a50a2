"""The paper's tables, built once from trial data and rendered by :mod:`scoring._export`;
:mod:`scoring._registry` names them.

Every builder returns a :class:`Table`: ``cells`` (one :class:`CellSummary` per task × policy
with table-specific ``extra`` keys), ``frame`` (a numeric DataFrame whose columns each
builder documents), the ``display`` layout used by LaTeX and Markdown, and ``meta``.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
import pandas as pd

from ._comparison import ComparisonRule, mark_best, references
from ._errors import ScoringError
from ._rubric import Benchmark, Task
from ._scores import CellSummary, interval_methods, summarize
from ._stats import (
    CONFIDENCE,
    N_RESAMPLES,
    PERMUTATION_MODEL,
    compare_hns_pairs,
    compare_rates,
    comparison_method,
    diff_hns_method,
    diff_rate_method,
    holm_adjust,
    rate_diff_exact_ci,
)
from ._trials import TrialSet

ALPHA = 0.05


@dataclass(frozen=True)
class Column:
    """One display column: header, the value getter, and how to print it."""

    header: str
    value: Callable[[CellSummary], float]
    kind: str  # "text", "mean", "hns", "rate", "count", "delta"
    low: Callable[[CellSummary], float] | None = None
    high: Callable[[CellSummary], float] | None = None
    k: Callable[[CellSummary], int] | None = None
    best: str | None = "max"  # direction that is best, or None for no highlight


@dataclass(frozen=True)
class Table:
    """A built table: cells, numeric frame, display layout and provenance."""

    name: str
    title: str
    cells: list[CellSummary]
    # The numeric frame is built on first use (exports use it; a leaderboard's JSON does not).
    build_frame: Callable[[], pd.DataFrame] = field(repr=False, compare=False)
    display_rows: list[tuple[str, list[CellSummary | None]]]
    display_columns: list[tuple[str, Column]]  # (group, column); group "" for single-task tables
    meta: dict

    @cached_property
    def frame(self) -> pd.DataFrame:
        """One row per displayed policy: every number of the table, unrounded."""
        return self.build_frame()

    @property
    def rows(self) -> list[dict]:
        """JSON-ready rows, one per (task, policy) cell, unrounded."""
        return [c.to_dict() for c in self.cells]


def success_matrix(
    trials: TrialSet, *, tasks: Sequence[str] | None = None, policies: Sequence[str] | None = None,
    criterion: str = "success", intervals: bool = True, confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES, seed: int = 0, rule: ComparisonRule | None = None,
) -> Table:
    """Policies × tasks, each cell k/n under ``criterion`` (the seed paper's main table).

    Frame columns: ``policy``, ``role``, then for each task slug T: ``T:k``, ``T:n``, ``T:rate``,
    ``T:ci_low``, ``T:ci_high`` (Clopper–Pearson), ``T:best`` (highest rate among cells with
    at least the rule's minimum n), ``T:p_adj`` (Holm-adjusted one-sided exact p-value of
    "worse than the best") and ``T:not_shown_worse`` (that test did not reject; see
    :class:`ComparisonRule`). With an equivalence margin: ``T:p_equivalence`` (TOST) and
    ``T:equivalent_to_best``. Tasks that lack ``criterion`` are left out.
    """
    bm = trials.benchmark
    chosen = [t for t in (tasks or trials.tasks) if criterion in bm.task(t).criterion_names]
    if not chosen:
        raise ScoringError(f"no task with trials has a criterion named '{criterion}'")
    cells = summarize(trials, tasks=chosen, policies=policies, intervals=intervals,
                      bootstrap=False, confidence=confidence)
    rule = rule or ComparisonRule()
    cells, comparison = mark_best(cells, criterion, rule)
    policy_order = _ordered_policies(bm, cells)
    by = {(c.task, c.policy): c for c in cells}

    def build_frame() -> pd.DataFrame:
        data: dict[str, list] = {"policy": policy_order,
                                 "role": [_role(bm, p) for p in policy_order]}
        for t in chosen:
            col = [by.get((t, p)) for p in policy_order]
            data[f"{t}:k"] = [c.success[criterion].k if c else np.nan for c in col]
            data[f"{t}:n"] = [c.n if c else np.nan for c in col]
            for key in ("rate", "ci_low", "ci_high"):
                data[f"{t}:{key}"] = [getattr(c.success[criterion], key) if c else np.nan
                                      for c in col]
            for key in rule.flags():
                data[f"{t}:{key}"] = [c.extra[key] if c else np.nan for c in col]
        return pd.DataFrame(data)

    rate = _success_column(criterion, header="{task}")
    columns = [(bm.task(t).name, replace(rate, header=bm.task(t).name)) for t in chosen]
    display = [(p, [by.get((t, p)) for t in chosen]) for p in policy_order]
    meta = _meta("success-matrix", trials, cells, chosen, criterion=criterion, intervals=intervals,
                 confidence=confidence, n_resamples=n_resamples, seed=seed, bootstrap=False)
    meta.update(comparison)
    return Table("success-matrix", f"Success rate ({criterion})", cells, build_frame, display,
                 [("", c) for _, c in columns], meta)


def task_detail(
    trials: TrialSet, *, task: str, policies: Sequence[str] | None = None, intervals: bool = True,
    confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES, seed: int = 0,
) -> Table:
    """One task, a row per policy: stage means, HNS and success rate (the appendix tables).

    Frame columns: ``policy``, ``role``, ``n``, ``stage {i}`` (mean effective score of stage i),
    ``hns``, ``hns_ci_low``, ``hns_ci_high`` (BCa), then per criterion C: ``C:k``, ``C:n``,
    ``C:rate``, ``C:ci_low``, ``C:ci_high`` (Wilson), and ``interventions`` (trials with any).
    """
    return _per_task_table("task-detail", trials, task, policies, intervals, confidence,
                           n_resamples, seed, stage_header="Stage {i}")


def long_horizon(
    trials: TrialSet, *, task: str, policies: Sequence[str] | None = None, intervals: bool = True,
    confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES, seed: int = 0,
) -> Table:
    """Per-stage means per policy, overall HNS and every success criterion (long-horizon table).

    Frame columns as :func:`task_detail`; display headers are stage numbers 1…K, ``Overall``
    (HNS) and one column per criterion.
    """
    return _per_task_table("long-horizon", trials, task, policies, intervals, confidence,
                           n_resamples, seed, stage_header="{i}")


def ablation(
    trials: TrialSet, *, reference: str | None = None, policies: Sequence[str] | None = None,
    tasks: Sequence[str] | None = None, criterion: str = "success", intervals: bool = True,
    confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES, seed: int = 0,
) -> Table:
    """A reference policy against its declared ablations (or against ``policies``) on every
    task both were run on.

    Frame columns: ``task``, ``policy``, ``role`` ("reference", or the policy's role:
    "ablation", "baseline", …), ``n``, ``success_rate``, ``hns``, and for the compared rows
    ``delta_success`` (policy − reference) with ``delta_success_ci_low/high`` (the exact
    unconditional interval that inverts the printed test), ``p_value`` (two-sided Boschloo)
    and Holm ``p_adj`` over the whole table, ``delta_hns`` with ``delta_hns_ci_low/high`` (the
    studentized permutation test inverted under a location-shift model), ``hns_p_value`` and
    Holm ``hns_p_adj``. Each interval excludes 0 exactly when its test's unadjusted p-value is
    ≤ 1 − confidence. JSON rows also carry ``delta_success_method``, ``delta_hns_method`` and,
    for a Monte Carlo permutation p-value, ``hns_p_mc_error`` (99% bound of its error).
    """
    bm = trials.benchmark
    reference = reference or _default_reference(bm)
    bm.policy(reference)
    variants = _compared(bm, trials, reference, policies)
    chosen = [t for t in (tasks or trials.tasks)
              if criterion in bm.task(t).criterion_names
              and reference in trials.blocks[t].policies
              and any(v in trials.blocks[t].policies for v in variants)]
    if not chosen:
        raise ScoringError(f"no task has trials of '{reference}' and of "
                           + ("one of its ablations" if policies is None
                              else "one of the chosen policies"))
    opts = dict(confidence=confidence, n_resamples=n_resamples, seed=seed)
    cells = summarize(trials, tasks=chosen, policies=[reference, *variants], intervals=intervals,
                      **opts)
    by = {(c.task, c.policy): c for c in cells}
    pairs = [(by[(t, v)], by[(t, reference)]) for t in chosen for v in variants if (t, v) in by]
    out = _ablation_deltas(pairs, criterion, intervals, confidence=confidence, seed=seed)
    cells = [by[(t, reference)] if i == 0 else out.get((t, v), None)
             for t in chosen for i, v in enumerate([reference, *variants])]
    cells = [c for c in cells if c is not None]

    def build_frame() -> pd.DataFrame:
        return pd.DataFrame([{
            "task": c.task, "policy": c.policy,
            "role": "reference" if c.policy == reference else _role(bm, c.policy), "n": c.n,
            "success_rate": c.success[criterion].rate, "hns": c.hns,
            **{k: c.extra.get(k, np.nan) for k in (
                "delta_success", "delta_success_ci_low", "delta_success_ci_high", "p_value",
                "p_adj", "delta_hns", "delta_hns_ci_low", "delta_hns_ci_high", "hns_p_value",
                "hns_p_adj")},
        } for c in cells])

    columns = [
        ("", replace(_success_column(criterion, header="Success"), best=None)),
        ("", Column("Δ success", lambda c: c.extra.get("delta_success", np.nan), "delta",
                    low=lambda c: c.extra.get("delta_success_ci_low", np.nan),
                    high=lambda c: c.extra.get("delta_success_ci_high", np.nan), best=None)),
        ("", Column("HNS", lambda c: c.hns, "hns", low=lambda c: c.hns_ci_low,
                    high=lambda c: c.hns_ci_high, best=None)),
        ("", Column("Δ HNS", lambda c: c.extra.get("delta_hns", np.nan), "delta",
                    low=lambda c: c.extra.get("delta_hns_ci_low", np.nan),
                    high=lambda c: c.extra.get("delta_hns_ci_high", np.nan), best=None)),
    ]
    display = [(f"{bm.task(c.task).name}: {c.policy}", [c] * len(columns)) for c in cells]
    meta = _meta("ablation", trials, cells, chosen, criterion=criterion, intervals=intervals,
                 bootstrap=True, **opts)
    compared = [c for c in cells if c.policy != reference]
    designs = [(c.n, by[(c.task, reference)].n) for c in compared]
    hns_words = diff_hns_method([c.extra["hns_comparison"] for c in compared], seed)
    for c in compared:
        c.extra.pop("hns_comparison")
    meta.update(reference=reference, compared=variants,
                delta_success_ci=diff_rate_method(designs) if intervals else None,
                delta_hns_ci=hns_words if intervals else None,
                delta_hns_model=PERMUTATION_MODEL if intervals else None,
                hns_test=hns_words,
                comparison=f"two-sided {comparison_method(designs)} (success) and a two-sided "
                           f"studentized permutation test (HNS) of each policy against "
                           f"{reference}, Holm-adjusted over the whole table, α = {ALPHA}; each "
                           f"Δ interval inverts its test (unadjusted) and excludes 0 exactly "
                           f"when that test's p-value is ≤ {1 - confidence:.2g}")
    title = (f"Ablations of {reference}" if policies is None
             else f"{', '.join(variants)} against {reference}")
    return Table("ablation", title, cells, build_frame, display, columns, meta)


def _compared(bm: Benchmark, trials: TrialSet, reference: str,
              policies: Sequence[str] | None) -> list[str]:
    """The policies compared with ``reference``: its declared ablations, or ``policies``."""
    if policies is None:
        variants = [p.name for p in bm.ablations_of(reference)]
        if not variants:
            raise ScoringError(f"policy '{reference}' has no declared ablations (ablation_of); "
                               "name the policies to compare with it (--policies)")
        return variants
    known = {p for b in trials.blocks.values() for p in b.policies}
    unknown = [p for p in policies if p not in known]
    if unknown:
        raise ScoringError(f"no trials of policy '{unknown[0]}' (policies with trials: "
                           f"{', '.join(sorted(known))})")
    variants = [p for p in dict.fromkeys(policies) if p != reference]
    if not variants:
        raise ScoringError(f"name at least one policy other than the reference '{reference}'")
    return variants


def leaderboard(
    trials: TrialSet, *, task: str, criterion: str | None = None,
    policies: Sequence[str] | None = None, intervals: bool = True, seed: int = 0,
    n_resamples: int = N_RESAMPLES, rule: ComparisonRule | None = None,
) -> Table:
    """One task's policies ranked by success rate under ``criterion`` (default: the first), then HNS.

    Each row gets ``best``, ``p_adj`` and ``not_shown_worse`` under ``rule`` (see
    :class:`ComparisonRule`; the family is this one task), and each row tested against the
    best its difference from the best with the ablation table's intervals
    (:data:`DELTA_TO_BEST_KEYS`: ``delta_success`` with its exact unconditional interval,
    ``delta_hns`` with the permutation test's interval and ``hns_p_value``; two-sided 95%,
    unadjusted; meta ``delta_success_ci`` and ``delta_hns_ci`` name the methods).
    """
    bm_task = trials.benchmark.task(task)
    criterion = criterion or bm_task.criteria[0].name
    bm_task.criterion(criterion)
    table = task_detail(trials, task=task, policies=policies, intervals=intervals, seed=seed,
                        n_resamples=n_resamples)
    rule = rule or ComparisonRule()
    cells, comparison = mark_best(table.cells, criterion, rule)
    comparison.update(_deltas_to_best(cells, criterion, rule, intervals, seed=seed))
    cells.sort(key=lambda c: (-c.success[criterion].rate, -c.hns, c.policy))
    for rank, c in enumerate(cells, 1):
        c.extra["rank"] = rank
        c.extra["role"] = _role(trials.benchmark, c.policy)
    def build_frame() -> pd.DataFrame:
        position = {p: i for i, p in enumerate(table.frame["policy"])}
        frame = table.frame.iloc[[position[c.policy] for c in cells]].reset_index(drop=True)
        return frame.assign(**{key: [c.extra.get(key) for c in cells]
                               for key in (*rule.flags(), *DELTA_TO_BEST_KEYS)})

    meta = dict(table.meta, table="leaderboard", criterion=criterion, **comparison)
    display = [(c.policy, [c] * len(table.display_columns)) for c in cells]
    return replace(table, name="leaderboard", cells=cells, build_frame=build_frame,
                   display_rows=display, meta=meta)


# --- helpers --------------------------------------------------------------------------------


def _per_task_table(name, trials, task, policies, intervals, confidence, n_resamples, seed,
                    stage_header) -> Table:
    bm = trials.benchmark
    t: Task = bm.task(task)
    trials.block(task)
    cells = summarize(trials, tasks=[task], policies=policies, intervals=intervals,
                      confidence=confidence, n_resamples=n_resamples, seed=seed)
    rows = []
    for c in cells:
        row = {"policy": c.policy, "role": _role(bm, c.policy), "n": c.n}
        row.update({f"stage {i + 1}": m for i, m in enumerate(c.stage_means)})
        row.update(hns=c.hns, hns_ci_low=c.hns_ci_low, hns_ci_high=c.hns_ci_high)
        for cname, r in c.success.items():
            row.update({f"{cname}:k": r.k, f"{cname}:n": r.n, f"{cname}:rate": r.rate,
                        f"{cname}:ci_low": r.ci_low, f"{cname}:ci_high": r.ci_high})
        row["interventions"] = c.interventions
        rows.append(row)
    columns = [Column(stage_header.format(i=i + 1, name=s.name), _stage_mean(i), "mean")
               for i, s in enumerate(t.stages)]
    columns.append(Column("Overall" if name == "long-horizon" else "HNS", lambda c: c.hns, "hns",
                          low=lambda c: c.hns_ci_low, high=lambda c: c.hns_ci_high))
    for crit in t.criteria:
        header = ("Success Rate" if len(t.criteria) == 1
                  else crit.name.replace("_", " ").capitalize())
        columns.append(_success_column(crit.name, header=header, kind="percent"))
    meta = _meta(name, trials, cells, [task], criterion=None, intervals=intervals,
                 confidence=confidence, n_resamples=n_resamples, seed=seed, bootstrap=True)
    display = [(c.policy, [c] * len(columns)) for c in cells]
    return Table(name, t.name, cells, lambda: pd.DataFrame(rows), display,
                 [("", c) for c in columns], meta)


def _stage_mean(i: int) -> Callable[[CellSummary], float]:
    return lambda c: c.stage_means[i]


def _success_column(criterion: str, *, header: str, kind: str = "rate") -> Column:
    return Column(header, lambda c: c.success[criterion].rate, kind,
                  low=lambda c: c.success[criterion].ci_low,
                  high=lambda c: c.success[criterion].ci_high,
                  k=lambda c: (c.success[criterion].k, c.success[criterion].n))


DELTA_TO_BEST_KEYS = ("delta_success", "delta_success_ci_low", "delta_success_ci_high",
                      "delta_hns", "delta_hns_ci_low", "delta_hns_ci_high", "hns_p_value")


def _deltas_to_best(cells, criterion, rule, intervals, *, seed) -> dict:
    """Write each tested cell's Δ to its task's best (DELTA_TO_BEST_KEYS) into its extra;
    returns the meta naming the methods. The best cell and untested cells get None."""
    refs = references(cells, criterion, rule)
    pairs = [(c, refs[c.task]) for c in cells
             if refs.get(c.task) is not None and c is not refs[c.task]]
    for c in cells:
        c.extra.update(dict.fromkeys(DELTA_TO_BEST_KEYS))
    if not pairs:
        return {"delta_success_ci": None, "delta_hns_ci": None, "delta_hns_model": None}
    ka = [a.success[criterion].k for a, _ in pairs]
    kr = [r.success[criterion].k for _, r in pairs]
    na, nr = [a.n for a, _ in pairs], [r.n for _, r in pairs]
    if intervals:
        d_lo, d_hi = rate_diff_exact_ci(ka, na, kr, nr, CONFIDENCE)
    hns = compare_hns_pairs([(a.hns_histogram, r.hns_histogram) for a, r in pairs], seed=seed)
    for i, (a, r) in enumerate(pairs):
        a.extra.update(
            delta_success=a.success[criterion].rate - r.success[criterion].rate,
            delta_success_ci_low=_f(d_lo[i]) if intervals else None,
            delta_success_ci_high=_f(d_hi[i]) if intervals else None,
            delta_hns=a.hns - r.hns, hns_p_value=_f(hns[i].p_value),
            delta_hns_ci_low=_f(hns[i].ci_low) if intervals else None,
            delta_hns_ci_high=_f(hns[i].ci_high) if intervals else None)
    return {"delta_success_ci": diff_rate_method(list(zip(na, nr, strict=True))) + " (against "
            "the best; two-sided, unadjusted: it excludes 0 exactly when the two-sided test "
            "rejects at 5%, which is not the one-sided Holm-adjusted 'not shown worse' test)"
            if intervals else None,
            "delta_hns_ci": diff_hns_method(hns, seed) + " (against the best)" if intervals
            else None,
            "delta_hns_model": PERMUTATION_MODEL if intervals else None}


def _ablation_deltas(pairs, criterion, intervals, *, confidence, seed):
    out: dict[tuple[str, str], CellSummary] = {}
    if not pairs:
        return out
    ka = [a.success[criterion].k for a, _ in pairs]
    na = [a.n for a, _ in pairs]
    kr = [r.success[criterion].k for _, r in pairs]
    nr = [r.n for _, r in pairs]
    pvals = compare_rates(ka, na, kr, nr)
    adjusted, _ = holm_adjust(pvals, ALPHA)
    if intervals:
        d_lo, d_hi = rate_diff_exact_ci(ka, na, kr, nr, confidence)
    else:
        d_lo = d_hi = np.full(len(pairs), np.nan)
    hns = compare_hns_pairs([(a.hns_histogram, r.hns_histogram) for a, r in pairs],
                            confidence=confidence, seed=seed)
    hns_adj, _ = holm_adjust([h.p_value for h in hns], ALPHA)
    success_method = diff_rate_method([(a.n, r.n) for a, r in pairs])
    for i, (a, r) in enumerate(pairs):
        h = hns[i]
        extra = dict(a.extra, reference=r.policy,
                     delta_success=a.success[criterion].rate - r.success[criterion].rate,
                     delta_success_ci_low=_f(d_lo[i]), delta_success_ci_high=_f(d_hi[i]),
                     delta_success_method=success_method if intervals else None,
                     p_value=float(pvals[i]), p_adj=_f(adjusted[i]), delta_hns=a.hns - r.hns,
                     delta_hns_ci_low=_f(h.ci_low) if intervals else None,
                     delta_hns_ci_high=_f(h.ci_high) if intervals else None,
                     delta_hns_method=h.method, hns_p_value=_f(h.p_value),
                     hns_p_adj=_f(hns_adj[i]), hns_p_mc_error=h.mc_error, hns_comparison=h)
        out[(a.task, a.policy)] = replace(a, extra=extra)
    return out


def _f(x) -> float | None:
    return None if x is None or np.isnan(x) else float(x)


def _one_task(trials: TrialSet, task: str | None, horizon: str) -> str:
    if task:
        return task
    candidates = [t for t in trials.tasks if trials.benchmark.task(t).horizon == horizon]
    if len(candidates) == 1:
        return candidates[0]
    raise ScoringError(f"choose a task (--task); {horizon}-horizon tasks with trials: "
                       + (", ".join(candidates) or "none"))


def _default_reference(bm: Benchmark) -> str:
    ours = [p.name for p in bm.policies if p.role == "ours" and bm.ablations_of(p.name)]
    if len(ours) == 1:
        return ours[0]
    raise ScoringError("choose a reference policy (--reference): "
                       + ("several" if ours else "no") + " 'ours' policy with ablations declared")


def _ordered_policies(bm: Benchmark, cells: list[CellSummary]) -> list[str]:
    present = {c.policy for c in cells}
    declared = [p.name for p in bm.policies if p.name in present]
    return declared + sorted(present - set(declared))


def _role(bm: Benchmark, policy: str) -> str:
    return bm.policy(policy).role if bm.has_policy(policy) else "baseline"


def _meta(name, trials: TrialSet, cells, tasks, *, criterion, intervals, confidence, n_resamples,
          seed, bootstrap) -> dict:
    bm = trials.benchmark
    ns = [c.n for c in cells]
    fps = {t: bm.task(t).fingerprint for t in tasks}
    meta = {
        "table": name, "benchmark": bm.name, "tasks": list(tasks), "criterion": criterion,
        "rubric_fingerprint": _combine(fps), "task_fingerprints": fps,
        "data_hash": _cells_hash(trials, cells),
        "n_min": min(ns) if ns else 0, "n_max": max(ns) if ns else 0,
        "intervals": interval_methods(confidence=confidence) if intervals else None,
    }
    if meta["intervals"] and not bootstrap:
        meta["intervals"].pop("hns")
    if (grading := trials.grading_counts(list(tasks))) is not None:
        meta["grading"] = grading.to_dict()
    return meta


def _combine(fps: dict[str, str]) -> str:
    if len(fps) == 1:
        return next(iter(fps.values()))
    return hashlib.sha256("".join(f"{k}={v};" for k, v in sorted(fps.items())).encode()).hexdigest()


def _cells_hash(trials, cells: list[CellSummary]) -> str:
    """sha256 of the tallies behind the table's cells (other tasks/policies do not change it;
    trials, their outcome counts and stored tallies hash alike: the hash names exactly the
    counts the numbers come from)."""
    h = hashlib.sha256()
    by_task: dict[str, dict] = {}
    for task, policy in sorted({(c.task, c.policy) for c in cells}):
        if task not in by_task:
            tallies = trials.tallies(task)
            by_task[task] = dict(zip(tallies.policies, tallies.cells, strict=True))
        h.update(f"{task}\x1f{policy}\x1e".encode())
        h.update(by_task[task][policy].digest())
    return h.hexdigest()
