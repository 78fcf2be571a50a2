"""Per-trial results and per-(task, policy) summaries: stage means, HNS, success, interventions."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from ._histogram import Histogram
from ._stats import BETTING, CLOPPER_PEARSON, CONFIDENCE, clopper_pearson_interval, mean_interval
from ._trials import TaskScores, TrialSet


@dataclass(frozen=True)
class Rate:
    """k successes of n with a Clopper–Pearson interval."""

    k: int
    n: int
    ci_low: float = float("nan")
    ci_high: float = float("nan")

    @property
    def rate(self) -> float:
        """k / n (NaN when n is 0)."""
        return self.k / self.n if self.n else float("nan")

    def to_dict(self) -> dict:
        """JSON-ready form: k, n, rate, ci_low, ci_high."""
        return {"k": self.k, "n": self.n, "rate": self.rate, "ci_low": _num(self.ci_low),
                "ci_high": _num(self.ci_high)}


@dataclass(frozen=True)
class CellSummary:
    """Everything the tables report for one (task, policy): n trials, stage means, HNS, success.

    ``hns_values`` keeps the raw per-trial points (ascending) so a reader can see what the
    mean hides, and ``hns_histogram`` the same points as distinct values with counts. Standard deviations of
    one trial are NaN. ``interventions`` counts trials with at least one intervention;
    ``intervention_stages`` counts intervened stages.
    """

    task: str
    policy: str
    n: int
    stage_means: tuple[float, ...]
    stage_stds: tuple[float, ...]
    hns: float
    hns_std: float
    hns_ci_low: float
    hns_ci_high: float
    hns_values: np.ndarray  # per-trial HNS, read-only view
    success: dict[str, Rate]
    interventions: int
    intervention_stages: int
    hns_histogram: Histogram = field(default=(np.array([]), np.array([])))
    extra: dict = field(default_factory=dict)

    @property
    def intervention_rate(self) -> float:
        """Share of trials with at least one intervention."""
        return self.interventions / self.n if self.n else float("nan")

    def to_dict(self) -> dict:
        """JSON-ready row: policy, n, stage_means, hns (unrounded), success{criterion: …}, …"""
        return {
            "task": self.task, "policy": self.policy, "n": self.n,
            "stage_means": [_num(x) for x in self.stage_means],
            "stage_stds": [_num(x) for x in self.stage_stds],
            "hns": _num(self.hns), "hns_std": _num(self.hns_std),
            "hns_ci_low": _num(self.hns_ci_low), "hns_ci_high": _num(self.hns_ci_high),
            "hns_values": [float(x) for x in self.hns_values],
            "hns_histogram": {"values": [float(x) for x in self.hns_histogram[0]],
                              "counts": [int(x) for x in self.hns_histogram[1]]},
            "success": {name: r.to_dict() for name, r in self.success.items()},
            "interventions": self.interventions, "intervention_rate": _num(self.intervention_rate),
            "intervention_stages": self.intervention_stages,
            **self.extra,
        }


def trial_results(trials: TrialSet) -> pd.DataFrame:
    """One row per trial: task, policy, trial, s1…sK (effective), hns, one bool per criterion.

    Columns ``s{i}`` hold effective scores; criterion columns are named ``success:{name}``;
    ``interventions`` counts intervened stages of the trial; ``count`` is how many trials the
    row stands for (1 unless the data came as outcome counts: weight by it).
    """
    frames = []
    for b in trials:
        df = pd.DataFrame(b.effective, columns=[f"s{i + 1}" for i in range(b.task.n_stages)])
        df.insert(0, "trial", b.trial)
        df.insert(0, "policy", np.asarray(b.policies, dtype=object)[b.policy_codes])
        df.insert(0, "task", b.task.slug)
        df["hns"] = b.hns
        for c in b.task.criteria:
            df[f"success:{c.name}"] = b.success(c.name)
        df["interventions"] = b.intervention.sum(axis=1)
        df["count"] = b.weights.astype(np.int64)
        frames.append(df)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def summarize(
    trials: TrialSet, *, tasks: Sequence[str] | None = None, policies: Sequence[str] | None = None,
    intervals: bool = True, bootstrap: bool = True, confidence: float = CONFIDENCE,
    n_resamples: int | None = None, seed: int = 0,
) -> list[CellSummary]:
    """Summaries per (task, policy) for the chosen tasks and policies, in benchmark order.

    Stage means and HNS are means over trials of effective scores, computed from each
    task's canonical outcome counts (:attr:`TaskScores.outcomes`), so trials and their
    outcome counts give identical numbers; HNS intervals are betting intervals computed from each cell's HNS histogram,
    success intervals Clopper–Pearson. ``intervals=False`` leaves intervals NaN;
    ``bootstrap=False`` skips only the HNS intervals (the name is kept for callers;
    ``n_resamples`` and ``seed`` are accepted and unused: the betting interval is exact).
    """
    cells: list[CellSummary] = []
    for slug in tasks if tasks is not None else trials.tasks:
        if slug not in trials.blocks:
            trials.benchmark.task(slug)
            continue
        cells.extend(_summarize_block(trials.blocks[slug].outcomes, policies, intervals,
                                      confidence))
    if intervals and bootstrap and cells:
        low, high = mean_interval([c.hns_histogram for c in cells], confidence)
        cells = [replace(c, hns_ci_low=float(lo), hns_ci_high=float(hi))
                 for c, lo, hi in zip(cells, low, high, strict=True)]
    return cells


def interval_methods(*, confidence: float = CONFIDENCE, **_unused) -> dict[str, str]:
    """How the intervals of :func:`summarize` are computed, for a table's meta."""
    return {"confidence": f"{confidence:.0%}", "success": CLOPPER_PEARSON, "hns": BETTING}


