"""An arena's ranking as people read it: Davidson abilities with intervals, who met whom, win
rates, pairs still needed, and the HNS ranking of the same policies where rubric tasks were used.

Beside it, on request (``fit="task-aware"``), RoboArena's task-aware ranking
(``scoring.task_aware_ranking``: task buckets, policy–task offsets, EM) with intervals from
the same number of seeded draws of the abilities from the fit's observed information (bucket
uncertainty and offsets included); the EM takes tenths of a second where Davidson takes
milliseconds, so it is fitted only when asked for.

Withheld below researcher until the arena is revealed (``campaigns.arena_hidden``). Every fit is
cached per arena data version (every pair written bumps it), site and task cut.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlmodel import Session, select

import scoring
from app.core.errors import Conflict, Forbidden, InvalidData
from app.models import Arena, ArenaPair, ArenaTask, ArenaTrial, User
from app.services._cache import ResultCache
from app.services._rubric import scoring_benchmark
from app.services.arenas import get_arena, hidden, pairs_of, pool

RESAMPLES = 1000
FITS = ("davidson", "task-aware")
BUCKETS = 3  # RoboArena's easy, medium and hard
PENALTY = 4.0  # λ on the policy–task offsets (scoring's simulations use the same)
WITHHELD = "this arena's ranking is withheld until a researcher reveals it"


def arena_ranking(session: Session, *, arena_id: int, viewer: User | None, cache: ResultCache | None,
                  site: str | None = None, task: str | None = None, fit: str = "davidson") -> dict[str, Any]:
    """The arena's ranking (module docstring); ``ready`` is false with a message when it cannot be fitted yet."""
    if fit not in FITS:
        raise InvalidData(f"unknown fit '{fit}': choose one of {', '.join(FITS)}")
    arena = get_arena(session, arena_id=arena_id)
    if hidden(arena, viewer):
        raise Forbidden(WITHHELD, code="results_withheld")
    key = ("arena-ranking", fit, arena.id, arena.data_version, site or "", task or "")
    found = cache.get(key) if cache is not None else None
    if found is None:
        compute = _compute if fit == "davidson" else _compute_task_aware
        found = compute(session, arena, site=site, task=task)
        if cache is not None:
            cache.put(key, found)
    return found


def ranking_export(session: Session, *, arena_id: int, viewer: User | None, cache: ResultCache | None,
                   extension: str, site: str | None = None, task: str | None = None,
                   fit: str = "davidson") -> tuple[str, str, str]:
    """The leaderboard as a file: (text, media type, file name), in a registered format."""
    try:
        spec = scoring.format_for_extension(extension)
    except scoring.UnknownNameError as exc:
        raise InvalidData(str(exc)) from None
    board = arena_ranking(session, arena_id=arena_id, viewer=viewer, cache=cache, site=site, task=task, fit=fit)
    if not board["ready"]:
        raise Conflict(board["message"], code="not_ready")
    arena = get_arena(session, arena_id=arena_id)
    cut = "".join(f", {k} {v}" for k, v in (("site", site), ("task", task)) if v)
    model = ("Bradley–Terry with ties (Davidson)" if fit == "davidson" else
             f"task-aware Bradley–Terry ({board['buckets_fitted']} task buckets, policy–task offsets, EM)")
    source = "resamples" if fit == "davidson" else "draws from the observed information"
    caption = (f"{arena.name}{cut}: {model}, {board['n_pairs']} pairs, "
               f"{round(board['confidence'] * 100)}% intervals from {board['resamples']} {source} (seed {arena.seed})")
    text = scoring.export_ranking(board["rows"], spec.name, caption=caption)
    suffix = "" if fit == "davidson" else "-task-aware"
    return text, spec.media_type, f"arena-{arena.id}-ranking{suffix}.{spec.extension}"


def _played(pairs: scoring.ArenaPairs) -> scoring.ArenaPairs:
    """The pairs over only the policies that played some."""
    played = np.unique(np.concatenate([pairs.a, pairs.b]))
    remap = np.full(len(pairs.policies), -1)
    remap[played] = np.arange(played.size)
    return scoring.ArenaPairs(tuple(pairs.policies[i] for i in played), remap[pairs.a], remap[pairs.b],
                              pairs.outcome, pairs.tasks, pairs.task)


def _compute(session: Session, arena: Arena, *, site: str | None, task: str | None) -> dict[str, Any]:
    """Fit and tabulate (no cache)."""
    arena_id, seed = arena.id, arena.seed
    pairs = pairs_of(session, arena_id, site=site, task=task)
    out: dict[str, Any] = {"arena_id": arena_id, "site": site, "task": task, "n_pairs": len(pairs),
                           "policies": list(pairs.policies), "meetings": scoring.meetings(pairs).tolist(),
                           "win_rates": _nan_to_none(scoring.win_rates(pairs)), "ready": False, "rows": [],
                           "plan": [], "hns": _hns_ranking(session, arena, site=site, task=task)}
    if len(pairs) == 0:
        out["message"] = "no pairs yet: run some A/B pairs"
        return out
    try:
        fit = scoring.fit_ranking(_played(pairs), resamples=RESAMPLES, seed=seed)
    except scoring.ArenaError as exc:
        out["message"] = str(exc)
        return out
    out.update(ready=True, model="davidson", tie=fit.tie, confidence=fit.confidence, resamples=fit.resamples,
               dropped=fit.dropped, rows=fit.rows(),
               plan=[vars(s) for s in scoring.pairs_needed(fit, confidence=fit.confidence)])
    out["hns"]["kendall_tau"] = _kendall(fit, out["hns"]["rows"])
    return out


