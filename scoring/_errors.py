"""The exceptions that ``scoring`` raises.

    ScoringError                  base of everything below
    ├── BenchmarkError            a benchmark file or rubric is invalid (names the key)
    ├── TrialDataError            trial scores are invalid (names file, line and field)
    └── UnknownNameError          a task, policy, criterion or table that does not exist
"""

from __future__ import annotations

from dataclasses import dataclass


class ScoringError(Exception):
    """Base class of every error raised by the scoring library."""


class BenchmarkError(ScoringError):
    """A benchmark definition is invalid; the message names the offending key."""

    def __init__(self, message: str, *, source: str = "", key: str = "") -> None:
        self.source = source
        self.key = key
        where = ": ".join(part for part in (source, key) if part)
        super().__init__(f"{where}: {message}" if where else message)


@dataclass(frozen=True)
class Problem:
    """One thing wrong with one row of trial data."""

    line: int | None
    field: str
    message: str

    def __str__(self) -> str:
        where = f"line {self.line}" if self.line is not None else "data"
        return f"{where}, field '{self.field}': {self.message}"


class TrialDataError(ScoringError):
    """Trial data failed validation; ``problems`` lists every row-level issue found."""

    def __init__(self, problems: list[Problem], *, source: str = "<data>", total: int | None = None):
        self.source = source
        self.problems = problems
        self.total = total if total is not None else len(problems)
        shown = "\n".join(f"  {source}: {p}" for p in problems[:20])
        more = f"\n  … and {self.total - 20} more" if self.total > 20 else ""
        super().__init__(f"{self.total} problem(s) in {source}:\n{shown}{more}")


class UnknownNameError(ScoringError, KeyError):
    """A name (task, policy, criterion, table) that the benchmark does not define."""

    def __init__(self, kind: str, name: str, known: list[str]) -> None:
        self.kind = kind
        self.name = name
        self.known = known
        choices = ", ".join(known) if known else "none defined"
        super().__init__(f"unknown {kind} '{name}' (known: {choices})")

    def __str__(self) -> str:
        return self.args[0]
