"""Per-trial results and per-(task, policy) summaries: stage means, HNS, success, interventions."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ._stats import BCA, CONFIDENCE, N_RESAMPLES, WILSON, bootstrap_mean_ci, wilson_interval
from ._trials import TaskScores, TrialSet


@dataclass(frozen=True)
class Rate:
    """k successes of n with a Wilson interval."""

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

    ``hns_values`` keeps the raw per-trial points so a reader can see what the mean hides.
    ``interventions`` counts trials with at least one intervention; ``intervention_stages``
    counts intervened stages.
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
            "success": {name: r.to_dict() for name, r in self.success.items()},
            "interventions": self.interventions, "intervention_rate": _num(self.intervention_rate),
            "intervention_stages": self.intervention_stages,
            **self.extra,
        }


def trial_results(trials: TrialSet) -> pd.DataFrame:
    """One row per trial: task, policy, trial, s1…sK (effective), hns, one bool per criterion.

    Columns ``s{i}`` hold effective scores; criterion columns are named ``success:{name}``;
    ``interventions`` counts intervened stages of the trial.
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
        frames.append(df)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def summarize(
    trials: TrialSet, *, tasks: Sequence[str] | None = None, policies: Sequence[str] | None = None,
    intervals: bool = True, bootstrap: bool = True, confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES, seed: int = 0,
) -> list[CellSummary]:
    """Summaries per (task, policy) for the chosen tasks and policies, in benchmark order.

    Stage means and HNS are means over trials of effective scores; HNS intervals are BCa
    bootstrap (seeded), success intervals Wilson. ``intervals=False`` leaves intervals NaN;
    ``bootstrap=False`` skips only the HNS intervals.
    """
    cells: list[CellSummary] = []
    hns_samples: list[np.ndarray] = []
    for slug in tasks if tasks is not None else trials.tasks:
        if slug not in trials.blocks:
            trials.benchmark.task(slug)
            continue
        block = trials.blocks[slug]
        for cell, values in _summarize_block(block, policies, intervals, confidence):
            cells.append(cell)
            hns_samples.append(values)
    if intervals and bootstrap and cells:
        low, high = bootstrap_mean_ci(hns_samples, confidence=confidence, n_resamples=n_resamples,
                                      seed=seed)
        cells = [_with_hns_ci(c, lo, hi) for c, lo, hi in zip(cells, low, high, strict=True)]
    return cells


def interval_methods(*, n_resamples: int = N_RESAMPLES, seed: int = 0,
                     confidence: float = CONFIDENCE) -> dict[str, str]:
    """How the intervals of :func:`summarize` are computed, for a table's meta."""
    return {"confidence": f"{confidence:.0%}", "success": WILSON,
            "hns": BCA.format(n=n_resamples, seed=seed)}


def _summarize_block(block: TaskScores, policies, intervals: bool, confidence: float):
    """Yield (cell, per-trial HNS) for one task; all arithmetic is vectorised over policies."""
    wanted = None if policies is None else set(policies)
    if wanted is not None and not wanted.intersection(block.policies):
        return
    b = block.bounds
    starts, n = b[:-1], np.diff(b)
    eff = block.effective.astype(np.float64)
    means = np.add.reduceat(eff, starts, axis=0) / n[:, None]
    var = np.add.reduceat(eff * eff, starts, axis=0) / n[:, None] - means**2
    stds = np.sqrt(np.maximum(var, 0) * (n / np.maximum(n - 1, 1))[:, None])
    hns = block.hns
    h_mean = np.add.reduceat(hns, starts) / n
    h_var = np.add.reduceat(hns * hns, starts) / n - h_mean**2
    h_std = np.sqrt(np.maximum(h_var, 0) * n / np.maximum(n - 1, 1))
    names = block.task.criterion_names
    k_all = np.stack([np.add.reduceat(block.success(c).astype(np.int64), starts) for c in names])
    if intervals:
        lo_all, hi_all = wilson_interval(k_all, np.broadcast_to(n, k_all.shape), confidence)
    else:
        lo_all = hi_all = np.full(k_all.shape, np.nan)
    any_iv = np.add.reduceat(block.intervention.any(axis=1).astype(np.int64), starts)
    iv_stages = np.add.reduceat(block.intervention.sum(axis=1).astype(np.int64), starts)
    cols = (n.tolist(), means.tolist(), stds.tolist(), h_mean.tolist(), h_std.tolist(),
            k_all.T.tolist(), lo_all.T.tolist(), hi_all.T.tolist(), any_iv.tolist(),
            iv_stages.tolist(), starts.tolist(), b[1:].tolist())
    nan = float("nan")
    for policy, ni, m, sd, hm, hs, ks, los, his, iv, ivs, lo, hi in zip(block.policies, *cols,
                                                                         strict=True):
        if wanted is not None and policy not in wanted:
            continue
        values = hns[lo:hi]
        yield CellSummary(
            task=block.task.slug, policy=policy, n=ni, stage_means=tuple(m), stage_stds=tuple(sd),
            hns=hm, hns_std=hs, hns_ci_low=nan, hns_ci_high=nan, hns_values=values,
            success={c: Rate(k, ni, a, z) for c, k, a, z in zip(names, ks, los, his, strict=True)},
            interventions=iv, intervention_stages=ivs,
        ), values


def _with_hns_ci(cell: CellSummary, low: float, high: float) -> CellSummary:
    from dataclasses import replace

    return replace(cell, hns_ci_low=float(low), hns_ci_high=float(high))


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
    reached.columns = range(1, len(stages) + 1)
    k = reached.groupby(per_trial["policy"], sort=False).sum()
    n = per_trial.groupby("policy", sort=False).size()
    long = k.stack().rename("k").reset_index()
    long.columns = ["policy", "stage", "k"]
    long["k"] = long["k"].astype(int)
    long["n"] = long["policy"].map(n).astype(int)
    long["share"] = long["k"] / long["n"]
    long["name"] = long["stage"].map(lambda i: stages[i - 1].name)
    return long[columns]