def _summarize_block(block: TaskScores, policies, intervals: bool, confidence: float):
    """Yield one cell per policy of one task; arithmetic is vectorised over policies."""
    wanted = None if policies is None else set(policies)
    if wanted is not None and not wanted.intersection(block.policies):
        return
    b = block.bounds
    starts = b[:-1]
    w = block.weights
    n = np.add.reduceat(w, starts)
    means, stds = _weighted_moments(block.effective.astype(np.float64), w, starts, n)
    hns = block.hns
    h_mean, h_std = _weighted_moments(hns[:, None], w, starts, n)
    names = block.task.criterion_names
    k_all = np.stack([np.add.reduceat(block.success(c) * w, starts) for c in names]).round()
    if intervals:
        lo_all, hi_all = clopper_pearson_interval(k_all, np.broadcast_to(n, k_all.shape), confidence)
    else:
        lo_all = hi_all = np.full(k_all.shape, np.nan)
    any_iv = np.add.reduceat(block.intervention.any(axis=1) * w, starts).round()
    iv_stages = np.add.reduceat(block.intervention.sum(axis=1) * w, starts).round()
    hists = _hns_histograms(block)
    k_cols, lo_cols, hi_cols = k_all.T.tolist(), lo_all.T.tolist(), hi_all.T.tolist()
    means_l, stds_l, h_mean_l, h_std_l = means.tolist(), stds.tolist(), h_mean[:, 0].tolist(), h_std[:, 0].tolist()
    any_l, ivs_l = any_iv.tolist(), iv_stages.tolist()
    nan = float("nan")
    for i, policy in enumerate(block.policies):
        if wanted is not None and policy not in wanted:
            continue
        ni = int(round(n[i]))
        yield CellSummary(
            task=block.task.slug, policy=policy, n=ni, stage_means=tuple(means_l[i]),
            stage_stds=tuple(stds_l[i]), hns=h_mean_l[i], hns_std=h_std_l[i],
            hns_ci_low=nan, hns_ci_high=nan, hns_values=np.repeat(hists[i][0], hists[i][1].astype(np.int64)),
            success={c: Rate(int(k), ni, a, z) for c, k, a, z in
                     zip(names, k_cols[i], lo_cols[i], hi_cols[i], strict=True)},
            interventions=int(any_l[i]), intervention_stages=int(ivs_l[i]),
            hns_histogram=hists[i],
        )


def _weighted_moments(x: np.ndarray, w: np.ndarray, starts: np.ndarray, n: np.ndarray):
    """Per-run weighted means and sample SDs (n − 1; NaN for one trial) of the columns of x."""
    means = np.add.reduceat(x * w[:, None], starts, axis=0) / n[:, None]
    dev = x - np.repeat(means, np.diff(np.append(starts, len(x))), axis=0)
    ss = np.add.reduceat(dev * dev * w[:, None], starts, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        stds = np.sqrt(ss / (n[:, None] - 1))
    stds[n < 2] = np.nan
    return means, stds


def _hns_histograms(block: TaskScores) -> list[Histogram]:
    """Each policy's HNS as distinct values with counts (one sort over the whole task)."""
    keys = np.stack([block.policy_codes.astype(np.float64), block.hns])
    order = np.lexsort(keys[::-1])
    codes, values, w = block.policy_codes[order], block.hns[order], block.weights[order]
    new = np.ones(len(values), dtype=bool)
    new[1:] = (codes[1:] != codes[:-1]) | (values[1:] != values[:-1])
    starts = np.flatnonzero(new)
    counts = np.add.reduceat(w, starts) if len(starts) else np.array([])
    cut = np.searchsorted(codes[starts], np.arange(len(block.policies) + 1))
    return [(values[starts][a:z], counts[a:z]) for a, z in zip(cut[:-1], cut[1:], strict=True)]


def _num(x: float) -> float | None:
    """JSON has no NaN: missing numbers become null."""
    x = float(x)
    return None if np.isnan(x) else x


def stage_funnel(trials: TrialSet, task: str) -> pd.DataFrame:
    """Share of each policy's trials of ``task`` that reached each stage.

    A trial reached stage i when its effective score there is ≥ 1; ``share = k / n`` with k
    such trials of the policy's n. Columns: ``policy``, ``stage`` (1-based), ``name``,
    ``share``, ``k``, ``n`` (whole numbers); empty when the task has no trials.
    """
    columns = ["policy", "stage", "name", "share", "k", "n"]
    if task not in trials.blocks:
        return pd.DataFrame(columns=columns)
    per_trial = trial_results(trials)
    per_trial = per_trial[per_trial["task"] == task]
    stages = trials.benchmark.task(task).stages
    reached = per_trial[[f"s{i + 1}" for i in range(len(stages))]].ge(1)
    reached = reached.mul(per_trial["count"], axis=0)  # a row may stand for several trials
    reached.columns = range(1, len(stages) + 1)
    k = reached.groupby(per_trial["policy"], sort=False).sum()
    n = per_trial.groupby("policy", sort=False)["count"].sum()
    long = k.stack().rename("k").reset_index()
    long.columns = ["policy", "stage", "k"]
    long["k"] = long["k"].astype(int)
    long["n"] = long["policy"].map(n).astype(int)
    long["share"] = long["k"] / long["n"]
    long["name"] = long["stage"].map(lambda i: stages[i - 1].name)
    return long[columns]
