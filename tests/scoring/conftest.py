"""Fixtures for the scoring library: no database, no server."""

from __future__ import annotations

from pathlib import Path

import pytest

import scoring

DATA = Path(scoring.__file__).parent / "data"


@pytest.fixture(scope="session")
def seed_benchmark() -> scoring.Benchmark:
    return scoring.load_benchmark()


@pytest.fixture(scope="session")
def paper_trials(seed_benchmark) -> scoring.TrialSet:
    return scoring.read_trials_csv(DATA / "vitacformer_trials.csv", seed_benchmark)


def csv_text(rows: list[str], header: str = "task,policy,trial,stage,score,intervention") -> str:
    return "\n".join([header, *rows]) + "\n"
