"""Per-trial results and per-(task, policy) summaries: stage means, HNS, success, interventions."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ._histogram import Histogram
from ._rubric import MAX_SCORE, Task
from ._stats import BETTING, CLOPPER_PEARSON, CONFIDENCE, clopper_pearson_interval, mean_interval
from ._tally import LEVELS, CellTally, TaskTallies
from ._trials import TrialSet

MAX_POINTS = 1000  # per-trial HNS points a cell's JSON lists; above it, the histogram only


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

    ``hns_histogram`` holds the per-trial HNS as distinct values with counts and
    ``hns_values`` the points themselves (ascending), so a reader can see what the mean hides;
    JSON lists the points for cells of at most ``MAX_POINTS`` trials. Standard deviations of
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
    success: dict[str, Rate]
    interventions: int
    intervention_stages: int
    hns_histogram: Histogram = field(default=(np.array([]), np.array([])))
    extra: dict = field(default_factory=dict)

    @property
    def hns_values(self) -> np.ndarray:
        """Per-trial HNS, ascending (expanded from the histogram)."""
        v, c = self.hns_histogram
        return np.repeat(v, np.rint(c).astype(np.int64))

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
            "hns_values": ([float(x) for x in self.hns_values] if self.n <= MAX_POINTS else None),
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
    trials, *, tasks: Sequence[str] | None = None, policies: Sequence[str] | None = None,
    intervals: bool = True, bootstrap: bool = True, confidence: float = CONFIDENCE,
    n_resamples: int | None = None, seed: int = 0,
) -> list[CellSummary]:
    """Summaries per (task, policy) for the chosen tasks and policies, in benchmark order.

    ``trials`` is a TrialSet or a TallySet. Every number comes from each cell's tally
    (:mod:`scoring._tally`: stage score counts, the HNS histogram, success and intervention
    counts), so trials, their outcome counts and stored tallies give identical numbers. HNS
    intervals are betting intervals computed from each cell's HNS histogram, success intervals
    Clopper–Pearson. ``intervals=False`` leaves intervals NaN; ``bootstrap=False`` skips only
    the HNS intervals (the name is kept for callers; ``n_resamples`` and ``seed`` are accepted
    and unused: the betting interval is exact).
    """
    blocks = []
    for slug in tasks if tasks is not None else trials.tasks:
        if slug not in trials.blocks:
            trials.benchmark.task(slug)
            continue
        blocks.append(trials.tallies(slug))
    return _summaries(blocks, policies, intervals, intervals and bootstrap, confidence)


def interval_methods(*, confidence: float = CONFIDENCE, **_unused) -> dict[str, str]:
    """How the intervals of :func:`summarize` are computed, for a table's meta."""
    return {"confidence": f"{confidence:.0%}", "success": CLOPPER_PEARSON, "hns": BETTING}


def summarize_tallies(tallies: TaskTallies, *, policies: Sequence[str] | None = None,
                      intervals: bool = True, confidence: float = CONFIDENCE) -> list[CellSummary]:
    """One cell per policy of one task from its tallies (HNS intervals left NaN; see
    :func:`_task_numbers` for the formulas)."""
    return _summaries([tallies], policies, intervals, False, confidence)


@dataclass(frozen=True)
class _TaskNumbers:
    """The numbers of one task's chosen cells, as arrays with a row per cell."""

    task: Task
    chosen: list[tuple[str, CellTally]]
    means: np.ndarray  # (cells, stages)
    stds: np.ndarray  # (cells, stages)
    hns: np.ndarray  # (cells,)
    hns_std: np.ndarray  # (cells,)
    k: np.ndarray  # (criteria, cells)


def _task_numbers(task: Task, chosen: list[tuple[str, CellTally]]) -> _TaskNumbers:
    """Stage means, SDs, mean HNS with its SD and success counts of one task's cells.

    Stage mean = Σ_v v·c_sv / n and SD = √(Σ_v c_sv (v − mean)² / (n − 1)) from the stage's
    score counts; mean HNS = Σ_s w_s·Σ_v v·c_sv / (3·Σ_s w_s·n), the same integer sums (HNS is
    linear in the scores, so this is the mean of the per-trial HNS with one rounding), and its
    SD √(Σ_j c_j (h_j − mean)² / (n − 1)) over the HNS histogram. SDs of one trial are NaN.
    """
    n = np.array([t.n for _, t in chosen], dtype=np.float64)
    levels = np.arange(LEVELS, dtype=np.float64)
    counts = np.stack([t.stage_counts for _, t in chosen]).astype(np.float64)  # (cells, stages, 4)
    sums = counts @ levels  # (cells, stages): whole numbers, exact in float64
    means = sums / n[:, None]
    weights = np.asarray(task.weights, dtype=np.float64)
    hns = (sums @ weights) / (MAX_SCORE * weights.sum() * n)
    sizes = [len(t.hns_values) for _, t in chosen]
    row = np.repeat(np.arange(len(chosen)), sizes)
    values = np.concatenate([t.hns_values for _, t in chosen])
    trials = np.concatenate([t.hns_counts for _, t in chosen]).astype(np.float64)
    squares = np.bincount(row, weights=trials * (values - hns[row]) ** 2, minlength=len(chosen))
    with np.errstate(invalid="ignore", divide="ignore"):
        stds = np.sqrt((counts * (levels - means[..., None]) ** 2).sum(axis=2) / (n[:, None] - 1))
        hns_std = np.sqrt(squares / (n - 1))
    stds[n < 2] = np.nan
    hns_std[n < 2] = np.nan
    k = (np.stack([t.success for _, t in chosen]).T if task.criteria
         else np.zeros((0, len(chosen)), np.int64))
    return _TaskNumbers(task, chosen, means, stds, hns, hns_std, k)


