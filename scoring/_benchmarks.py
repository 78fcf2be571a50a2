"""Benchmark files (TOML): loading, validation with errors that name the key, built-ins.

A benchmark file looks like this (see ``data/vitacformer.toml`` for a full one)::

    [benchmark]
    name = "mylab"
    title = "My lab's benchmark"

    [[tasks]]
    slug = "peg_insertion"
    name = "Peg Insertion"
    horizon = "short"                       # or "long"

    [[tasks.stages]]
    name = "Grasp"
    weight = 1
    levels = ["No grasp", "Slipped", "Tilted grasp", "Stable grasp"]   # scores 0, 1, 2, 3

    [[tasks.criteria]]
    name = "success"
    min_scores = [3, 2]                     # per stage, or one integer for every stage
    no_intervention = false                 # true: any intervention fails the trial

    [[tasks.penalties]]                     # optional
    stage = 1
    deduct = 1                              # effective = max(0, raw - deduct) on intervention

    [[policies]]
    name = "Ours w/o X"
    role = "ablation"                       # baseline | ours | ablation
    ablation_of = "Ours"
    uses_touch = true
"""

from __future__ import annotations

import math
import re
import tomllib
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from ._errors import BenchmarkError
from ._rubric import MAX_SCORE, Benchmark, Criterion, Penalty, Policy, Stage, Task

BUILTIN_BENCHMARKS = ("vitacformer",)
DEFAULT_BENCHMARK = "vitacformer"
_SLUG = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


def load_benchmark(name_or_path: str | Path = DEFAULT_BENCHMARK) -> Benchmark:
    """A built-in benchmark by name, or a benchmark TOML file by path."""
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_BENCHMARKS:
        return _builtin(name_or_path)
    path = Path(name_or_path)
    if not path.is_file():
        raise BenchmarkError(
            f"no built-in benchmark of that name and no such file "
            f"(built-ins: {', '.join(BUILTIN_BENCHMARKS)})",
            source=str(name_or_path),
        )
    return parse_benchmark(path.read_text(encoding="utf-8"), source=str(path))


@cache
def _builtin(name: str) -> Benchmark:
    text = resources.files("scoring").joinpath(f"data/{name}.toml").read_text("utf-8")
    return parse_benchmark(text, source=f"<builtin {name}>")


