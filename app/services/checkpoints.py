"""Checkpoints as people read them: checkpoints by policy, the real-robot results of the
campaigns linked to a checkpoint (from ``scoring``), and offline reports laid out for reading.

Real-robot numbers come from ``scoring.leaderboard`` over the trials of the linked campaigns;
offline numbers come from the evaluation report the worker stored. Nothing here computes a
score of its own: it selects, pairs and labels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sqlmodel import Session, select

import scoring
from app.core.errors import InvalidData
from app.models import Campaign, CheckpointFilePublic, EvaluationCreate, JobPublic, Task, User
from app.services import campaigns, registry, results_queries
from app.services._cache import ResultCache
from app.services._rubric import scoring_benchmark
from app.services.campaigns import CampaignRow
from app.services.grade_sight import GradeSight, grade_sight
from app.services.policies import get_checkpoint

LATENCY_BUDGET_MS = 100.0  # one action chunk per 10 Hz control step


@dataclass(frozen=True)
class PolicyGroup:
    """The registered checkpoints of one policy, newest first."""

    policy: str
    checkpoints: list[CheckpointFilePublic]


@dataclass(frozen=True)
class LinkedTask:
    """One task's real-robot numbers for the campaigns linked to a checkpoint.

    ``row`` is the scoring library's leaderboard row over those campaigns' trials (n, hns,
    hns_ci_low/high, success per criterion with k, n, rate, ci_low/high), or None when there
    are no trials yet; ``hidden`` while the task's results are withheld from the viewer.
    """

    task: str
    task_name: str
    criteria: list[str]
    campaigns: list[CampaignRow]
    row: dict[str, Any] | None
    hidden: bool
    meta: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class MetricPair:
    """One offline metric next to the trivial predictor's (lower is better for all)."""

    label: str
    model: float | None
    model_std: float | None
    trivial: float | None

    @property
    def beats(self) -> bool | None:
        """Whether the model's error is below the trivial predictor's (None: not comparable)."""
        if self.model is None or self.trivial is None:
            return None
        return self.model < self.trivial


def checkpoint_groups(session: Session) -> list[PolicyGroup]:
    """Registered checkpoints grouped by policy (policies in order of their newest checkpoint)."""
    groups: dict[str, list[CheckpointFilePublic]] = {}
    for c in registry.list_checkpoint_files(session):
        groups.setdefault(c.policy, []).append(c)
    return [PolicyGroup(policy=p, checkpoints=rows) for p, rows in groups.items()]


def linked_results(session: Session, *, checkpoint_id: int, viewer: User | None, secret: str,
                   cache: ResultCache | None = None) -> list[LinkedTask]:
    """Per task, the campaigns that evaluated this checkpoint and their scored trials (a
    campaign whose policy is hidden from ``viewer`` is not linked to it)."""
    ckpt = get_checkpoint(session, checkpoint_id=checkpoint_id)
    seen = campaigns.sight(session, viewer)
    owed = grade_sight(session, viewer)
    camps = [c for c in session.exec(select(Campaign).where(
        Campaign.checkpoint_id == checkpoint_id, Campaign.deleted_at.is_(None))
        .order_by(Campaign.id)).all() if not seen.hides(c.id)]
    by_task: dict[int, list[int]] = {}
    for c in camps:
        by_task.setdefault(c.task_id, []).append(c.id)
    out = []
    for task_id, ids in by_task.items():
        task = session.get(Task, task_id)
        if task is None or task.deleted_at is not None:
            continue
        hidden = seen.withholds(task.id)
        row, meta = (None, {}) if hidden else _scored(session, task, ids, ckpt.policy_id,
                                                                  cache, owed)
        bench, _ = scoring_benchmark(session, benchmark_id=task.benchmark_id, cache=cache)
        out.append(LinkedTask(
            task=task.slug, task_name=task.name,
            criteria=[c.name for c in bench.task(task.slug).criteria],
            campaigns=campaigns.campaign_rows(session, viewer=viewer, secret=secret,
                                              campaign_ids=ids)[0],
            row=row, hidden=hidden, meta=meta))
    return out


