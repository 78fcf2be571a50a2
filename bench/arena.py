"""Arena ranking speed and coverage: Davidson fits with bootstrap intervals, the task-aware EM, choix as baseline.

Prints, median of ``--repeat`` runs: the fit alone, the fit with ``--resamples`` bootstrap
resamples (abilities and ranks), and choix's plain Bradley–Terry fit of the same pairs
(``ilsr_pairwise``, the same data without ties) as the baseline ratio; then the task-aware EM fit,
alone and with its intervals (the ratio of the two). Then, over ``--coverage`` simulated arenas
(8 policies, 2,000 pairs, 40 tasks in 3 buckets, fresh policy–task offsets in each, sd 0.5 = 1/√λ
and 0.3), how often the task-aware 95% intervals cover the true centred abilities, their mean
width and the median time per ranking; the Davidson intervals on Davidson arenas beside them.
The 2-core machine is shared: the load average is printed beside the figures.

    python bench/arena.py [--policies 20 --pairs 10000 --resamples 1000 --repeat 5 --coverage 50]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import choix
import numpy as np

import scoring


def timed(fn, repeat: int) -> float:
    """Median wall time of ``fn()`` over ``repeat`` runs."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    """Print the figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--policies", type=int, default=20)
    ap.add_argument("--pairs", type=int, default=10_000)
    ap.add_argument("--resamples", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--coverage", type=int, default=50, help="simulated arenas per coverage figure (0: none)")
    args = ap.parse_args()
    truth = np.linspace(-1.5, 1.5, args.policies)
    pairs = scoring.simulate_pairs(truth, n_pairs=args.pairs, seed=1, tie=0.5)
    plain = scoring.simulate_pairs(truth, n_pairs=args.pairs, seed=1, tie=0.0)
    won = zip(plain.a, plain.b, plain.outcome, strict=True)
    data = [(int(a), int(b)) if o == 1 else (int(b), int(a)) for a, b, o in won]
    print(f"{args.policies} policies, {args.pairs:,} pairs ({(pairs.outcome == 0).mean():.0%} ties), "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    fit = timed(lambda: scoring.fit_ranking(pairs), args.repeat)
    boot = timed(lambda: scoring.fit_ranking(pairs, resamples=args.resamples, seed=2), args.repeat)
    ours_bt = timed(lambda: scoring.fit_ranking(plain, model="bradley-terry"), args.repeat)
    base = timed(lambda: choix.ilsr_pairwise(args.policies, data, alpha=0.0, tol=1e-10), args.repeat)
    print(f"Davidson fit                          {fit * 1e3:8.1f} ms")
    print(f"Davidson fit + {args.resamples} resamples (ranks too) {boot * 1e3:8.1f} ms")
    print(f"plain BT fit (ours)                   {ours_bt * 1e3:8.1f} ms   {ours_bt / base:.2f} x choix")
    print(f"plain BT fit (choix.ilsr_pairwise)    {base * 1e3:8.1f} ms   baseline")
    arena, _ = scoring.simulate_task_arena(truth, difficulty=np.array([-1.5, 0.0, 1.5]), n_tasks=40,
                                           n_pairs=args.pairs, seed=3)
    em = timed(lambda: scoring.fit_task_aware(arena, buckets=3, seed=0, penalty=4.0), max(1, args.repeat // 2))
    print(f"task-aware EM fit (3 buckets, 40 tasks) {em * 1e3:6.1f} ms")
    ranked = timed(lambda: scoring.task_aware_ranking(arena, buckets=3, seed=0, penalty=4.0,
                                                      resamples=args.resamples), max(1, args.repeat // 2))
    print(f"task-aware fit + {args.resamples} resamples   {ranked * 1e3:8.1f} ms   "
          f"{ranked / em:.2f} x the fit alone")
    if args.coverage:
        coverage(args.coverage, args.resamples)


def coverage(arenas: int, resamples: int) -> None:
    """How often the 95% intervals cover the true centred abilities over repeated simulated arenas."""
    truth = np.linspace(-1.0, 1.0, 8)
    print(f"coverage over {arenas} arenas (8 policies, 2,000 pairs, {resamples} resamples), "
          f"load average {os.getloadavg()[0]:.1f}")
    for sd in (0.5, 0.3):
        covered, width, times = [], [], []
        for seed in range(arenas):
            pairs, _ = scoring.simulate_task_arena(truth, difficulty=np.array([-1.5, 0.0, 1.5]), n_tasks=40,
                                                   n_pairs=2000, seed=10_000 + seed, offset_sd=sd)
            start = time.perf_counter()
            ranked = scoring.task_aware_ranking(pairs, buckets=3, seed=seed, penalty=4.0, resamples=resamples)
            times.append(time.perf_counter() - start)
            lo, hi = ranked.ability_ci.T
            covered.append((lo <= truth) & (hi >= truth))
            width.append(np.mean(hi - lo))
        print(f"task-aware, offsets sd {sd}, λ = 4    coverage {np.mean(covered):6.1%}   width {np.mean(width):.2f}"
              f"   {statistics.median(times) * 1e3:7.1f} ms per ranking")
    covered, times = [], []
    for seed in range(arenas):
        pairs = scoring.simulate_pairs(truth, n_pairs=2000, seed=10_000 + seed, tie=0.5)
        start = time.perf_counter()
        fit = scoring.fit_ranking(pairs, resamples=resamples, seed=seed)
        times.append(time.perf_counter() - start)
        lo, hi = fit.ability_ci.T
        covered.append((lo <= truth) & (hi >= truth))
    print(f"Davidson on Davidson arenas (ties)   coverage {np.mean(covered):6.1%}"
          f"               {statistics.median(times) * 1e3:7.1f} ms per ranking")


if __name__ == "__main__":
    main()
