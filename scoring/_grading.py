"""Double grading: which scores of a trial enter the tables, when two grades disagree, and how
well graders agree (Krippendorff's alpha, quadratic-weighted Cohen's kappa).

A grade is one grader's independent scoring of a trial: one ``(score, intervention)`` pair per
stage. :data:`RESOLUTION_RULE` says, once, which scores of a trial with several grades enter
every table; :func:`resolve_grades` implements it.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ._rubric import MAX_SCORE, Task

StageGrade = tuple[int, bool]
"""One stage of one grade: (raw score 0–3, whether a human intervened)."""

RESOLUTION_RULE = (
    "adjudicated scores where a researcher adjudicated; else each stage's mean grade rounded "
    "half down (1.5 → 1, 2.5 → 2: a tie between graders takes the lower score), with an "
    "intervention where any grader saw one; a trial with one grade keeps it"
)
DEFAULT_THRESHOLD = 1
"""Grades differing by more than this many points on a stage need adjudication."""
LEVELS = tuple(range(MAX_SCORE + 1))
DEFAULT_RESAMPLES = 500


# --- which scores enter the tables ---------------------------------------------------------


def round_half_down(total: int, n: int) -> int:
    """``total / n`` rounded to the nearest integer, halves down: ⌈total/n − ½⌉, exactly."""
    if n <= 0:
        raise ValueError("the mean of no grades is undefined")
    return -((n - 2 * total) // (2 * n))


def resolve_grades(grades: Sequence[Sequence[StageGrade]],
                   adjudicated: Sequence[StageGrade] | None = None) -> list[StageGrade]:
    """The scores that enter the tables (:data:`RESOLUTION_RULE`): adjudicated if given; else
    per stage ``round_half_down(Σ scores, k)`` and ``any(interventions)`` over the k grades."""
    if adjudicated is not None:
        return [(int(s), bool(i)) for s, i in adjudicated]
    if not grades:
        raise ValueError("a trial needs at least one grade")
    n_stages = {len(g) for g in grades}
    if len(n_stages) != 1:
        raise ValueError(f"grades of one trial cover different stage counts: {sorted(n_stages)}")
    return [(round_half_down(sum(int(g[j][0]) for g in grades), len(grades)),
             any(bool(g[j][1]) for g in grades)) for j in range(n_stages.pop())]


def disagreements(task: Task, grades: Sequence[Sequence[StageGrade]], *,
                  threshold: int = DEFAULT_THRESHOLD) -> list[str]:
    """Why a trial's grades need adjudication (empty: they agree): a stage where the highest
    and lowest raw score differ by more than ``threshold`` points, or a success criterion that
    one grade passes and another fails (effective scores, the task's penalty rules)."""
    if len(grades) < 2:
        return []
    out = []
    for j, stage in enumerate(task.stages):
        scores = [int(g[j][0]) for g in grades]
        if max(scores) - min(scores) > threshold:
            out.append(f"stage {j + 1} ({stage.name}): scores {'/'.join(map(str, scores))} "
                       f"differ by more than {threshold}")
    for c in task.criteria:
        verdicts = []
        for g in grades:
            raw, iv = [int(s) for s, _ in g], [bool(i) for _, i in g]
            verdicts.append(c.passes(task.effective_scores(raw, iv), iv))
        if len(set(verdicts)) > 1:
            out.append(f"criterion '{c.name}': "
                       + "/".join("pass" if v else "fail" for v in verdicts))
    return out


@dataclass(frozen=True)
class GradingCounts:
    """How many of a table's trials were double-graded (≥ 2 grades) and adjudicated."""

    double_graded: int = 0
    adjudicated: int = 0
    awaiting: int = 0
    """Trials still waiting for grades that the reader has not graded: left out of the table
    (graders are blind to each other until a trial has all its grades)."""

    def __add__(self, other: GradingCounts) -> GradingCounts:
        return GradingCounts(self.double_graded + other.double_graded,
                             self.adjudicated + other.adjudicated,
                             self.awaiting + other.awaiting)

    def to_dict(self) -> dict:
        """The table meta's ``grading`` entry (``awaiting`` only when some trials are)."""
        out = {"double_graded": self.double_graded, "adjudicated": self.adjudicated,
               "rule": RESOLUTION_RULE}
        if self.awaiting:
            out["awaiting"] = self.awaiting
            out["awaiting_note"] = AWAITING_NOTE
        return out

    def sentence(self) -> str:
        """One line for a caption or a page."""
        return grading_sentence(self.to_dict())


AWAITING_NOTE = ("not counted yet: trials still waiting for grades you have not given are "
                 "counted once they have all their grades (graders grade blind to each other)")


def grading_sentence(grading: dict) -> str:
    """"3 trials double-graded, 1 adjudicated" (and the trials left out while awaiting grades)."""
    n, a = grading["double_graded"], grading["adjudicated"]
    out = f"{n} trial{'s' * (n != 1)} double-graded, {a} adjudicated"
    if w := grading.get("awaiting"):
        out += f"; {w} trial{'s' * (w != 1)} awaiting grades not counted"
    return out


# --- agreement -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Agreement:
    """One agreement statistic with its bootstrap interval; ``value`` None says ``reason``."""

    statistic: str
    value: float | None
    ci: tuple[float, float] | None
    n_trials: int
    reason: str | None = None

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"statistic": self.statistic, "value": self.value,
                "ci": list(self.ci) if self.ci else None, "n_trials": self.n_trials,
                "reason": self.reason}


