"""Δ HNS interval (issue #31): which side each of the paper's 30 pairs misses, and candidate floors.

For every pair (ViTacFormer against each other policy of a task, HNS distributions from
``scoring/data/vitacformer_trials.csv``) and n per arm, the share of samples whose 95% Δ HNS
interval holds the true difference of means, split into misses above (the interval lies wholly
above the truth) and below. Besides today's procedure (``today``), candidate floors that replace
only Hsu's floor (the permutation part is untouched, so every candidate stays one procedure with
its test), defined here, not in ``scoring``:

- ``hall``: Hall's (1992) skewness-corrected t, t + λt²/3 + λ²t³/27 + λ/6, against t with
  min(n) − 1 df, λ = (m₃ₐ/nₐ² − m₃ᵦ/nᵦ²)/se³ the estimated skewness of the difference of means
  (the Welch t's first Edgeworth term has the same form as the one-sample t's with that λ).
- ``hallmax``: the larger of Hsu's and Hall's p (widens only, so sizes cannot rise), λ from third
  moments with ``--prior`` pseudo-trials at 0 and 1 and |λ| ≤ 0.3 (Hall's cubic has a saddle at
  t = −3/λ beyond which its acceptance region explodes).
- ``aug<w>``: each arm's variance in the floor is the larger of its own and that of the arm with
  w pseudo-trials at 0 and w at 1 (today: only arms of no spread, w = 1).

Power: ``scoring.power_hns`` (400 samples, seed 0) on the README's designs, same seeds for all.

The figures below were measured against the previous release's floor. ``scoring`` now ships
``aug0.15`` (every arm, a whole pseudo-trial at each end for an arm of no spread) plus the null
variance of a binary arm, so ``today`` here is that, and each variant is built on top of it.

Measured (4,000 samples per pair, 2 cores, load ≈ 1.5; smallest pair's share at n = 5/10/20):
today 0.932/0.927/0.934 (pooled 0.980/0.960/0.950); hall 0.935/0.933/0.933; hallmax
0.963/0.935/0.940; aug0.1 0.942/0.942/0.949; aug0.15 0.962/0.950/0.953; aug0.2 0.976/0.956/0.954.
The misses are one-sided and come from samples that lack the skewed arm's rare value (Peg
Insertion vs DP at 10: 86% of the misses lack DP's trials at 1.0; vs w/o CrossAttention 94% lack
its 0.22), so a skewness estimate from the sample does not see them; only widening (pseudo-
trials) reaches the bar, at a power cost (0.85 vs 0.55 at 5 per arm: 0.425 today, 0.237 aug0.15).

    python bench/hns_coverage_sides.py [--reps 4000 --ns 5,10,20 --variants today,hall,aug0.2]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy import stats
from scipy.special import stdtr

import scoring
from scoring import _permutation

TODAY = _permutation._Null
POWER = [(0.85, 0.75, 0.2, 5), (0.85, 0.55, 0.2, 5), (0.85, 0.65, 0.2, 10), (0.85, 0.55, 0.2, 10),
         (0.85, 0.75, 0.2, 20), (0.95, 0.8, 0.15, 5), (0.95, 0.8, 0.15, 10), (0.95, 0.8, 0.15, 20),
         (0.85, 0.75, 0.2, 50)]


def _hall(t, lam):
    return t + lam * t**2 / 3 + lam**2 * t**3 / 27 + lam / 6


def _hall_inverse(value, lam):
    if abs(lam) < 1e-12:
        return value
    return 3 / lam * (np.cbrt(1 + lam * (value - lam / 6)) - 1)


def _augmented(v, c, w, power):
    vals, cnt = np.append(v, [0.0, 1.0]), np.append(c.astype(float), [w, w])
    n = cnt.sum()
    centred = vals - vals @ cnt / n
    return float(cnt @ centred**power) / (n - 1 if power == 2 else n)


def variant(name: str, prior: float):
    """A _Null whose floor is the named candidate's (module docstring)."""
    if name == "today":
        return TODAY

    class Candidate(TODAY):
        def __init__(self, va, ca, vb, cb, **kw):
            super().__init__(va, ca, vb, cb, **kw)
            self.lam, self.hsu = 0.0, name == "hallmax"
            if self.df is None:
                self.se_f = self.se_floor
                return
            arms = ((va, ca, self.na), (vb, cb, self.nb))
            if name.startswith("aug"):
                w = float(name[3:])
                var = [max(_augmented(v, c, w, 2), float(c @ (v - v @ c / n) ** 2) / (n - 1))
                       for v, c, n in arms]
                self.se_floor = self.se_f = float(np.sqrt(var[0] / self.na + var[1] / self.nb))
                return
            w = prior if name == "hallmax" else 0.0
            third = [_augmented(v, c, w, 3) if w else float(c @ (v - v @ c / n) ** 3) / n for v, c, n in arms]
            lam = (third[0] / self.na**2 - third[1] / self.nb**2) / self.se_floor**3
            self.lam = float(np.clip(lam, -0.3, 0.3)) if name == "hallmax" else lam
            self.se_f = self.se_floor

        def floor(self, delta):
            if self.df is None:
                return np.zeros(len(delta))
            t = (self.diff - np.asarray(delta, dtype=np.float64)) / self.se_f
            p = 2 * stdtr(self.df, -np.abs(_hall(t, self.lam)))
            return np.maximum(p, 2 * stdtr(self.df, -np.abs(t))) if self.hsu else p

        def interval(self, p0, alpha):
            # the floor's accepted δ (today: diff ± crit·se_floor) seeds the search: patch
            # se_floor per side so that diff ± crit·se_floor is this floor's end on that side
            if self.df is None or not self.lam:
                return super().interval(p0, alpha)
            crit = float(stats.t.ppf(1 - alpha / 2, self.df))
            t_low, t_high = _hall_inverse(-crit, self.lam), _hall_inverse(crit, self.lam)
            if self.hsu:
                t_low, t_high = min(t_low, -crit), max(t_high, crit)
            # the search only needs a point the floor accepts on each side; the shorter end
            # is accepted on both sides
            keep = self.se_floor
            self.se_floor = keep * min(-t_low, t_high) / crit
            try:
                low, high = TODAY.interval(self, p0, alpha)
            finally:
                self.se_floor = keep
            return low, high

    return Candidate


