"""The seed paper's benchmark (and reconstructed trials) as a ready-made project."""

from __future__ import annotations

import tomllib
from importlib import resources

from sqlmodel import Session, select

from app.models import Benchmark, Campaign, Task, Trial, User
from app.services.benchmarks import load_benchmark_document
from app.services.imports import ImportReport, import_trials

PAPER = "vitacformer"
PAPER_TRIALS = "data/vitacformer_trials.csv"


def paper_trials_csv() -> str | None:
    """The reconstructed paper trials shipped with the scoring library, if present."""
    ref = resources.files("scoring").joinpath(PAPER_TRIALS)
    return ref.read_text("utf-8") if ref.is_file() else None


def seed_paper(session: Session, *, with_trials: bool = True, actor: User | None = None,
               ) -> tuple[Benchmark, ImportReport | None]:
    """Load the paper's benchmark (once) and, if asked and not yet there, its trials."""
    bench = session.exec(select(Benchmark).where(Benchmark.name == PAPER)).first()
    if bench is None:
        text = resources.files("scoring").joinpath(f"data/{PAPER}.toml").read_text("utf-8")
        bench = load_benchmark_document(session, document=tomllib.loads(text), actor=actor)
    report = None
    csv_text = paper_trials_csv() if with_trials else None
    if csv_text is not None and not _has_trials(session, bench.id):
        report = import_trials(session, csv_text=csv_text, source="vitacformer_trials.csv",
                               benchmark=PAPER, actor=actor)
    return bench, report


def _has_trials(session: Session, benchmark_id: int) -> bool:
    return session.exec(select(Trial.id).join(Campaign, Campaign.id == Trial.campaign_id)
                        .join(Task, Task.id == Campaign.task_id)
                        .where(Task.benchmark_id == benchmark_id).limit(1)).first() is not None
