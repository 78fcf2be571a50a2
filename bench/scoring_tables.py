"""Scoring speed on 1,000,000 stage-score rows (40 tasks × 50 policies × 100 trials × 5 stages).

Prints: validation time, aggregation without intervals vs one pandas groupby-mean over the
same rows (ratio), the time of the three tables without Δ columns and of all four tables with
intervals: from the validated rows (cell tallies recomputed each time), from outcome counts,
and from stored cell tallies; and the time of one Δ HNS comparison (the studentized
permutation test and its interval) of 10 vs 10 and 100 vs 100 trials.

    python bench/scoring_tables.py [--tasks 40 --policies 50 --trials 100 --stages 5 --repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import pandas as pd

import scoring


def synthetic_benchmark(n_tasks: int, n_policies: int, n_stages: int) -> scoring.Benchmark:
    """Tasks t00…, the last one long-horizon; policy P00 is 'ours' with three ablations."""
    doc = {"benchmark": {"name": "bench", "title": "bench"}, "tasks": [], "policies": []}
    for t in range(n_tasks):
        doc["tasks"].append({
            "slug": f"t{t:02d}", "name": f"Task {t}", "horizon": "long" if t == n_tasks - 1 else "short",
            "stages": [{"name": f"S{s}", "weight": 1 + s % 2, "levels": ["0", "1", "2", "3"]}
                       for s in range(n_stages)],
            "criteria": [{"name": "success", "min_scores": [3] + [2] * (n_stages - 1)},
                         {"name": "strict", "min_scores": 1, "no_intervention": True}],
        })
    for p in range(n_policies):
        entry = {"name": f"P{p:02d}", "role": "ours" if p == 0 else "baseline"}
        if 1 <= p <= 3:
            entry.update(role="ablation", ablation_of="P00")
        doc["policies"].append(entry)
    return scoring.benchmark_from_dict(doc)


def synthetic_rows(n_tasks, n_policies, n_trials, n_stages, seed=0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    shape = (n_tasks, n_policies, n_trials, n_stages)
    skill = rng.uniform(0.3, 0.95, size=(n_tasks, n_policies, 1, 1))
    score = rng.binomial(3, np.broadcast_to(skill, shape)).astype(np.int8)
    idx = np.indices(shape).reshape(4, -1)
    return pd.DataFrame({
        "task": pd.Categorical.from_codes(idx[0], [f"t{t:02d}" for t in range(n_tasks)]),
        "policy": pd.Categorical.from_codes(idx[1], [f"P{p:02d}" for p in range(n_policies)]),
        "trial": idx[2] + 1, "stage": idx[3] + 1, "score": score.reshape(-1),
        "intervention": rng.random(score.size) < 0.02,
    })


def timed(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", type=int, default=40)
    ap.add_argument("--policies", type=int, default=50)
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--stages", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    bm = synthetic_benchmark(a.tasks, a.policies, a.stages)
    df = synthetic_rows(a.tasks, a.policies, a.trials, a.stages)
    print(f"rows: {len(df):,}")

    t_validate, trials = timed(lambda: scoring.TrialSet.from_frame(df, bm), 3)
    print(f"validate + index (TrialSet.from_frame): {t_validate * 1000:8.1f} ms")

    t_pandas, _ = timed(lambda: df.groupby(["task", "policy", "stage"], observed=True)["score"].mean(), a.repeat)
    t_agg, cells = timed(lambda: scoring.summarize(trials, intervals=False), a.repeat)
    print(f"pandas groupby(task, policy, stage).mean(): {t_pandas * 1000:8.1f} ms")
    print(f"summarize(intervals=False), {len(cells)} cells:    {t_agg * 1000:8.1f} ms"
          f"   ratio {t_agg / t_pandas:.2f}x")

    long_task = f"t{a.tasks - 1:02d}"

    def plain_tables():  # the tables without Δ columns
        return [scoring.build_table("success-matrix", trials),
                scoring.build_table("task-detail", trials, task="t00"),
                scoring.build_table("long-horizon", trials, task=long_task)]

    scoring._exact.clear_caches()
    fresh_plain = (trials.__dict__.pop("_tallies", None), scoring._stats._MEMO.clear())
    t0 = time.perf_counter()
    plain_tables()
    cold_plain = time.perf_counter() - t0
    t_plain, _ = timed(lambda: (trials.__dict__.pop("_tallies", None),
                                scoring._stats._MEMO.clear(), plain_tables())[2],
                       max(3, a.repeat))
    del fresh_plain
    print(f"the three tables without Δ columns: {cold_plain * 1000:8.1f} ms cold, "
          f"{t_plain * 1000:8.1f} ms warm (tallies and bounds recomputed each time)")

    def all_tables():
        return [
            scoring.build_table("success-matrix", trials),
            scoring.build_table("task-detail", trials, task="t00"),
            scoring.build_table("long-horizon", trials, task=long_task),
            scoring.build_table("ablation", trials, reference="P00"),
        ]

    def fresh(ts):  # tallies and betting bounds are computed inside the timing, every time
        ts.__dict__.pop("_tallies", None)
        scoring._stats._MEMO.clear()
        return ts

    scoring._exact.clear_caches()
    fresh(trials)
    t0 = time.perf_counter()
    all_tables()
    cold = time.perf_counter() - t0
    t_tables, _ = timed(lambda: (fresh(trials), all_tables())[1], max(3, a.repeat))
    print(f"all four tables with intervals: {cold * 1000:8.1f} ms cold (first tables of the process: "
          "tallies, betting bounds and exact-test tables computed), "
          f"{t_tables * 1000:8.1f} ms warm (tallies recomputed from the 1M rows each time)")
    t_cached, _ = timed(lambda: (scoring._stats._MEMO.clear(), all_tables())[1], max(3, a.repeat))
    print(f"  the same with the TrialSet's tallies kept: {t_cached * 1000:8.1f} ms")
    t_kept, _ = timed(all_tables, max(3, a.repeat))
    print(f"  and the betting bounds remembered too (no cell changed): {t_kept * 1000:8.1f} ms")
    t_counts, counts = timed(lambda: scoring.TrialSet.from_frame(outcome_counts(df), bm), 1)
    print(f"the same rows as outcome counts: {len(counts.to_frame()):,} rows "
          f"(collapsing + validating {t_counts * 1000:.0f} ms)")
    t_from_counts, _ = timed(lambda: [
        fresh(counts),
        scoring.build_table("success-matrix", counts),
        scoring.build_table("task-detail", counts, task="t00"),
        scoring.build_table("long-horizon", counts, task=long_task),
        scoring.build_table("ablation", counts, reference="P00")], max(3, a.repeat))
    print(f"all four tables with intervals from the counts: {t_from_counts * 1000:8.1f} ms warm")
    tallies = {t: dict(zip(trials.tallies(t).policies, trials.tallies(t).cells, strict=True))
               for t in trials.tasks}
    t_tally, _ = timed(lambda: [
        scoring._stats._MEMO.clear(),
        scoring.build_table("success-matrix", ts := scoring.TallySet(bm, tallies)),
        scoring.build_table("task-detail", ts, task="t00"),
        scoring.build_table("long-horizon", ts, task=long_task),
        scoring.build_table("ablation", ts, reference="P00")], max(3, a.repeat))
    print(f"all four tables with intervals from stored cell tallies (the service's path): "
          f"{t_tally * 1000:8.1f} ms")

    hns_comparison_times(a.repeat)


def hns_comparison_times(repeat: int) -> None:
    """One Δ HNS comparison (test and interval) at 10 vs 10 and 100 vs 100 trials, per call:
    computed, and remembered by the tables' path (``compare_hns_pairs``)."""
    rng = np.random.default_rng(1)
    levels = np.arange(10) / 9  # a two-stage task of weights 1, 2: HNS in ninths
    for n, kind in ((10, "lattice"), (100, "lattice"), (10, "binary"), (100, "binary")):
        a = scoring.histogram(rng.choice(levels, n, p=np.linspace(1, 4, 10) / 25))
        # a binary arm (every trial 0 or 1) takes the null-mean variance in Hsu's floor, which
        # then depends on δ
        b = scoring.histogram(rng.choice(levels if kind == "lattice" else [0.0, 1.0], n))
        runs = 20 if n == 10 else 5
        t, res = timed(lambda a=a, b=b, runs=runs: [scoring.compare_hns(a, b)
                                                     for _ in range(runs)][-1], repeat)
        how = "exact" if res.exact else "Monte Carlo"
        print(f"Δ HNS comparison, {n} vs {n} trials, {kind} arm b ({how}, {res.splits:,} splits): "
              f"{t / runs * 1000:6.2f} ms (test and interval, computed)")
        scoring._stats._MEMO.clear()
        scoring.compare_hns_pairs([(a, b)])
        t, _ = timed(lambda a=a, b=b, runs=runs: [scoring.compare_hns_pairs([(a, b)])
                                                   for _ in range(runs)][-1], repeat)
        print(f"  the same pair compared before (the tables' path, remembered): "
              f"{t / runs * 1000:6.3f} ms")