def pairs():
    bm = scoring.load_benchmark()
    trials = scoring.read_trials_csv(Path(scoring.__file__).parent / "data" / "vitacformer_trials.csv", bm)
    pops = {}
    for c in scoring.summarize(trials, intervals=False):
        v, k = c.hns_histogram
        pops[(c.task, c.policy)] = (v, k / k.sum())
    return [((t, pol), pops[(t, "ViTacFormer")], pops[(t, pol)])
            for (t, pol) in pops if pol != "ViTacFormer" and (t, "ViTacFormer") in pops]


def coverage(pa, pb, n, reps, rng):
    true = float(pa[0] @ pa[1] - pb[0] @ pb[1])
    above = below = 0
    for _ in range(reps):
        a, b = (pa[0], rng.multinomial(n, pa[1])), (pb[0], rng.multinomial(n, pb[1]))
        r = scoring.compare_hns(a, b, seed=int(rng.integers(2**31)))
        above += r.ci_low - 1e-9 > true
        below += r.ci_high + 1e-9 < true
    return 1 - (above + below) / reps, above / reps, below / reps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=4000)
    ap.add_argument("--ns", default="5,10,20")
    ap.add_argument("--variants", default="today,hall,hallmax,aug0.1,aug0.2")
    ap.add_argument("--prior", type=float, default=0.05, help="hallmax: pseudo-trials in the third moment")
    ap.add_argument("--per-pair", action="store_true")
    args = ap.parse_args()
    ns = [int(x) for x in args.ns.split(",")]
    for name in args.variants.split(","):
        _permutation._Null = variant(name, args.prior)
        try:
            t0 = time.time()
            power = [scoring.power_hns(a, b, sd, n, reps=400, seed=0).power for a, b, sd, n in POWER]
            print(f"{name}: power " + " ".join(f"{p:.3f}" for p in power), flush=True)
            for n in ns:
                rng = np.random.default_rng(1)
                rows = [(nm, *coverage(pa, pb, n, args.reps, rng)) for nm, pa, pb in pairs()]
                worst = min(rows, key=lambda r: r[1])
                low = stats.binomtest(round(worst[1] * args.reps), args.reps).proportion_ci().low
                print(f"{name} n={n}: pooled {np.mean([r[1] for r in rows]):.3f}, smallest {worst[1]:.3f} "
                      f"(lower bound {low:.3f}, {worst[0][0]} vs {worst[0][1]}: misses above "
                      f"{worst[2]:.3f}, below {worst[3]:.3f})", flush=True)
                if args.per_pair:
                    for nm, cov, above, below in rows:
                        print(f"  {nm[0]:15s} {nm[1]:32s} {cov:.3f}  above {above:.3f} below {below:.3f}")
            print(f"{name}: {time.time() - t0:.0f} s", flush=True)
        finally:
            _permutation._Null = TODAY


if __name__ == "__main__":
    main()