def _summaries(blocks: list[TaskTallies], policies: Sequence[str] | None, rate_intervals: bool,
               hns_intervals: bool, confidence: float) -> list[CellSummary]:
    """The cells of several tasks; each kind of interval is computed in one call for all."""
    wanted = None if policies is None else set(policies)
    tasks = []
    for tt in blocks:
        chosen = [(p, t) for p, t in zip(tt.policies, tt.cells, strict=True)
                  if wanted is None or p in wanted]
        if chosen:
            tasks.append(_task_numbers(tt.task, chosen))
    if not tasks:
        return []
    k = np.concatenate([nums.k.ravel() for nums in tasks])
    n = np.concatenate([np.tile([t.n for _, t in nums.chosen], len(nums.k)) for nums in tasks])
    if rate_intervals and len(k):
        rate_low, rate_high = clopper_pearson_interval(k, n, confidence)
    else:
        rate_low = rate_high = np.full(len(k), np.nan)
    hists = [(t.hns_values, t.hns_counts.astype(np.float64)) for nums in tasks for _, t in nums.chosen]
    if hns_intervals:
        hns_low, hns_high = mean_interval(hists, confidence)
    else:
        hns_low = hns_high = np.full(len(hists), np.nan)
    out: list[CellSummary] = []
    rates = _rates(k, n, rate_low, rate_high)
    for nums in tasks:
        names, size = nums.task.criterion_names, len(nums.chosen)
        task_rates, rates = rates[: len(names) * size], rates[len(names) * size:]
        means, stds = nums.means.tolist(), nums.stds.tolist()
        hns, hns_std = nums.hns.tolist(), nums.hns_std.tolist()
        for i, (policy, t) in enumerate(nums.chosen):
            j = len(out)
            out.append(CellSummary(
                task=nums.task.slug, policy=policy, n=t.n, stage_means=tuple(means[i]),
                stage_stds=tuple(stds[i]), hns=hns[i], hns_std=hns_std[i],
                hns_ci_low=float(hns_low[j]), hns_ci_high=float(hns_high[j]),
                success={c: task_rates[m * size + i] for m, c in enumerate(names)},
                interventions=t.interventions, intervention_stages=t.intervention_stages,
                hns_histogram=hists[j]))
    return out


def _rates(k: np.ndarray, n: np.ndarray, low: np.ndarray, high: np.ndarray) -> list[Rate]:
    return [Rate(*row) for row in zip(k.tolist(), n.tolist(), low.tolist(), high.tolist(),
                                      strict=True)]


def _num(x: float) -> float | None:
    """JSON has no NaN: missing numbers become null."""
    x = float(x)
    return None if np.isnan(x) else x


def stage_funnel(trials, task: str) -> pd.DataFrame:
    """Share of each policy's trials of ``task`` that reached each stage.

    A trial reached stage i when its effective score there is ≥ 1; ``share = k / n`` with k
    such trials of the policy's n, read from the stage's score counts (``trials`` is a
    TrialSet or a TallySet). Columns: ``policy``, ``stage`` (1-based), ``name``, ``share``,
    ``k``, ``n`` (whole numbers); empty when the task has no trials.
    """
    columns = ["policy", "stage", "name", "share", "k", "n"]
    if task not in trials.blocks:
        return pd.DataFrame(columns=columns)
    tt = trials.tallies(task)
    stages = tt.task.stages
    rows = []
    for policy, t in zip(tt.policies, tt.cells, strict=True):
        reached = t.stage_counts[:, 1:].sum(axis=1)
        for i, s in enumerate(stages):
            rows.append({"policy": policy, "stage": i + 1, "name": s.name,
                         "share": int(reached[i]) / t.n, "k": int(reached[i]), "n": t.n})
    return pd.DataFrame(rows, columns=columns)
