"""Numbers from stored trials: leaderboards and paper tables, computed by the scoring library.

Numbers are computed from each campaign's stored tally (``app.services.tallies``: a few
hundred counts per campaign, kept current by every trial write), summed per (task, policy)
into a ``scoring.TallySet``; trials are read only to export them. Results are cached per
data version, which every write bumps (see ``_base.lock_benchmark``), so a repeated request
costs a lookup and the first request after a write costs one row per campaign.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import pandas as pd
from sqlmodel import Session, select

import scoring
from app.core.errors import Forbidden, InvalidData
from app.models import Benchmark, Task, User
from app.services import campaigns
from app.services import policies as policies_service
from app.services import tasks as tasks_service
from app.services._cache import ResultCache
from app.services.benchmarks import default_benchmark
from app.services.grade_sight import GradeSight, grade_sight
from app.services.results_queries import (
    benchmark_version,
    load_tallies,
    stage_counts,
    task_stats,
    task_version,
)
from app.services.tasks import get_task_row

MEDIA_TYPES = {spec.name: spec.media_type for spec in scoring.FORMAT_SPECS}

@dataclass(frozen=True)
class Rendered:
    """A computed result, rendered once: the body and its media type."""

    body: bytes
    media_type: str


def leaderboard_body(
    session: Session, *, task: str, criterion: str | None = None, seed: int = 0,
    cache: ResultCache | None = None, viewer: User | None,
) -> dict[str, Any]:
    """One task's leaderboard: rows (policy, role, n, HNS and CI, success, ties) and meta.

    403 while ``viewer`` may not see the task's results (the blind rule, ``campaigns``).
    The dict is shared through the cache: copy before changing it.
    """
    row, version = _visible_task(session, task, viewer)
    return _board(session, row, version, criterion, seed, cache, grade_sight(session, viewer))[0]


def leaderboard(
    session: Session, *, task: str, criterion: str | None = None, seed: int = 0,
    cache: ResultCache | None = None, viewer: User | None,
) -> Rendered:
    """:func:`leaderboard_body` as JSON bytes (rendered once per data version)."""
    row, version = _visible_task(session, task, viewer)
    owed = grade_sight(session, viewer)

    def render() -> tuple[Rendered, bool]:
        body, stable = _board(session, row, version, criterion, seed, cache, owed)
        return Rendered(_json(body), MEDIA_TYPES["json"]), stable

    return _cached(cache, ("leaderboard-json", row.id, version, owed.key, criterion, seed),
                   render)


def _visible_task(session: Session, task: str, viewer: User | None) -> tuple[Task, int]:
    """A task's row and data version, 403 while its results are withheld from ``viewer``."""
    row = get_task_row(session, slug=task)
    campaigns.refuse_withheld(session, task_id=row.id, viewer=viewer)
    return row, task_version(session, row.id)


def _board(session: Session, row: Task, version: int, criterion: str | None, seed: int,
           cache: ResultCache | None, owed: GradeSight) -> tuple[dict[str, Any], bool]:
    """The leaderboard body of task ``row`` at data ``version``, and whether it is that
    version's (the data did not change while it was computed; a cached one always is)."""
    stable = True

    def compute() -> tuple[dict[str, Any], bool]:
        nonlocal stable
        trials, _, _ = load_tallies(session, benchmark_id=row.benchmark_id, task_ids=[row.id],
                                    cache=cache, owed=owed)
        if trials is None or row.slug not in trials.blocks:
            body = {"task": row.slug, "criterion": criterion, "rows": [],
                    "meta": {"tasks": [row.slug], "n_trials": 0}}
            if awaiting := len(owed.in_campaigns(task_ids={row.id})):
                body["meta"]["grading"] = scoring.GradingCounts(awaiting=awaiting).to_dict()
        else:
            table = scoring.leaderboard(trials, task=row.slug, criterion=criterion, seed=seed)
            body = {"task": row.slug, "criterion": table.meta.get("criterion"),
                    "rows": table.rows, "meta": table.meta}
        stable = task_version(session, row.id) == version
        return body, stable

    body = _cached(cache, ("leaderboard", row.id, version, owed.key, criterion, seed), compute)
    return body, stable