@dataclass(frozen=True)
class StageAgreement:
    """Agreement on one stage (``stage`` 0: over the whole task, every stage pooled)."""

    stage: int
    name: str
    alpha: Agreement
    kappa: Agreement | None

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"stage": self.stage, "name": self.name, "alpha": self.alpha.to_dict(),
                "kappa": self.kappa.to_dict() if self.kappa else None}


@dataclass(frozen=True)
class GradingAgreement:
    """Inter-grader agreement of a set of trials: per stage and over the task."""

    n_trials: int
    n_double_graded: int
    graders: tuple[str, ...]
    stages: tuple[StageAgreement, ...]
    overall: StageAgreement
    kappa_reason: str | None
    confidence: float
    resamples: int
    seed: int

    def to_dict(self) -> dict:
        """JSON-ready (the API's answer)."""
        return {
            "n_trials": self.n_trials, "n_double_graded": self.n_double_graded,
            "graders": list(self.graders), "overall": self.overall.to_dict(),
            "stages": [s.to_dict() for s in self.stages], "kappa_reason": self.kappa_reason,
            "method": {
                "alpha": "Krippendorff's alpha, ordinal, missing grades allowed (krippendorff)",
                "kappa": "Cohen's kappa, quadratic weights, trials both graders graded "
                         "(scikit-learn's formula); only with exactly two graders",
                "overall": "every (trial, stage) score pooled; resampled by trial",
                "interval": f"{self.confidence:.0%} percentile bootstrap over trials, "
                            f"{self.resamples} resamples, seed {self.seed}",
            },
        }


def krippendorff_alpha(ratings: np.ndarray) -> float | None:
    """Ordinal alpha = 1 − D_o/D_e of a (graders × units) array, NaN where missing (the
    ``krippendorff`` package); None where undefined (no unit with two grades, or one value)."""
    import krippendorff

    data = np.asarray(ratings, dtype=float)
    pairable = (np.isfinite(data).sum(axis=0) >= 2)
    if not pairable.any():
        return None
    values = data[:, pairable]
    if len(np.unique(values[np.isfinite(values)])) < 2:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        value = krippendorff.alpha(reliability_data=values, level_of_measurement="ordinal",
                                   value_domain=list(LEVELS))
    return float(value) if np.isfinite(value) else None