def _compute_task_aware(session: Session, arena: Arena, *, site: str | None,
                        task: str | None) -> dict[str, Any]:
    """The task-aware fit with intervals (no cache)."""
    arena_id, seed = arena.id, arena.seed
    pairs = pairs_of(session, arena_id, site=site, task=task)
    out: dict[str, Any] = {"arena_id": arena_id, "site": site, "task": task, "n_pairs": len(pairs),
                           "model": "task-aware", "ready": False, "rows": [], "buckets": []}
    if len(pairs) == 0:
        out["message"] = "no pairs yet: run some A/B pairs"
        return out
    played = _played(pairs)
    buckets = max(1, min(BUCKETS, len(played.tasks)))
    try:
        ranked = scoring.task_aware_ranking(played, buckets=buckets, seed=seed, penalty=PENALTY,
                                            resamples=RESAMPLES)
    except scoring.ArenaError as exc:
        out["message"] = str(exc)
        return out
    out.update(ready=True, confidence=ranked.confidence, resamples=ranked.resamples, buckets_fitted=buckets,
               penalty=PENALTY, converged=ranked.fit.converged, iterations=ranked.fit.iterations,
               rows=ranked.rows(), buckets=ranked.buckets())
    return out


def _nan_to_none(matrix: np.ndarray) -> list[list[float | None]]:
    """A matrix for JSON: nan (never met) as null."""
    return [[None if np.isnan(v) else float(v) for v in row] for row in matrix]


def _hns_ranking(session: Session, arena: Arena, *, site: str | None, task: str | None) -> dict[str, Any]:
    """Mean HNS and success per criterion for each policy over the arena's rubric-task trials (the
    same site and task cut as the ranking), best HNS first.

    A trial's success follows the task's criteria from its stage scores. Arena pairs record no
    interventions, so a criterion that needs "no intervention" is not counted (``unscored``).
    """
    labels = {m.id: m.label for m in pool(session, arena.id)}
    stmt = (select(ArenaTrial.side, ArenaTrial.hns, ArenaTrial.scores, ArenaPair.policy_a_id,
                   ArenaPair.policy_b_id, ArenaTask.label)
            .join(ArenaPair, ArenaPair.id == ArenaTrial.pair_id)
            .join(ArenaTask, ArenaTask.id == ArenaPair.arena_task_id)
            .where(ArenaPair.arena_id == arena.id, ArenaTrial.hns.is_not(None)))
    if site:
        stmt = stmt.where(ArenaPair.site == site)
    if task:
        stmt = stmt.where(ArenaTask.label == task)
    rows = session.execute(stmt).all()
    rubrics = scoring_benchmark(session, benchmark_id=arena.benchmark_id)[0] if rows else None
    hns: dict[str, list[float]] = {}
    success: dict[str, dict[str, list[int]]] = {}
    unscored: set[str] = set()
    for side, value, scores, a, b, label in rows:
        policy = labels[a if side == "A" else b]
        hns.setdefault(policy, []).append(value)
        rubric = rubrics.task(label)
        for criterion in rubric.criteria:
            if criterion.no_intervention:
                unscored.add(criterion.name)
                continue
            tally = success.setdefault(policy, {}).setdefault(criterion.name, [0, 0])
            tally[0] += criterion.passes(scores, [False] * len(scores))  # no interventions: raw = effective
            tally[1] += 1
    criteria = sorted({name for by in success.values() for name in by})
    table = sorted(({"policy": p, "mean_hns": float(np.mean(v)), "trials": len(v),
                     "success": {c: {"successes": k, "trials": n}
                                 for c, (k, n) in sorted(success.get(p, {}).items())}}
                    for p, v in hns.items()), key=lambda r: -r["mean_hns"])
    return {"rows": table, "criteria": criteria, "unscored": sorted(unscored - set(criteria)),
            "kendall_tau": None}


def _kendall(fit: scoring.Ranking, hns_rows: list[dict]) -> float | None:
    """Kendall's tau-b between the fitted abilities and mean HNS, over the policies with both."""
    hns = {r["policy"]: r["mean_hns"] for r in hns_rows}
    both = [i for i, p in enumerate(fit.policies) if p in hns]
    if len(both) < 3:
        return None
    return scoring.kendall_tau([fit.ability[i] for i in both], [hns[fit.policies[i]] for i in both])