def _table_parts(
    session: Session, *, name: str, benchmark: str | None = None, task: str | None = None,
    tasks: Sequence[str] | None = None, policies: Sequence[str] | None = None,
    reference: str | None = None, criterion: str = "success", seed: int = 0,
    cache: ResultCache | None = None, viewer: User | None,
):
    """The cache key of a table as ``viewer`` may see it, and how to build it."""
    scoring.table_spec(name)
    anchor = task or (tasks[0] if tasks else None)
    benchmark_id = (get_task_row(session, slug=anchor).benchmark_id if anchor
                    else default_benchmark(session, name=benchmark).id)
    visible, tasks = _visible_tasks(session, benchmark_id, task, tasks, viewer)
    # a table of named tasks is a function of those tasks' data: a grade in another task
    # leaves it cached (every write bumps the versions of the tasks it touches)
    scope = [task] if task else list(tasks) if tasks else None
    version = _scope_version(session, benchmark_id, scope)
    owed = grade_sight(session, viewer)
    key = ("table", benchmark_id, version, owed.key, name, task, tuple(tasks or ()),
           tuple(policies or ()), reference, criterion, seed, visible)

    def build() -> tuple[scoring.Table, bool]:
        trials, _, _ = load_tallies(session, benchmark_id=benchmark_id, task_ids=visible,
                                         cache=cache, owed=owed)
        if trials is None:
            raise InvalidData("there are no trials yet; record or import some first",
                              code="no_trials")
        _check_policies(trials, policies)
        built = scoring.build_table(name, trials, task=task, tasks=tasks, policies=policies,
                                    reference=reference, criterion=criterion, seed=seed)
        return built, _scope_version(session, benchmark_id, scope) == version

    return key, build


def _scope_version(session: Session, benchmark_id: int, slugs: list[str] | None) -> Any:
    """The data version a table over ``slugs`` (None: every task) reflects: the benchmark's,
    or the named tasks' own versions."""
    if slugs is None:
        return benchmark_version(session, benchmark_id)
    return tuple(session.execute(select(Task.slug, Task.data_version).where(
        Task.benchmark_id == benchmark_id, Task.slug.in_(slugs)).order_by(Task.slug)).all())


def table_object(session: Session, *, cache: ResultCache | None = None, viewer: User | None,
                 **params: Any) -> scoring.Table:
    """One of the scoring library's tables over the trials ``viewer`` may see.

    Tasks whose results are withheld from ``viewer`` (the blind rule) are left out: asked
    for by name (``task``, or every one of ``tasks``) they give 403.
    """
    key, build = _table_parts(session, cache=cache, viewer=viewer, **params)
    return _cached(cache, key, build)


def table(
    session: Session, *, name: str, fmt: str = "json", options: dict[str, Any] | None = None,
    cache: ResultCache | None = None, viewer: User | None, **params: Any,
) -> Rendered:
    """:func:`table_object` rendered in one of the scoring library's formats, with its export
    options (ci, digits, truncate, highlight, caption); rendered once per data version."""
    spec = scoring.format_spec(fmt)
    key, build = _table_parts(session, name=name, cache=cache, viewer=viewer, **params)

    def render() -> tuple[Rendered, bool]:
        built = _cached(cache, key, build)
        body = scoring.export(built, spec.name, **(options or {})).encode("utf-8")
        return Rendered(body, spec.media_type), True

    return _cached(cache, (*key, spec.name, tuple(sorted((options or {}).items()))), render)