def outcome_counts(df: pd.DataFrame) -> pd.DataFrame:
    """One row per distinct (task, policy, scores, interventions) outcome with its count."""
    k = int(df["stage"].max())
    score = df["score"].to_numpy().reshape(-1, k)
    iv = df["intervention"].to_numpy().reshape(-1, k)
    first = df.iloc[::k]
    code = (score.astype(np.int64) * 2 + iv) @ (8 ** np.arange(k))
    key = pd.DataFrame({"task": first["task"].to_numpy(), "policy": first["policy"].to_numpy(),
                        "code": code})
    g = key.groupby(["task", "policy", "code"], observed=True).size().reset_index(name="count")
    g["trial"] = g.groupby(["task", "policy"], observed=True).cumcount() + 1
    digits = (g["code"].to_numpy()[:, None] // (8 ** np.arange(k))) % 8
    n = len(g)
    return pd.DataFrame({
        "task": np.repeat(g["task"].to_numpy(), k), "policy": np.repeat(g["policy"].to_numpy(), k),
        "trial": np.repeat(g["trial"].to_numpy(), k), "stage": np.tile(np.arange(1, k + 1), n),
        "score": (digits // 2).ravel(), "intervention": (digits % 2).astype(bool).ravel(),
        "count": np.repeat(g["count"].to_numpy(), k)})


if __name__ == "__main__":
    main()
