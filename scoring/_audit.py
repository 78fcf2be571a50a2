"""Audit a published table for internal consistency.

For each printed row: is every stage mean reachable with n integer scores 0–3; does the
printed HNS follow from the printed stage means and the weights (rounded or truncated);
is the printed success count reachable given the stage means and the criterion; do two
tables that report the same (task, policy) agree.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from ._errors import BenchmarkError
from ._rubric import MAX_SCORE, Benchmark, Criterion, Task

MEAN_DIGITS = 1
HNS_DIGITS = 2


@dataclass(frozen=True)
class PublishedRow:
    """One printed row: stage means, HNS, success rates by criterion, or counts by task."""

    policy: str
    stage_means: tuple[float, ...] = ()
    hns: float | None = None
    success_rates: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class PublishedTable:
    """A table as printed in a paper."""

    id: str
    kind: str
    rows: tuple[PublishedRow, ...]
    task: str | None = None
    criterion: str = "success"
    n: int = 10
    caption: str = ""


@dataclass(frozen=True)
class AuditFinding:
    """One discrepancy (severity "error") or remark (severity "note") about a printed value."""

    table: str
    policy: str
    field: str
    severity: str
    message: str
    printed: float | None = None
    implied: float | None = None

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {k: getattr(self, k) for k in
                ("table", "policy", "field", "severity", "message", "printed", "implied")}


def load_paper_tables(path: str | Path | None = None) -> list[PublishedTable]:
    """Printed tables from a TOML file; by default the seed paper's, shipped with the package."""
    if path is None:
        text = resources.files("scoring").joinpath("data/vitacformer_paper.toml").read_text("utf-8")
        source = "<builtin vitacformer_paper>"
    else:
        text, source = Path(path).read_text(encoding="utf-8"), str(path)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BenchmarkError(f"not valid TOML: {exc}", source=source) from None
    n = doc.get("paper", {}).get("n_trials", 10)
    tables = []
    for i, t in enumerate(doc.get("tables", [])):
        if t.get("kind") not in ("success-matrix", "task-detail", "long-horizon"):
            raise BenchmarkError("kind must be success-matrix, task-detail or long-horizon",
                                 source=source, key=f"tables[{i}].kind")
        rows = tuple(PublishedRow(
            policy=r["policy"], stage_means=tuple(r.get("stage_means", ())), hns=r.get("hns"),
            success_rates=dict(r.get("success_rates", {})), counts=dict(r.get("counts", {})),
        ) for r in t.get("rows", []))
        tables.append(PublishedTable(id=t.get("id", f"tables[{i}]"), kind=t["kind"], rows=rows,
                                     task=t.get("task"), criterion=t.get("criterion", "success"),
                                     n=t.get("n", n), caption=t.get("caption", "")))
    return tables


def audit_tables(tables: list[PublishedTable], benchmark: Benchmark) -> list[AuditFinding]:
    """Every inconsistency found in the printed tables, in table order."""
    findings: list[AuditFinding] = []
    rates: dict[tuple[str, str, str], tuple[str, float]] = {}
    for table in tables:
        for row in table.rows:
            if table.kind == "success-matrix":
                for slug, k in row.counts.items():
                    findings += _cross_check(rates, table, row.policy, slug, table.criterion,
                                             k / table.n)
                continue
            task = benchmark.task(table.task)
            findings += _audit_row(table, row, task)
            for crit, rate in row.success_rates.items():
                findings += _cross_check(rates, table, row.policy, task.slug, crit, rate)
    return findings


def _audit_row(table: PublishedTable, row: PublishedRow, task: Task) -> list[AuditFinding]:
    out: list[AuditFinding] = []
    n = table.n
    sums: list[list[int]] = []
    for j, mean in enumerate(row.stage_means):
        options = _reachable_sums(mean, n, MEAN_DIGITS)
        if not options:
            out.append(AuditFinding(table.id, row.policy, f"stage {j + 1}", "error",
                                    f"mean {mean} is not reachable with {n} integer scores 0–3",
                                    printed=mean))
        sums.append(options)
    if len(row.stage_means) != task.n_stages:
        out.append(AuditFinding(table.id, row.policy, "stage_means", "error",
                                f"{len(row.stage_means)} stage means for {task.n_stages} stages"))
        return out
    if row.hns is not None and all(sums):
        out += _audit_hns(table, row, task, sums)
    if all(sums):
        out += _audit_success(table, row, task, sums)
    return out


def _audit_hns(table, row, task: Task, sums) -> list[AuditFinding]:
    w = task.weights
    scale = MAX_SCORE * table.n * sum(w)
    lo = sum(wj * min(s) for wj, s in zip(w, sums, strict=True)) / scale
    hi = sum(wj * max(s) for wj, s in zip(w, sums, strict=True)) / scale
    implied = sum(wj * m for wj, m in zip(w, row.stage_means, strict=True)) / (MAX_SCORE * sum(w))
    rounded = _matches(row.hns, lo, hi, HNS_DIGITS, truncate=False)
    truncated = _matches(row.hns, lo, hi, HNS_DIGITS, truncate=True)
    if rounded:
        return []
    if truncated:
        return [AuditFinding(table.id, row.policy, "hns", "note",
                             f"HNS {row.hns:.2f} is the implied {implied:.4f} truncated, not rounded",
                             printed=row.hns, implied=implied)]
    return [AuditFinding(table.id, row.policy, "hns", "error",
                         f"printed HNS {row.hns:.2f} does not follow from the stage means "
                         f"{list(row.stage_means)} and weights {list(w)}: they imply {implied:.4f}",
                         printed=row.hns, implied=implied)]