def _visible_tasks(
    session: Session, benchmark_id: int, task: str | None, tasks: Sequence[str] | None,
    viewer: User | None,
) -> tuple[tuple[int, ...] | None, list[str] | None]:
    """The task ids ``viewer`` may see (None: all) and the named tasks left to show."""
    seen = campaigns.sight(session, viewer)
    if not seen.withheld_tasks:
        return None, list(tasks) if tasks else None
    ids = dict(session.execute(select(Task.slug, Task.id).where(
        Task.benchmark_id == benchmark_id)).all())
    named = ([task] if task else []) + list(tasks or [])
    shown = [t for t in (tasks or []) if t not in ids or not seen.withholds(ids[t])]
    if named and (task and seen.withholds(ids.get(task, 0)) or (tasks and not shown)):
        raise Forbidden(campaigns.WITHHELD, code="results_withheld")
    return tuple(sorted(seen.visible_tasks(ids.values()))), shown or None


def _check_policies(trials: scoring.TallySet, policies: Sequence[str] | None) -> None:
    if not policies:
        return
    known = {p.name for p in trials.benchmark.policies}
    for block in trials.blocks.values():
        known.update(block.policies)
    unknown = [p for p in policies if p not in known]
    if unknown:
        raise InvalidData(f"unknown policy '{unknown[0]}'", code="unknown_policy",
                          details={"known": sorted(known)})


def _cached(cache: ResultCache | None, key: tuple, compute):
    """``compute()``'s value, through the cache when there is one."""
    if cache is None:
        return compute()[0]
    return cache.get_or_compute(key, compute)


def _json(body: dict) -> bytes:
    return json.dumps(body, ensure_ascii=False, allow_nan=False,
                      separators=(",", ":")).encode("utf-8")


# --- what the pages draw from the same numbers ---------------------------------------------


@dataclass(frozen=True)
class TaskRow:
    """One task with its counts (None while its results are withheld from the viewer)."""

    slug: str
    name: str
    horizon: str
    benchmark: str
    n_stages: int
    n_trials: int | None
    n_policies: int | None


def task_rows(session: Session, *, viewer: User | None) -> list[TaskRow]:
    """Every task with how many trials and policies it has, in creation order."""
    seen = campaigns.sight(session, viewer)
    owed = grade_sight(session, viewer)
    tasks = session.exec(select(Task, Benchmark).join(Benchmark, Benchmark.id == Task.benchmark_id)
                         .where(Task.deleted_at.is_(None), Benchmark.deleted_at.is_(None))
                         .order_by(Benchmark.id, Task.id)).all()
    stats = task_stats(session, owed)
    stages = stage_counts(session)
    out = []
    for t, b in tasks:
        n, p = (None, None) if seen.withholds(t.id) else stats.get(t.id, (0, 0))
        out.append(TaskRow(slug=t.slug, name=t.name, horizon=t.horizon, benchmark=b.name,
                           n_stages=stages.get(t.id, 0), n_trials=n, n_policies=p))
    return out


def stage_funnel(session: Session, *, task: str, cache: ResultCache | None,
                 viewer: User | None) -> pd.DataFrame:
    """``scoring.stage_funnel`` of a task's stored trials (403 while withheld from ``viewer``);
    cached per data version of the task (a grade in another task leaves it cached)."""
    row = get_task_row(session, slug=task)
    campaigns.refuse_withheld(session, task_id=row.id, viewer=viewer)
    version = task_version(session, row.id)
    owed = grade_sight(session, viewer)

    def compute() -> tuple[pd.DataFrame, bool]:
        loaded, _, _ = load_tallies(session, benchmark_id=row.benchmark_id,
                                    task_ids=[row.id], cache=cache, owed=owed)
        stable = task_version(session, row.id) == version
        if loaded is None:
            return pd.DataFrame(columns=["policy", "stage", "name", "share", "k", "n"]), stable
        return scoring.stage_funnel(loaded, task), stable

    return _cached(cache, ("funnel", row.id, version, owed.key, task), compute)