def parse_benchmark(text: str, *, source: str = "<benchmark>") -> Benchmark:
    """Parse and validate benchmark TOML text."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BenchmarkError(f"not valid TOML: {exc}", source=source) from None
    return benchmark_from_dict(doc, source=source)


def benchmark_from_dict(doc: dict[str, Any], *, source: str = "<benchmark>") -> Benchmark:
    """Validate a benchmark given as plain data (the parsed TOML document)."""
    v = _Validator(source)
    head = v.table(doc, "benchmark")
    name = v.slug(head, "name", "benchmark.name")
    title = v.text(head, "title", "benchmark.title", default=name)
    tasks_raw = v.array_of_tables(doc, "tasks", "tasks")
    if not tasks_raw:
        raise BenchmarkError("a benchmark needs at least one [[tasks]] entry", source=source, key="tasks")
    tasks = tuple(v.task(t, f"tasks[{i}]") for i, t in enumerate(tasks_raw))
    v.unique([t.slug for t in tasks], "tasks", "slug")
    policies = tuple(
        v.policy(p, f"policies[{i}]")
        for i, p in enumerate(v.array_of_tables(doc, "policies", "policies", required=False))
    )
    v.unique([p.name for p in policies], "policies", "name")
    names = {p.name for p in policies}
    for i, p in enumerate(policies):
        if p.ablation_of is not None and p.ablation_of not in names:
            raise BenchmarkError(
                f"ablation_of '{p.ablation_of}' is not a policy of this benchmark",
                source=source, key=f"policies[{i}].ablation_of",
            )
    return Benchmark(
        name=name, title=title, tasks=tasks, policies=policies,
        source=v.text(head, "source", "benchmark.source", default=""),
    )


class _Validator:
    """Typed accessors that raise :class:`BenchmarkError` naming the key at fault."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, message: str) -> BenchmarkError:
        return BenchmarkError(message, source=self.source, key=key)

    def table(self, doc: dict, name: str) -> dict:
        value = doc.get(name)
        if not isinstance(value, dict):
            raise self.fail(name, f"missing [{name}] table")
        return value

    def array_of_tables(self, doc: dict, name: str, key: str, required: bool = True) -> list[dict]:
        value = doc.get(name)
        if value is None and not required:
            return []
        if not isinstance(value, list) or not all(isinstance(x, dict) for x in value):
            raise self.fail(key, f"expected an array of tables ([[{name}]])")
        return value

    def text(self, d: dict, name: str, key: str, default: str | None = None) -> str:
        value = d.get(name, default)
        if value is None:
            raise self.fail(key, "missing (a string is required)")
        if not isinstance(value, str):
            raise self.fail(key, f"expected a string, got {type(value).__name__}")
        if _CONTROL.search(value.replace("\n", "").replace("\t", "")):
            raise self.fail(key, "contains control characters")
        return value

    def name(self, d: dict, name: str, key: str) -> str:
        value = self.text(d, name, key).strip()
        if not value or "\n" in value or len(value) > 200:
            raise self.fail(key, "must be a non-empty single line of at most 200 characters")
        return value

    def slug(self, d: dict, name: str, key: str) -> str:
        value = self.text(d, name, key)
        if not _SLUG.match(value):
            raise self.fail(key, f"'{value}' is not a slug (lowercase letters, digits, _ and -)")
        return value

    def boolean(self, d: dict, name: str, key: str, default: bool) -> bool:
        value = d.get(name, default)
        if not isinstance(value, bool):
            raise self.fail(key, "expected true or false")
        return value

    def integer(self, value: Any, key: str, low: int, high: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise self.fail(key, f"expected an integer from {low} to {high}, got {value!r}")
        return value

    def unique(self, values: list[str], key: str, what: str) -> None:
        seen: set[str] = set()
        for i, value in enumerate(values):
            if value in seen:
                raise self.fail(f"{key}[{i}].{what}", f"duplicate {what} '{value}'")
            seen.add(value)

    def stage(self, d: dict, key: str) -> Stage:
        weight = d.get("weight")
        if isinstance(weight, bool) or not isinstance(weight, int | float) or not (
            math.isfinite(weight) and weight > 0
        ):
            raise self.fail(f"{key}.weight", f"weight must be a number > 0, got {weight!r}")
        levels = d.get("levels")
        if not isinstance(levels, list) or len(levels) != MAX_SCORE + 1:
            raise self.fail(f"{key}.levels", "expected 4 level descriptions (scores 0, 1, 2, 3)")
        for i, level in enumerate(levels):
            if not isinstance(level, str) or not level.strip():
                raise self.fail(f"{key}.levels[{i}]", "each level needs a non-empty description")
        return Stage(name=self.name(d, "name", f"{key}.name"), weight=float(weight),
                     levels=tuple(levels))  # type: ignore[arg-type]

    def criterion(self, d: dict, key: str, n_stages: int) -> Criterion:
        raw = d.get("min_scores")
        if isinstance(raw, int) and not isinstance(raw, bool):
            raw = [raw] * n_stages
        if not isinstance(raw, list) or len(raw) != n_stages:
            raise self.fail(f"{key}.min_scores",
                            f"expected one integer or a list of {n_stages} (one per stage)")
        mins = tuple(self.integer(m, f"{key}.min_scores[{i}]", 0, MAX_SCORE)
                     for i, m in enumerate(raw))
        return Criterion(
            name=self.slug(d, "name", f"{key}.name"), min_scores=mins,
            no_intervention=self.boolean(d, "no_intervention", f"{key}.no_intervention", False),
            description=self.text(d, "description", f"{key}.description", default=""),
        )

    def penalty(self, d: dict, key: str, n_stages: int) -> Penalty:
        trigger = d.get("trigger", "intervention")
        if trigger != "intervention":
            raise self.fail(f"{key}.trigger", "the only supported trigger is 'intervention'")
        return Penalty(
            stage=self.integer(d.get("stage"), f"{key}.stage", 1, n_stages),
            deduct=self.integer(d.get("deduct", 1), f"{key}.deduct", 1, MAX_SCORE),
            description=self.text(d, "description", f"{key}.description", default=""),
        )

    def task(self, d: dict, key: str) -> Task:
        horizon = d.get("horizon", "short")
        if horizon not in ("short", "long"):
            raise self.fail(f"{key}.horizon", f"expected 'short' or 'long', got {horizon!r}")
        stages_raw = self.array_of_tables(d, "stages", f"{key}.stages")
        if not stages_raw:
            raise self.fail(f"{key}.stages", "a task needs at least one stage")
        stages = tuple(self.stage(s, f"{key}.stages[{i}]") for i, s in enumerate(stages_raw))
        self.unique([s.name for s in stages], f"{key}.stages", "name")
        n = len(stages)
        criteria_raw = self.array_of_tables(d, "criteria", f"{key}.criteria")
        if not criteria_raw:
            raise self.fail(f"{key}.criteria", "a task needs at least one success criterion")
        criteria = tuple(self.criterion(c, f"{key}.criteria[{i}]", n)
                         for i, c in enumerate(criteria_raw))
        self.unique([c.name for c in criteria], f"{key}.criteria", "name")
        penalties = tuple(
            self.penalty(p, f"{key}.penalties[{i}]", n)
            for i, p in enumerate(self.array_of_tables(d, "penalties", f"{key}.penalties",
                                                       required=False))
        )
        return Task(
            slug=self.slug(d, "slug", f"{key}.slug"), name=self.name(d, "name", f"{key}.name"),
            horizon=horizon, stages=stages, criteria=criteria, penalties=penalties,
            description=self.text(d, "description", f"{key}.description", default=""),
        )

    def policy(self, d: dict, key: str) -> Policy:
        role = d.get("role", "baseline")
        if role not in ("baseline", "ours", "ablation"):
            raise self.fail(f"{key}.role", f"expected baseline, ours or ablation, got {role!r}")
        ablation_of = d.get("ablation_of")
        if role == "ablation" and not isinstance(ablation_of, str):
            raise self.fail(f"{key}.ablation_of", "an ablation names the policy it ablates")
        factors = d.get("factors", {})
        if not isinstance(factors, dict):
            raise self.fail(f"{key}.factors", "expected a table of name = value")
        return Policy(
            name=self.name(d, "name", f"{key}.name"), role=role,
            family=self.text(d, "family", f"{key}.family", default=""),
            ablation_of=ablation_of if role == "ablation" else None,
            uses_touch=self.boolean(d, "uses_touch", f"{key}.uses_touch", False),
            description=self.text(d, "description", f"{key}.description", default=""),
            factors=tuple(sorted((str(k), str(v)) for k, v in factors.items())),
        )
