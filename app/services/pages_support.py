"""What the browser pages need beyond the API's services: overviews, progress, blind codes,
per-trial outcomes, the stage funnel and the power planner. Every number comes from ``scoring``.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import string
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import pandas as pd
from sqlalchemy import func
from sqlmodel import Session, select

import scoring
from app.models import (
    Benchmark,
    Campaign,
    Checkpoint,
    Policy,
    Role,
    Stage,
    Task,
    TaskPublic,
    Trial,
    TrialPublic,
    User,
)
from app.services import results, trials
from app.services._cache import ResultCache
from app.services._rubric import scoring_benchmark
from app.services.campaigns import get_campaign, sees_policy
from app.services.policies import list_policies
from app.services.tasks import get_task, get_task_row, list_tasks

LETTERS = string.ascii_uppercase


@dataclass(frozen=True)
class CampaignRow:
    """One campaign as the pages list it (the policy hidden behind a code when blind)."""

    id: int
    title: str
    task: str
    task_name: str
    policy_label: str
    policy_hidden: bool
    blind: bool
    code: str | None
    status: str
    n_trials: int
    planned_trials: int
    version: int
    created_at: datetime

    @property
    def remaining(self) -> int:
        """Trials still to run (never negative)."""
        return max(self.planned_trials - self.n_trials, 0)

    @property
    def progress(self) -> float:
        """Share of the planned trials done, 0–1 (1 when nothing was planned)."""
        return min(self.n_trials / self.planned_trials, 1.0) if self.planned_trials else 1.0


@dataclass(frozen=True)
class TaskRow:
    """One task on the home page."""

    slug: str
    name: str
    horizon: str
    benchmark: str
    n_stages: int
    n_trials: int
    n_policies: int


@dataclass(frozen=True)
class TrialOutcome:
    """A stored trial and what the scoring library makes of it."""

    trial: TrialPublic
    effective: list[int]
    hns: float
    criteria: dict[str, bool]


@dataclass(frozen=True)
class GradingContext:
    """Everything the grading form shows: the campaign, its rubric and the recent trials."""

    campaign: CampaignRow
    task: TaskPublic
    next_index: int
    recent: list[TrialOutcome] = field(default_factory=list)

    def rubric_json(self) -> str:
        """The rubric the in-page preview computes with (weights, criteria, penalties)."""
        return json.dumps({
            "max_score": scoring.MAX_SCORE,
            "weights": [s.weight for s in self.task.stages],
            "criteria": [{"name": c.name, "min_scores": c.min_scores,
                          "no_intervention": c.no_intervention} for c in self.task.criteria],
            "penalties": [{"stage": p.stage, "deduct": p.deduct} for p in self.task.penalties],
        }).replace("<", "\\u003c")


# --- blind codes ---------------------------------------------------------------------------


def blind_codes(session: Session, *, task_id: int, secret: str) -> dict[int, str]:
    """The grader-facing code ("Policy K") of every blind campaign of a task.

    A keyed hash of the campaign id picks the letter, so codes say nothing about the policy or
    the order campaigns were made in; a clash takes the next free letter, earlier campaigns
    first, so a campaign's code never changes.
    """
    ids = session.exec(select(Campaign.id).where(
        Campaign.task_id == task_id, Campaign.blind.is_(True)).order_by(Campaign.id)).all()
    taken: dict[str, int] = {}
    out: dict[int, str] = {}
    for cid in ids:
        digest = hmac.new(secret.encode(), f"blind:{task_id}:{cid}".encode(), hashlib.sha256)
        start = int.from_bytes(digest.digest()[:4], "big")
        for step in range(10 * len(LETTERS)):
            letter = LETTERS[(start + step) % len(LETTERS)]
            code = letter if step < len(LETTERS) else f"{letter}{step // len(LETTERS) + 1}"
            if code not in taken:
                taken[code] = cid
                out[cid] = code
                break
    return out


# --- campaigns -----------------------------------------------------------------------------


def campaign_rows(
    session: Session, *, viewer: User | None, secret: str, status: str | None = None,
    task: str | None = None, campaign_ids: list[int] | None = None, limit: int = 500,
) -> list[CampaignRow]:
    """Campaigns with their progress, newest first; blind ones hide the policy from graders."""
    stmt = (select(Campaign, Task, Policy)
            .join(Task, Task.id == Campaign.task_id).join(Policy, Policy.id == Campaign.policy_id)
            .where(Campaign.deleted_at.is_(None), Task.deleted_at.is_(None)))
    if status:
        stmt = stmt.where(Campaign.status == status)
    if task:
        stmt = stmt.where(Task.slug == task)
    if campaign_ids is not None:
        stmt = stmt.where(Campaign.id.in_(campaign_ids))
    rows = session.exec(stmt.order_by(Campaign.id.desc()).limit(limit)).all()
    counts = _trial_counts(session, [c.id for c, _, _ in rows])
    codes: dict[int, dict[int, str]] = {}
    out = []
    for camp, task_row, policy in rows:
        code = None
        if camp.blind:
            if task_row.id not in codes:
                codes[task_row.id] = blind_codes(session, task_id=task_row.id, secret=secret)
            code = codes[task_row.id].get(camp.id)
        visible = sees_policy(viewer, camp)
        label = policy.name if visible else f"Policy {code}"
        title = camp.name if visible else f"Blind campaign: Policy {code} on {task_row.name}"
        out.append(CampaignRow(
            id=camp.id, title=title, task=task_row.slug, task_name=task_row.name,
            policy_label=label, policy_hidden=not visible, blind=camp.blind, code=code,
            status=camp.status, n_trials=counts.get(camp.id, 0),
            planned_trials=camp.planned_trials, version=camp.version, created_at=camp.created_at,
        ))
    return out


def campaign_row(session: Session, *, campaign_id: int, viewer: User | None,
                 secret: str) -> CampaignRow:
    """One campaign as :func:`campaign_rows` shows it (404 when missing)."""
    get_campaign(session, campaign_id=campaign_id)
    return campaign_rows(session, viewer=viewer, secret=secret, campaign_ids=[campaign_id])[0]


def _trial_counts(session: Session, campaign_ids: list[int]) -> dict[int, int]:
    if not campaign_ids:
        return {}
    rows = session.exec(select(Trial.campaign_id, func.count(Trial.id))
                        .where(Trial.campaign_id.in_(campaign_ids), Trial.deleted_at.is_(None))
                        .group_by(Trial.campaign_id)).all()
    return {cid: int(n) for cid, n in rows}


def results_hidden(session: Session, *, task: str, viewer: User | None) -> bool:
    """Whether a grader must not see a task's results now: a blind campaign of it is open.

    A leaderboard that moves as a grader scores "Policy K" would tell them who K is.
    """
    if viewer is None or Role(viewer.role) != Role.grader:
        return False
    return session.exec(select(Campaign.id).join(Task, Task.id == Campaign.task_id).where(
        Task.slug == task, Campaign.blind.is_(True), Campaign.status == "open",
        Campaign.deleted_at.is_(None)).limit(1)).first() is not None


def next_campaign(session: Session, *, task: str, viewer: User | None,
                  secret: str) -> CampaignRow | None:
    """The open campaign of a task furthest from its plan (a station's queue), if any."""
    rows = [r for r in campaign_rows(session, viewer=viewer, secret=secret, status="open",
                                     task=task) if r.remaining > 0]
    if not rows:
        return None
    return min(rows, key=lambda r: (r.progress, r.id))


# --- home ----------------------------------------------------------------------------------


def task_rows(session: Session) -> list[TaskRow]:
    """Every task with how many trials and policies it has, in creation order."""
    tasks = session.exec(select(Task, Benchmark).join(Benchmark, Benchmark.id == Task.benchmark_id)
                         .where(Task.deleted_at.is_(None), Benchmark.deleted_at.is_(None))
                         .order_by(Benchmark.id, Task.id)).all()
    stats = _task_stats(session)
    stages = _stage_counts(session)
    return [TaskRow(slug=t.slug, name=t.name, horizon=t.horizon, benchmark=b.name,
                    n_stages=stages.get(t.id, 0), n_trials=stats.get(t.id, (0, 0))[0],
                    n_policies=stats.get(t.id, (0, 0))[1]) for t, b in tasks]


def _task_stats(session: Session) -> dict[int, tuple[int, int]]:
    rows = session.exec(
        select(Campaign.task_id, func.count(Trial.id),
               func.count(func.distinct(Campaign.policy_id)))
        .join(Trial, Trial.campaign_id == Campaign.id)
        .join(Policy, Policy.id == Campaign.policy_id)
        .where(Trial.deleted_at.is_(None), Campaign.deleted_at.is_(None),
               Policy.deleted_at.is_(None))
        .group_by(Campaign.task_id)).all()
    return {tid: (int(n), int(p)) for tid, n, p in rows}


def _stage_counts(session: Session) -> dict[int, int]:
    rows = session.exec(select(Stage.task_id, func.count(Stage.id))
                        .where(Stage.deleted_at.is_(None)).group_by(Stage.task_id)).all()
    return {tid: int(n) for tid, n in rows}


# --- grading -------------------------------------------------------------------------------


def grading_context(session: Session, *, campaign_id: int, viewer: User | None, secret: str,
                    recent: int = 5) -> GradingContext:
    """The grading form of a campaign: its rubric, the next trial number, the last trials."""
    row = campaign_row(session, campaign_id=campaign_id, viewer=viewer, secret=secret)
    task = get_task(session, slug=row.task)
    top = session.exec(select(func.max(Trial.index))
                       .where(Trial.campaign_id == campaign_id)).one()
    last, _ = trials.list_trials(session, viewer=viewer, campaign_id=campaign_id,
                                 offset=max(row.n_trials - recent, 0), limit=recent)
    outcomes = trial_outcomes(session, task_slug=row.task, items=list(reversed(last)))
    return GradingContext(campaign=row, task=task, next_index=int(top or 0) + 1, recent=outcomes)


def trial_outcomes(session: Session, *, task_slug: str, items: list[TrialPublic],
                   cache: ResultCache | None = None) -> list[TrialOutcome]:
    """Effective scores, HNS and criteria of stored trials, computed by the scoring library."""
    if not items:
        return []
    row = get_task_row(session, slug=task_slug)
    bench, _ = scoring_benchmark(session, benchmark_id=row.benchmark_id, cache=cache)
    task = bench.task(task_slug)
    out = []
    for t in items:
        raw = [s.score for s in t.scores]
        interventions = [s.intervention for s in t.scores]
        effective = task.effective_scores(raw, interventions)
        out.append(TrialOutcome(
            trial=t, effective=effective, hns=task.hns(effective),
            criteria={c.name: c.passes(effective, interventions) for c in task.criteria},
        ))
    return out


# --- task page -----------------------------------------------------------------------------


def data_version(session: Session, *, task: str) -> tuple[int, int]:
    """(benchmark id, data version) of a task: part of every cache key for its numbers."""
    row = get_task_row(session, slug=task)
    version = session.exec(select(Benchmark.data_version)
                           .where(Benchmark.id == row.benchmark_id)).one()
    return row.benchmark_id, int(version)


def leaderboard_data(session: Session, *, task: str, criterion: str | None,
                     cache: ResultCache | None) -> dict[str, Any]:
    """The API's leaderboard of a task (the same service, the same bytes), as a dict."""
    return json.loads(results.leaderboard(session, task=task, criterion=criterion,
                                          cache=cache).body)


def stage_funnel(session: Session, *, task: str, cache: ResultCache | None) -> pd.DataFrame:
    """Share of each policy's trials that reached each stage (effective score ≥ 1).

    Columns: ``policy``, ``stage`` (1-based), ``name``, ``share``, ``k``, ``n``. Computed from
    ``scoring.trial_results``; cached per benchmark data version like every result.
    """
    row = get_task_row(session, slug=task)
    version = session.exec(select(Benchmark.data_version)
                           .where(Benchmark.id == row.benchmark_id)).one()
    key = ("pages:funnel", row.benchmark_id, version, task)
    hit = cache.get(key) if cache is not None else None
    if hit is not None:
        return hit
    loaded, v, stable = results.load_trials(session, benchmark_id=row.benchmark_id,
                                            task_ids=[row.id], cache=cache)
    frame = _funnel_frame(loaded, task)
    if cache is not None and stable and v == version:
        cache.put(key, frame)
    return frame


def _funnel_frame(loaded: scoring.TrialSet, task: str) -> pd.DataFrame:
    columns = ["policy", "stage", "name", "share", "k", "n"]
    if task not in loaded.blocks:
        return pd.DataFrame(columns=columns)
    per_trial = scoring.trial_results(loaded)
    per_trial = per_trial[per_trial["task"] == task]
    stages = loaded.benchmark.task(task).stages
    reached = per_trial[[f"s{i + 1}" for i in range(len(stages))]].ge(1)
    reached = reached.mul(per_trial["count"], axis=0)  # rows may stand for several trials
    reached.columns = range(1, len(stages) + 1)
    k = reached.groupby(per_trial["policy"], sort=False).sum()
    n = per_trial.groupby("policy", sort=False)["count"].sum()
    long = k.stack().rename("k").reset_index()
    long.columns = ["policy", "stage", "k"]
    long["n"] = long["policy"].map(n).astype(int)
    long["share"] = long["k"] / long["n"]
    long["name"] = long["stage"].map(lambda i: stages[i - 1].name)
    return long[columns]


# --- planning ------------------------------------------------------------------------------


@dataclass(frozen=True)
class PowerPlan:
    """The planner's answer: power at n trials per arm, and the n that 80% power needs."""

    p_a: float
    p_b: float
    n: int
    alpha: float
    power: float
    method: str
    target: float
    n_needed: int | None
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {k: getattr(self, k) for k in (
            "p_a", "p_b", "n", "alpha", "power", "method", "target", "n_needed", "note")}


def power_plan(*, p_a: float, p_b: float, n: int, alpha: float = 0.05,
               target: float = 0.8) -> PowerPlan:
    """Power of the exact test at ``n`` trials per arm and the n reaching ``target`` power."""
    res = scoring.power_exact(p_a, p_b, n, alpha)
    needed, note = None, ""
    if p_a == p_b:
        note = "equal rates: no number of trials tells them apart"
    else:
        try:
            needed = scoring.sample_size(p_a, p_b, target, alpha).n
        except ValueError as exc:
            note = str(exc)
    return PowerPlan(p_a=p_a, p_b=p_b, n=n, alpha=alpha, power=res.power, method=res.method,
                     target=target, n_needed=needed, note=note)


# --- choices for forms ---------------------------------------------------------------------


def policy_choices(session: Session) -> list[dict[str, Any]]:
    """Policies with their benchmark, role and checkpoints, for forms."""
    rows = session.exec(select(Policy, Benchmark)
                        .join(Benchmark, Benchmark.id == Policy.benchmark_id)
                        .where(Policy.deleted_at.is_(None), Benchmark.deleted_at.is_(None))
                        .order_by(Benchmark.id, Policy.id)).all()
    ckpts: dict[int, list[Checkpoint]] = {}
    for c in session.exec(select(Checkpoint).where(Checkpoint.deleted_at.is_(None))
                          .order_by(Checkpoint.id)).all():
        ckpts.setdefault(c.policy_id, []).append(c)
    return [{"id": p.id, "name": p.name, "role": p.role, "benchmark": b.name,
             "benchmark_title": b.title,
             "checkpoints": [{"id": c.id, "name": c.name} for c in ckpts.get(p.id, [])]}
            for p, b in rows]


def table_choices(session: Session, *, benchmark: str | None) -> dict[str, Any]:
    """What the table pages offer to choose from: tasks, policies, criteria, references."""
    benches = session.exec(select(Benchmark).where(Benchmark.deleted_at.is_(None))
                           .order_by(Benchmark.id)).all()
    bench = next((b for b in benches if b.name == benchmark), benches[0] if benches else None)
    if bench is None:
        return {"benchmark": None, "benchmarks": [], "tasks": [], "policies": [],
                "task_names": {}, "policy_names": [], "criteria": [], "references": [],
                "long_tasks": []}
    task_list, _ = list_tasks(session, benchmark=bench.name, limit=1000)
    policy_list, _ = list_policies(session, benchmark=bench.name, limit=1000)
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


def matrix_rows(rows: list[dict[str, Any]], *, criterion: str,
                order: list[str]) -> dict[str, Any]:
    """Success-matrix cells (the API's JSON rows) laid out policies × tasks, in benchmark order."""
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