def _scored(session: Session, task: Task, campaign_ids: list[int], policy_id: int,
            cache: ResultCache | None, owed: GradeSight
            ) -> tuple[dict[str, Any] | None, dict[str, Any]]:
    """The leaderboard row of the checkpoint's policy over the linked campaigns' trials, once
    per data version of the task (a grade elsewhere in the benchmark leaves it cached)."""
    version = results_queries.task_version(session, task.id)

    def compute() -> tuple[tuple[dict[str, Any] | None, dict[str, Any]], bool]:
        trials, _, _ = results_queries.load_tallies(
            session, benchmark_id=task.benchmark_id, task_ids=[task.id],
            policy_ids=[policy_id], campaign_ids=campaign_ids, cache=cache, owed=owed)
        if trials is None:
            found: tuple[dict[str, Any] | None, dict[str, Any]] = (None, {})
        else:
            table = scoring.leaderboard(trials, task=task.slug)
            found = (table.rows[0] if table.rows else None), dict(table.meta)
        return found, results_queries.task_version(session, task.id) == version

    if cache is None:
        return compute()[0]
    return cache.get_or_compute(("checkpoint-scored", task.id, version, tuple(campaign_ids),
                                 policy_id, owed.key), compute)


def refuse_training_episodes(session: Session, *, data: EvaluationCreate) -> None:
    """Refuse at once chosen episodes the checkpoint's provenance says it trained on (same
    dataset content), unless allowed; the worker checks again, by episode content too."""
    if data.allow_training_episodes or data.episodes is None:
        return
    art = registry.artifact(session, checkpoint_id=data.checkpoint_id)
    dataset = registry.get_dataset(session, dataset_id=data.dataset_id)
    prov = art.provenance or {}
    if (prov.get("dataset") or {}).get("content_hash") != dataset.content_hash:
        return
    overlap = sorted(set(prov.get("training_episodes") or []) & set(data.episodes))
    if overlap:
        shown = ", ".join(map(str, overlap[:10])) + (" …" if len(overlap) > 10 else "")
        raise InvalidData(f"this checkpoint was trained on episode(s) {shown} of "
                          f"{dataset.name!r}; choose held-out episodes, leave the list empty "
                          "for all of them, or tick “allow training episodes”",
                          code="training_episodes")


def metric_pairs(report: dict[str, Any]) -> list[MetricPair]:
    """The report's headline metrics, each beside the trivial predictor's."""
    model, trivial = report.get("metrics") or {}, report.get("trivial") or {}
    pairs = [
        MetricPair("Action L1 (normalised)", model.get("action_l1"), model.get("action_l1_std"),
                   trivial.get("action_l1")),
        MetricPair("Action L1 (joint units)", model.get("action_l1_joint"),
                   model.get("action_l1_joint_std"), trivial.get("action_l1_joint")),
    ]
    for group, values in (model.get("action_l1_by_group") or {}).items():
        other = (trivial.get("action_l1_by_group") or {}).get(group, {})
        pairs.append(MetricPair(f"Action L1, {group} (normalised)", values.get("normalized"),
                                None, other.get("normalized")))
    for key, label in (("ee_position_l2", "End-effector position L2"),
                       ("ee_rotation_l1", "End-effector rotation L1")):
        if model.get(key) is not None:
            pairs.append(MetricPair(label, model[key], model.get(f"{key}_std"), trivial.get(key)))
    for key, label in (("temporal_ensemble_l1", "Action L1, temporal ensembling (joint units)"),
                       ("query_frequency_l1", "Action L1, new chunk every query (joint units)")):
        if model.get(key) is not None:
            pairs.append(MetricPair(label, model[key], model.get(f"{key}_std"), trivial.get(key)))
    if model.get("tactile_l1") is not None:
        pairs.append(MetricPair("Future-tactile L1 (normalised)", model["tactile_l1"],
                                model.get("tactile_l1_std"), trivial.get("tactile_l1")))
    return pairs


def verdict(pairs: list[MetricPair]) -> str:
    """"yes" when the model beats doing nothing on the action and touch headline metrics,
    "no" when it beats it on neither, "mixed" otherwise."""
    heads = [p.beats for p in pairs if p.label in ("Action L1 (normalised)",
                                                   "Future-tactile L1 (normalised)")]
    heads = [b for b in heads if b is not None]
    if not heads:  # official checkpoints report joint units only
        heads = [p.beats for p in pairs if p.label == "Action L1 (joint units)" and p.beats is not None]
    if not heads:
        return "unknown"
    if all(heads):
        return "yes"
    return "no" if not any(heads) else "mixed"


def latest_report(jobs: list[JobPublic]) -> JobPublic | None:
    """The newest succeeded evaluation with a report."""
    return next((j for j in jobs if j.status == "succeeded" and j.result), None)


def trace_of(report: dict[str, Any], episode: int | None) -> dict[str, Any] | None:
    """The recorded-vs-predicted traces of one episode (the first when none is chosen)."""
    traces = report.get("traces") or []
    if not traces:
        return None
    return next((t for t in traces if t.get("episode") == episode), traces[0])