def task_data_version(session: Session, *, task: str) -> tuple[int, int]:
    """(task id, the task's own data version): it moves with every write to the task's trials,
    campaigns or rubric and with every benchmark-wide change, and not with another task's
    trials, so a cached view of one task outlives a grade on another."""
    row = get_task_row(session, slug=task)
    return row.id, task_version(session, row.id)


def data_version(session: Session, *, task: str) -> tuple[int, int]:
    """(benchmark id, data version) of a task: part of every cache key for its numbers."""
    row = get_task_row(session, slug=task)
    return row.benchmark_id, benchmark_version(session, row.benchmark_id)


def matrix_rows(rows: list[dict[str, Any]], *, criterion: str,
                order: list[str]) -> dict[str, Any]:
    """Success-matrix cells laid out policies × tasks, in benchmark order."""
    task_order: list[str] = []
    by: dict[str, dict[str, dict]] = {}
    for r in rows:
        if r["task"] not in task_order:
            task_order.append(r["task"])
        by.setdefault(r["policy"], {})[r["task"]] = {
            **r["success"][criterion], "best": r.get("best"),
            "not_shown_worse": r.get("not_shown_worse"), "p_adj": r.get("p_adj")}
    policies = [p for p in order if p in by] + sorted(set(by) - set(order))
    return {"tasks": task_order, "rows": [{"policy": p, "cells": by[p]} for p in policies]}


def withheld_task_names(session: Session, *, viewer: User | None,
                        benchmark: str | None) -> list[str]:
    """Names of the benchmark's tasks whose numbers ``viewer`` may not see yet (a blind
    campaign of theirs is open): the tables leave them out and say so."""
    seen = campaigns.sight(session, viewer)
    stmt = (select(Task.id, Task.name).join(Benchmark, Benchmark.id == Task.benchmark_id)
            .where(Task.deleted_at.is_(None), Benchmark.deleted_at.is_(None)))
    if benchmark:
        stmt = stmt.where(Benchmark.name == benchmark)
    return [name for tid, name in session.exec(stmt.order_by(Task.id)).all()
            if seen.withholds(tid)]


def table_choices(session: Session, *, benchmark: str | None) -> dict[str, Any]:
    """What the table pages offer to choose from: tasks, policies, criteria, references."""
    benches = session.exec(select(Benchmark).where(Benchmark.deleted_at.is_(None))
                           .order_by(Benchmark.id)).all()
    bench = next((b for b in benches if b.name == benchmark), benches[0] if benches else None)
    if bench is None:
        return {"benchmark": None, "benchmarks": [], "tasks": [], "policies": [],
                "task_names": {}, "policy_names": [], "criteria": [], "references": [],
                "long_tasks": []}
    task_list, _ = tasks_service.list_tasks(session, benchmark=bench.name, limit=1000)
    policy_list, _ = policies_service.list_policies(session, benchmark=bench.name, limit=1000)
    tasks_out = [{"slug": t.slug, "name": t.name, "horizon": t.horizon,
                  "criteria": [c.name for c in t.criteria], "stages": [s.name for s in t.stages]}
                 for t in task_list]
    criteria: list[str] = []
    for t in tasks_out:
        criteria += [c for c in t["criteria"] if c not in criteria]
    ablated = [p.ablation_of for p in policy_list if p.ablation_of]
    return {
        "benchmark": bench.name, "benchmarks": [b.name for b in benches], "tasks": tasks_out,
        "task_names": {t["slug"]: t["name"] for t in tasks_out},
        "policies": [{"name": p.name, "role": p.role, "ablation_of": p.ablation_of}
                     for p in policy_list],
        "policy_names": [p.name for p in policy_list], "criteria": criteria,
        "references": [p.name for p in policy_list if p.name in ablated],
        "long_tasks": [t for t in tasks_out if t["horizon"] == "long"],
    }