def _audit_success(table, row, task: Task, sums) -> list[AuditFinding]:
    out = []
    n = table.n
    for name, rate in row.success_rates.items():
        k = rate * n
        if abs(k - round(k)) > 1e-6:
            out.append(AuditFinding(table.id, row.policy, f"success:{name}", "error",
                                    f"rate {rate:.0%} is not k/{n} for an integer k", printed=rate))
            continue
        crit = task.criterion(name)
        if not any(_success_feasible(int(round(k)), n, crit, combo) for combo in _combos(sums)):
            out.append(AuditFinding(
                table.id, row.policy, f"success:{name}", "error",
                f"{int(round(k))}/{n} trials cannot meet '{name}' (stage minimums "
                f"{list(crit.min_scores)}) with stage means {list(row.stage_means)}", printed=rate))
        if crit.no_intervention:
            out += _intervention_note(table, row, task, crit, int(round(k)))
    return out


def _intervention_note(table, row, task: Task, crit: Criterion, k_strict: int) -> list[AuditFinding]:
    base = [c for c in task.criteria if c.min_scores == crit.min_scores and not c.no_intervention]
    if not base or base[0].name not in row.success_rates:
        return []
    k_base = int(round(row.success_rates[base[0].name] * table.n))
    if k_strict > k_base:
        return [AuditFinding(table.id, row.policy, f"success:{crit.name}", "error",
                             f"'{crit.name}' ({k_strict}/{table.n}) cannot exceed "
                             f"'{base[0].name}' ({k_base}/{table.n})")]
    if k_strict < k_base:
        return [AuditFinding(
            table.id, row.policy, f"success:{crit.name}", "note",
            f"{k_base - k_strict} trial(s) met '{base[0].name}' but had an intervention: under a "
            f"protocol where the operator intervenes only on a stage scored 0, no such trial "
            f"exists, so '{crit.name}' and '{base[0].name}' would be equal")]
    return []


def _success_feasible(k: int, n: int, crit: Criterion, stage_sums: tuple[int, ...]) -> bool:
    """Can k of n trials meet per-stage minimums t_j while the stage sums are S_j?

    Successes need s_j ≥ t_j, so S_j ≥ k·t_j. Each failing trial needs one stage below its
    minimum; f_j such trials in stage j cap S_j at 3n − f_j·(4 − t_j). Feasible iff the
    capacities Σ_j min(n − k, ⌊(3n − S_j)/(4 − t_j)⌋) over stages with t_j > 0 reach n − k.
    """
    if not 0 <= k <= n:
        return False
    fails = n - k
    if any(s < k * t or s > MAX_SCORE * n for s, t in zip(stage_sums, crit.min_scores, strict=True)):
        return False
    capacity = sum(min(fails, (MAX_SCORE * n - s) // (MAX_SCORE + 1 - t))
                   for s, t in zip(stage_sums, crit.min_scores, strict=True) if t > 0)
    return capacity >= fails


def _reachable_sums(mean: float, n: int, digits: int) -> list[int]:
    """Integer sums S in [0, 3n] whose mean S/n prints as ``mean`` (rounded or truncated)."""
    return [s for s in range(MAX_SCORE * n + 1)
            if _matches(mean, s / n, s / n, digits, False) or _matches(mean, s / n, s / n, digits,
                                                                       True)]


def _matches(printed: float, lo: float, hi: float, digits: int, truncate: bool) -> bool:
    """Whether some value in [lo, hi] prints as ``printed`` with ``digits`` decimals."""
    unit = 10.0**-digits
    if truncate:
        a, b = printed, printed + unit
    else:
        a, b = printed - unit / 2, printed + unit / 2
    eps = 1e-9
    return lo < b - eps and hi >= a - eps if truncate else lo <= b + eps and hi >= a - eps


def _combos(sums: list[list[int]], limit: int = 4096):
    """Candidate stage-sum vectors (the product of options, capped)."""
    combos: list[tuple[int, ...]] = [()]
    for options in sums:
        combos = [c + (s,) for c in combos for s in options][:limit]
    return combos


def _cross_check(seen, table, policy, task, criterion, rate) -> list[AuditFinding]:
    key = (task, policy, criterion)
    if key in seen and not math.isclose(seen[key][1], rate, abs_tol=1e-9):
        other, prev = seen[key]
        return [AuditFinding(table.id, policy, f"{task}:{criterion}", "error",
                             f"{rate:.0%} here but {prev:.0%} in {other}", printed=rate,
                             implied=prev)]
    seen.setdefault(key, (table.id, rate))
    return []
