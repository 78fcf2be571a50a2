"""Reconstruct plausible trial-level scores for the ViTacFormer paper's printed tables.

The paper prints only aggregates: per-stage mean scores, HNS and success rates over 10
trials per (task, policy). This script builds, deterministically, one set of 10 trials per
printed cell whose aggregates reproduce every printed stage mean and success count exactly,
then checks all constraints again from the written CSV and prints a summary, including the
printed HNS against the HNS implied by the printed stage means.

The result is a *reconstruction*, not the authors' data: many trial sets fit the same
aggregates. We pick one with simple, documented plausibility rules.

Inputs : scoring/data/vitacformer.toml        (rubric: weights, criteria, penalty)
         scoring/data/vitacformer_paper.toml  (the printed tables, as printed)
Output : scoring/data/vitacformer_trials.csv  (one row per stage score; RAW scores)

Usage  : PYTHONPATH=. python scripts/reconstruct_paper_trials.py [--check]
         --check: do not write; fail if the committed CSV differs from what would be written.

Semantics (see the rubric): the printed numbers are computed from EFFECTIVE scores. On Vase
Wipe, an intervention during stage 1 lowers that stage by 1 (effective = max(0, raw - 1)).
On Make Hamburger the operator intervenes on every stage that fails completely (score 0);
"strict" success additionally requires no intervention at all in the trial.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import random
import sys
import tomllib
from collections import Counter
from dataclasses import dataclass, field
from decimal import ROUND_DOWN, ROUND_HALF_UP, Decimal
from fractions import Fraction
from itertools import product
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scoring._benchmarks import load_benchmark  # noqa: E402
from scoring._rubric import Task  # noqa: E402

PAPER = ROOT / "scoring" / "data" / "vitacformer_paper.toml"
RUBRIC = ROOT / "scoring" / "data" / "vitacformer.toml"
OUT = ROOT / "scoring" / "data" / "vitacformer_trials.csv"
HEADER = ["task", "policy", "trial", "stage", "score", "intervention", "grader", "notes"]
GRADER = "paper"

# Vase Wipe: how many failed trials of each baseline get a stage-1 intervention (so the
# penalty is exercised). Their raw stage-1 score is one above the printed (effective) one.
VASE_INTERVENTIONS = {"DP": 2, "ACT": 1, "HATO": 1}  # ACT w/T: stage 1 is 3.0, no room

NOTE_VASE = "operator re-adjusted the vase grasp (stage 1 penalised by 1)"
NOTE_ZERO = "stage failed (score 0): operator corrected it so later stages could be tested"
NOTE_NONSTRICT = (
    "operator intervened although the stage scored 1 (needed for strict < success in the text)"
)


@dataclass
class Trial:
    """One reconstructed trial: raw scores, intervention flags and per-stage notes."""

    raw: list[int]
    intervention: list[bool]
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.notes:
            self.notes = [""] * len(self.raw)


def tenths(x: float) -> int:
    """A printed 1-decimal mean over 10 trials as the integer sum of the 10 scores."""
    s = round(x * 10)
    assert abs(s - x * 10) < 1e-9, f"{x} is not a multiple of 0.1"
    return s


# --- short-horizon tasks: 2 stages, exhaustive search over multisets of score pairs ------


def plausible_pair(e1: int, e2: int) -> bool:
    """Stage 2 builds on stage 1: nothing in stage 1 means nothing in stage 2, and stage 2
    is at most one level better than stage 1."""
    return (e1 > 0 or e2 == 0) and e2 <= e1 + 1


def multisets(patterns, n, s1, s2):
    """All multisets (as count tuples over ``patterns``) of n pairs summing to (s1, s2)."""
    if not patterns:
        if n == 0 and s1 == 0 and s2 == 0:
            yield ()
        return
    (a, b), rest = patterns[0], patterns[1:]
    if rest:
        lo1, hi1 = min(p[0] for p in rest), max(p[0] for p in rest)
        lo2, hi2 = min(p[1] for p in rest), max(p[1] for p in rest)
    for c in range(n, -1, -1):
        r, r1, r2 = n - c, s1 - c * a, s2 - c * b
        if r1 < 0 or r2 < 0:
            continue
        if rest:
            if not (r * lo1 <= r1 <= r * hi1 and r * lo2 <= r2 <= r * hi2):
                continue
        elif r or r1 or r2:
            continue
        for tail in multisets(rest, r, r1, r2):
            yield (c, *tail)


def short_cell_cost(successes: list[tuple[int, int]], failures: list[tuple[int, int]]) -> float:
    """Lower is more plausible: successes look like clean successes, failures differ from
    each other but stay close to their own average (no gratuitous extremes)."""
    cost = 3.0 * sum(3 - e2 for _, e2 in successes)
    if failures:
        m1 = sum(e1 for e1, _ in failures) / len(failures)
        m2 = sum(e2 for _, e2 in failures) / len(failures)
        cost += sum((e1 - m1) ** 2 + (e2 - m2) ** 2 for e1, e2 in failures)
        cost -= 2.5 * len(set(failures))
    return cost


def solve_short(task: Task, means: list[float], k: int) -> list[tuple[int, int]]:
    """10 effective (stage 1, stage 2) pairs with the printed stage sums and k successes.

    Exhaustive over multisets (order does not matter), split into the k successes and the
    10 - k failures; the lowest ``short_cell_cost`` wins, ties broken by the sorted pairs.
    """
    crit = task.criterion("success")
    pairs = [p for p in product(range(4), repeat=2) if plausible_pair(*p)]
    win = [p for p in pairs if crit.passes(p, [False, False])]
    lose = [p for p in pairs if not crit.passes(p, [False, False])]
    s1, s2 = (tenths(m) for m in means)
    best = None
    for w1, w2 in product(range(3 * k + 1), repeat=2):  # the successes' stage totals
        for cw in multisets(win, k, w1, w2):
            succ = [p for p, c in zip(win, cw, strict=True) for _ in range(c)]
            for cl in multisets(lose, 10 - k, s1 - w1, s2 - w2):
                fail = [p for p, c in zip(lose, cl, strict=True) for _ in range(c)]
                key = (round(short_cell_cost(succ, fail), 9), succ, fail)
                if best is None or key < best:
                    best = key
    assert best is not None, f"{task.slug}: no plausible trial set for {means}, k={k}"
    return best[1] + best[2]


def build_short(task: Task, policy: str, row: dict, rng: random.Random) -> list[Trial]:
    """The 10 trials of one short-horizon cell, in a shuffled (but seeded) trial order."""
    k = round(row["success_rates"]["success"] * 10)
    pairs = solve_short(task, row["stage_means"], k)
    trials = [Trial(raw=list(p), intervention=[False, False]) for p in pairs]
    penalised = {p.stage - 1: p.deduct for p in task.penalties if p.trigger == "intervention"}
    want = VASE_INTERVENTIONS.get(policy, 0) if penalised else 0
    if want:
        (stage, deduct), = penalised.items()
        crit = task.criterion("success")
        # Failed trials whose effective stage score leaves room for a higher raw score;
        # prefer the ones the penalty turns from a would-be success into a failure.
        cands = [t for t in trials if 1 <= t.raw[stage] <= 3 - deduct
                 and not crit.passes(t.raw, [False, False])]
        cands.sort(key=lambda t: (-t.raw[stage], -sum(t.raw)))
        assert len(cands) >= want, f"{task.slug}/{policy}: only {len(cands)} can be penalised"
        for t in cands[:want]:
            t.raw[stage] += deduct
            t.intervention[stage] = True
            t.notes[stage] = NOTE_VASE
    rng.shuffle(trials)
    return trials


# --- long-horizon task: 11 stages, constructive assignment around a latent trial quality --


def build_long(task: Task, policy: str, row: dict, rng: random.Random) -> list[Trial]:
    """The 10 trials of one Make Hamburger cell.

    Trials get a latent rank 0 (best) .. 9: strict successes first, then successes that
    still had an intervention, then failures. Each stage orders the trials by rank plus
    seeded noise, so good trials tend to score well everywhere but not always.
      1. zeros: each stage gets the fewest zeros its printed sum allows (on its worst
         failing trials); then every failing trial without a zero gets one, on the hardest
         stage that can still take one (extra zeros are spread over stages);
      2. every non-strict success is pinned to score 1 on one hard stage, and that stage
         is flagged as an intervention;
      3. the rest of each stage's sum is shared as evenly as possible (1-3 each, better
         trials first), then spread a little: the best trial gains 1, the worst loses 1.
    Every score 0 is flagged as an intervention (the operator corrects complete failures).
    """
    n = 10
    means = row["stage_means"]
    n_st = len(means)
    sums = [tenths(m) for m in means]
    k = round(row["success_rates"]["success"] * n)
    q = round(row["success_rates"]["strict"] * n)
    assert 0 <= q <= k <= n
    failing = list(range(k, n))
    quality = [[t + rng.uniform(-2.5, 2.5) for t in range(n)] for _ in range(n_st)]

    # 1. zeros
    zmin = [max(0, n - s) for s in sums]  # more than s non-zero scores would exceed s
    zmax = [min(len(failing), n - math.ceil(s / 3)) for s in sums]
    assert all(lo <= hi for lo, hi in zip(zmin, zmax, strict=True)), (policy, zmin, zmax)
    zeros = [set(sorted(failing, key=lambda t, j=j: -quality[j][t])[: zmin[j]])
             for j in range(n_st)]
    for t in reversed(failing):  # worst trial first
        if any(t in z for z in zeros):
            continue
        open_ = [j for j in range(n_st) if len(zeros[j]) < zmax[j]]
        assert open_, f"{policy}: failing trial cannot get a zero"
        j = min(open_, key=lambda j: (means[j] + 0.4 * (len(zeros[j]) - zmin[j]), j))
        zeros[j].add(t)

    # 2. pinned 1s (interventions) for successes that are not strict successes
    pinned: dict[int, set[int]] = {j: set() for j in range(n_st)}
    by_difficulty = sorted(range(n_st), key=lambda j: (means[j], j))
    for t in range(q, k):
        used = {j for j, ts in pinned.items() if ts}
        for j in sorted(by_difficulty, key=lambda j: j in used):  # fresh stages first
            free = n - len(zeros[j]) - len(pinned[j]) - 1
            rest = sums[j] - len(pinned[j]) - 1
            if free <= rest <= 3 * free:
                pinned[j].add(t)
                break
        else:
            raise AssertionError(f"{policy}: no stage can take a pinned 1 for trial {t}")

    # 3. share the remaining sums
    scores = [[0] * n_st for _ in range(n)]
    for j in range(n_st):
        for t in pinned[j]:
            scores[t][j] = 1
        free = sorted((t for t in range(n) if t not in zeros[j] and t not in pinned[j]),
                      key=lambda t, j=j: quality[j][t])
        total = sums[j] - len(pinned[j])
        base, extra = divmod(total, len(free))
        for i, t in enumerate(free):
            scores[t][j] = base + (i < extra)
        for _ in range(len(free) // 4):
            up = next((t for t in free if scores[t][j] < 3), None)
            down = next((t for t in reversed(free) if scores[t][j] > 1), None)
            if up is None or down is None or quality[j][up] >= quality[j][down]:
                break
            scores[up][j] += 1
            scores[down][j] -= 1
        assert all(1 <= scores[t][j] <= 3 for t in free)

    trials = []
    for t in range(n):
        inter = [t in zeros[j] or t in pinned[j] for j in range(n_st)]
        notes = [NOTE_ZERO if t in zeros[j] else NOTE_NONSTRICT if t in pinned[j] else ""
                 for j in range(n_st)]
        trials.append(Trial(raw=scores[t], intervention=inter, notes=notes))
    rng.shuffle(trials)
    return trials


# --- building, writing ------------------------------------------------------------------


def load_inputs():
    bench = load_benchmark(RUBRIC)
    with PAPER.open("rb") as f:
        paper = tomllib.load(f)
    assert paper["paper"]["n_trials"] == 10
    return bench, paper


def detail_tables(paper: dict) -> list[dict]:
    """The per-cell tables: the four appendix task tables and the long-horizon table."""
    return [t for t in paper["tables"] if t["kind"] in ("task-detail", "long-horizon")]


def build_all(bench, paper) -> dict[tuple[str, str], list[Trial]]:
    cells = {}
    for table in detail_tables(paper):
        task = bench.task(table["task"])
        for row in table["rows"]:
            policy = bench.policy(row["policy"]).name
            rng = random.Random(f"{task.slug}/{policy}")  # str seeds are stable (sha512)
            build = build_long if task.horizon == "long" else build_short
            cells[(task.slug, policy)] = build(task, policy, row, rng)
    return cells


def to_csv(bench, cells) -> str:
    task_order = [t.slug for t in bench.tasks]
    policy_order = [p.name for p in bench.policies]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(HEADER)
    for slug, policy in sorted(cells, key=lambda c: (task_order.index(c[0]),
                                                     policy_order.index(c[1]))):
        for i, tr in enumerate(cells[(slug, policy)], start=1):
            for j, (score, inter, note) in enumerate(
                    zip(tr.raw, tr.intervention, tr.notes, strict=True), start=1):
                w.writerow([slug, policy, i, j, score, "true" if inter else "false", GRADER, note])
    return buf.getvalue()


# --- checking (from the CSV text alone) ---------------------------------------------------


def read_csv(text: str, bench) -> dict[tuple[str, str], list[Trial]]:
    """Parse and validate the tidy CSV back into cells of trials."""
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0] == HEADER, rows[0]
    task_order = [t.slug for t in bench.tasks]
    policy_order = [p.name for p in bench.policies]
    keys, cells = [], {}
    for r in rows[1:]:
        slug, policy, trial, stage, score, inter, grader, note = r
        assert inter in ("true", "false") and grader == GRADER and "\n" not in note
        trial, stage, score = int(trial), int(stage), int(score)
        assert 0 <= score <= 3
        keys.append((task_order.index(slug), policy_order.index(policy), trial, stage))
        trials = cells.setdefault((slug, policy), {})
        tr = trials.setdefault(trial, Trial(raw=[], intervention=[], notes=[]))
        assert stage == len(tr.raw) + 1, (slug, policy, trial, stage)
        tr.raw.append(score)
        tr.intervention.append(inter == "true")
        tr.notes.append(note)
    assert keys == sorted(keys) and len(set(keys)) == len(keys), "rows not sorted / duplicated"
    out = {}
    for (slug, policy), trials in cells.items():
        task = bench.task(slug)
        assert sorted(trials) == list(range(1, 11)), (slug, policy)
        assert all(len(t.raw) == task.n_stages for t in trials.values())
        out[(slug, policy)] = [trials[i] for i in range(1, 11)]
    return out


def check(bench, paper, cells) -> list[str]:
    """Assert every constraint; return findings about the paper itself."""
    findings = []
    detail_keys = set()
    detail_success = {}
    for table in detail_tables(paper):
        task = bench.task(table["task"])
        for row in table["rows"]:
            key = (task.slug, row["policy"])
            detail_keys.add(key)
            trials = cells[key]
            eff = [task.effective_scores(t.raw, t.intervention) for t in trials]
            for j, m in enumerate(row["stage_means"]):
                got = sum(e[j] for e in eff)
                assert got == tenths(m), f"{key} stage {j + 1}: sum {got} != {tenths(m)}"
            for name, rate in row["success_rates"].items():
                crit = task.criterion(name)
                got = sum(crit.passes(e, t.intervention) for e, t in zip(eff, trials, strict=True))
                assert got == round(rate * 10), f"{key} {name}: {got}/10 != {rate}"
                detail_success[(key, name)] = got
            # HNS of the trials = HNS implied by the printed stage means (HNS is linear)
            hns = sum(Fraction(task.hns(e)).limit_denominator(10**6) for e in eff) / 10
            assert hns == implied_hns(task, row["stage_means"]), key
            for t in trials:
                for j, (s, inter, note) in enumerate(
                        zip(t.raw, t.intervention, t.notes, strict=True), start=1):
                    penal = any(p.stage == j for p in task.penalties)
                    if task.horizon == "long":
                        assert inter or s > 0, f"{key}: score 0 without intervention"
                    elif not penal:
                        assert not inter, f"{key}: unexpected intervention on stage {j}"
                    assert (note != "") == inter, f"{key}: note/intervention mismatch"
    assert set(cells) == detail_keys, set(cells) ^ detail_keys
    for table in paper["tables"]:
        if table["kind"] != "success-matrix":
            continue
        for row in table["rows"]:
            for slug, k in row["counts"].items():
                got = detail_success[((slug, row["policy"]), table["criterion"])]
                if got != k:  # a disagreement inside the paper: report it, do not fail
                    findings.append(f"{table['id']}: {row['policy']} / {slug} prints {k}/10, "
                                    f"the appendix table gives {got}/10")
    return findings


# --- HNS: printed versus implied by the printed stage means -------------------------------


def implied_hns(task: Task, means: list[float]) -> Fraction:
    w = [Fraction(x).limit_denominator(1000) for x in task.weights]
    return sum(wi * tenths(m) for wi, m in zip(w, means, strict=True)) / (10 * 3 * sum(w))


def two_decimals(x: Fraction, mode) -> Decimal:
    return (Decimal(x.numerator) / Decimal(x.denominator)).quantize(Decimal("0.01"), mode)


def hns_table(bench, paper) -> list[tuple]:
    out = []
    for table in detail_tables(paper):
        task = bench.task(table["task"])
        for row in table["rows"]:
            imp = implied_hns(task, row["stage_means"])
            printed = Decimal(str(row["hns"])).quantize(Decimal("0.01"))
            rnd, trunc = two_decimals(imp, ROUND_HALF_UP), two_decimals(imp, ROUND_DOWN)
            if printed == rnd == trunc:
                verdict = "rounded = truncated"
            elif printed == rnd:
                verdict = "rounded"
            elif printed == trunc:
                verdict = "truncated"
            else:
                verdict = "NEITHER"
            out.append((task.slug, row["policy"], printed, float(imp), verdict))
    return out


# --- main ---------------------------------------------------------------------------------


def summary(bench, paper, cells) -> None:
    print(f"{len(cells)} cells, {sum(len(v) for v in cells.values())} trials")
    for (slug, policy), trials in cells.items():
        task = bench.task(slug)
        eff = [task.effective_scores(t.raw, t.intervention) for t in trials]
        means = " ".join(f"{sum(e[j] for e in eff) / 10:.1f}" for j in range(task.n_stages))
        crits = " ".join(
            f"{c.name}={sum(c.passes(e, t.intervention) for e, t in zip(eff, trials, strict=True))}"
            for c in task.criteria)
        n_int = sum(any(t.intervention) for t in trials)
        print(f"  {slug:15} {policy:31} means [{means}]  {crits}  trials w/ intervention={n_int}")
    patterns = Counter(tuple(t.raw) for (s, _), v in cells.items() if s != "make_hamburger"
                       for t in v)
    print(f"  short-task raw patterns used: {len(patterns)} distinct")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="verify the committed CSV only")
    args = ap.parse_args()
    bench, paper = load_inputs()
    text = to_csv(bench, build_all(bench, paper))
    if args.check:
        if OUT.read_text() != text:
            print(f"{OUT.relative_to(ROOT)} is out of date; rerun without --check")
            return 1
    else:
        OUT.write_text(text)
        print(f"wrote {OUT.relative_to(ROOT)}")
    cells = read_csv(OUT.read_text(), bench)
    findings = check(bench, paper, cells)
    summary(bench, paper, cells)
    print("all constraints hold: stage means, success counts (every criterion), interventions")
    print("main success table vs appendix tables:",
          "all cells agree" if not findings else f"{len(findings)} disagreement(s)")
    for f in findings:
        print("  finding:", f)
    print("\nprinted HNS versus the HNS implied by the printed stage means and weights")
    print(f"  {'task':15} {'policy':31} {'printed':>7} {'implied':>8}  printed equals implied ...")
    for slug, policy, printed, imp, verdict in hns_table(bench, paper):
        print(f"  {slug:15} {policy:31} {printed!s:>7} {imp:8.4f}  {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