def quadratic_kappa(a: np.ndarray, b: np.ndarray) -> float | None:
    """Cohen's kappa with quadratic weights over units both graders scored:
    κ = 1 − Σ wᵢⱼ·oᵢⱼ / Σ wᵢⱼ·eᵢⱼ with wᵢⱼ = (i − j)²; None where undefined.

    scikit-learn's ``cohen_kappa_score(..., weights="quadratic")`` formula on the confusion
    matrix (the tests hold the two equal), computed here by the resamples' own vectorised
    code: scikit-learn's input checks cost 3–4 ms a call, and a page after a grade needs one
    per stage."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    both = np.isfinite(a) & np.isfinite(b)
    if both.sum() < 2:
        return None
    value = _kappas(a, b, np.ones((1, len(a))))[0]
    return float(value) if np.isfinite(value) else None


def grading_agreement(task: Task, ratings: np.ndarray, graders: Sequence[str], *, seed: int,
                      resamples: int = DEFAULT_RESAMPLES,
                      confidence: float = 0.95) -> GradingAgreement:
    """Alpha (and, for exactly two graders, kappa) per stage and pooled over the task.

    ``ratings`` has shape (graders, trials, stages) with NaN where a grader did not grade a
    trial. Intervals: percentile bootstrap over trials (a trial's stages stay together),
    resamples where the statistic is undefined dropped; None if fewer than half are defined.
    """
    data = np.asarray(ratings, dtype=float)
    if data.ndim != 3 or data.shape[0] != len(graders) or data.shape[2] != task.n_stages:
        raise ValueError(f"ratings must have shape (graders, trials, {task.n_stages})")
    graded = np.isfinite(data[:, :, 0])
    n_double = int((graded.sum(axis=0) >= 2).sum())
    two = len(graders) == 2
    kappa_reason = None if two else (
        f"kappa compares exactly two graders; these trials have {len(graders)}")
    draws = (np.random.default_rng(seed).integers(0, data.shape[1],
                                                  size=(resamples, data.shape[1]))
             if data.shape[1] else np.zeros((0, 0), dtype=np.int64))
    stages = []
    for j, stage in enumerate(task.stages):
        stages.append(_stage(j + 1, stage.name, data[:, :, j], draws, n_double, two,
                             confidence))
    pooled = data.reshape(data.shape[0], data.shape[1] * data.shape[2])
    overall = _stage(0, "all stages", pooled, draws, n_double, two, confidence,
                     per_trial=task.n_stages)
    return GradingAgreement(
        n_trials=int(graded.any(axis=0).sum()), n_double_graded=n_double,
        graders=tuple(graders), stages=tuple(stages), overall=overall,
        kappa_reason=kappa_reason, confidence=confidence, resamples=resamples, seed=seed)


def _stage(number: int, name: str, data: np.ndarray, draws: np.ndarray, n_double: int,
           two: bool, confidence: float, per_trial: int = 1) -> StageAgreement:
    """Alpha and kappa of (graders × units) data whose units come ``per_trial`` to a trial."""
    # how often each unit is in each resample: a resample's statistic is a weighted sum
    counts = np.zeros((len(draws), data.shape[1] // max(per_trial, 1)))
    if draws.size:
        np.add.at(counts, (np.arange(len(draws))[:, None], draws), 1)
    weights = np.repeat(counts, per_trial, axis=1)
    out = {"alpha": _with_interval("krippendorff_alpha", krippendorff_alpha(data),
                                   lambda: _alphas(data, weights), data, n_double, confidence)}
    out["kappa"] = (_with_interval("cohen_kappa_quadratic", quadratic_kappa(data[0], data[1]),
                                   lambda: _kappas(data[0], data[1], weights), data, n_double,
                                   confidence) if two else None)
    return StageAgreement(stage=number, name=name, **out)


def _value_counts(data: np.ndarray) -> np.ndarray:
    """(units × levels): how many graders gave each level to each unit (NaN: not graded)."""
    return (data.T[..., None] == np.asarray(LEVELS)[None, None, :]).sum(axis=1).astype(float)


def _alphas(data: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Ordinal alpha of every resample at once (NaN where undefined): the ``krippendorff``
    package's coincidences o, random coincidences e and ordinal distances d, with each unit's
    coincidences weighted by how often the resample holds it; alpha = 1 − Σ o·d / Σ e·d."""
    counts = _value_counts(data)
    m = np.maximum(counts.sum(axis=1), 2)
    unit = (counts[:, :, None] * counts[:, None, :]
            - counts[:, :, None] * np.eye(len(LEVELS))[None]) / (m - 1)[:, None, None]
    o = (weights @ unit.reshape(len(unit), -1)).reshape(len(weights), len(LEVELS), len(LEVELS))
    n_v = o.sum(axis=1)
    n = n_v.sum(axis=1)
    e = (n_v[:, :, None] * n_v[:, None, :] - n_v[:, :, None] * np.eye(len(LEVELS))[None]) \
        / (n - 1)[:, None, None]
    below = np.concatenate([np.zeros((len(n_v), 1)), np.cumsum(n_v, axis=1)], axis=1)
    lo, hi = np.minimum.outer(LEVELS, LEVELS), np.maximum.outer(LEVELS, LEVELS)
    d = (below[:, hi + 1] - below[:, lo] - (n_v[:, lo] + n_v[:, hi]) / 2) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        return 1 - (o * d).sum(axis=(1, 2)) / (e * d).sum(axis=(1, 2))


def _kappas(a: np.ndarray, b: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Quadratic kappa of every resample at once (NaN where undefined), as scikit-learn
    computes it from the resample's confusion matrix: κ = 1 − Σ w·o / Σ w·e."""
    both = np.isfinite(a) & np.isfinite(b)
    k = len(LEVELS)
    pairs = np.zeros((len(a), k * k))
    pairs[np.flatnonzero(both), (a[both] * k + b[both]).astype(int)] = 1
    o = (weights @ pairs).reshape(len(weights), k, k)
    n = o.sum(axis=(1, 2))
    e = o.sum(axis=2)[:, :, None] * o.sum(axis=1)[:, None, :] / np.where(n > 0, n, 1)[:, None, None]
    w = (np.subtract.outer(LEVELS, LEVELS) ** 2).astype(float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 1 - (w * o).sum(axis=(1, 2)) / (w * e).sum(axis=(1, 2))
    return np.where(n >= 2, out, np.nan)


def _with_interval(statistic: str, value: float | None, resample, data: np.ndarray,
                   n_double: int, confidence: float) -> Agreement:
    """The statistic with its percentile interval over the resamples where it is defined
    (``resample()``: the statistic of every resample)."""
    if value is None:
        return Agreement(statistic, None, None, n_double, _undefined(data, n_double))
    resampled = resample()
    found = resampled[np.isfinite(resampled)]
    ci = None
    if len(found) and len(found) >= len(resampled) / 2:
        tail = (1 - confidence) / 2
        ci = (float(np.quantile(found, tail)), float(np.quantile(found, 1 - tail)))
    return Agreement(statistic, value, ci, n_double,
                     None if ci else "too few resamples where the statistic is defined")


def _undefined(data: np.ndarray, n_double: int) -> str:
    """Why a statistic is undefined, in the user's words."""
    if n_double == 0:
        return "no trial has two grades yet"
    if (np.isfinite(data[:2]).all(axis=0)).sum() < 2 and n_double < 2:
        return "one double-graded trial: agreement needs at least two"
    return ("every grade gives the same score, so agreement expected by chance is already "
            "perfect and the statistic is 0/0")
