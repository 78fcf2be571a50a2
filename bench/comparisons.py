"""Size, coverage and power of the comparisons the tables print (Δ success, Δ HNS).

- **Size** of the two-sided tests at α = 0.05, at n = 2, 3, 5, 10, 20, 50 per arm, equal and
  unequal arms (n vs 2n): Boschloo's test exactly (the supremum over the common rate of the
  rejection probability, every outcome enumerated, 2,000 rates); the studentized permutation
  test of Δ HNS (with its Hsu floor) by simulation under nulls with equal distributions (the
  paper's cells and the bench's synthetic ones) and with **equal means and unequal spreads** (0.5 for sure against 0
  or 1; a narrow lattice against a wide one of the same mean), beside the plain (not
  studentized) permutation test, which the unequal-spread nulls break; both unequal-spread
  nulls also exactly, in both orders (every pair of sample histograms; narrow vs wide up to 20
  trials in arm b).
- **Coverage** of both Δ intervals: Δ success exactly (every outcome) at small n, Δ HNS by
  simulation over the paper's pairs (ViTacFormer against each other policy of a task), and with
  ``--exact-coverage 5,10`` exactly over the 28 of them outside Make Hamburger.
- **Power** (n per arm × true Δ) beside the Bonferroni intervals the tables printed before
  (difference of two one-sample intervals at 1 − α/2: Clopper–Pearson, betting).
- **The paper's 30 comparisons**: how many each method finds at 5%.

    python bench/comparisons.py [--reps 400 --ns 2,3,5,10,20,50 --exact-spread-max 20]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy import stats

import scoring
from scoring import _exact, _permutation
from scoring._betting import betting_diff_interval

ALPHA = 0.05


def boschloo_size(n1: int, n2: int) -> float:
    """sup over π of P(two-sided Boschloo rejects at α), every outcome enumerated."""
    if _exact.exact_method(n1, n2) == "fisher":
        reject = _exact.two_sided_pvalues(n1, n2) <= ALPHA
    else:
        reject = _exact.design(n1, n2).reject(ALPHA / 2) | _exact.design(n2, n1).reject(ALPHA / 2).T
    k1, k2 = np.arange(n1 + 1), np.arange(n2 + 1)
    return max(float(stats.binom.pmf(k1, n1, p) @ reject @ stats.binom.pmf(k2, n2, p))
               for p in np.linspace(0.0005, 0.9995, 2000))


def null_pairs(trials) -> dict[str, tuple[tuple, tuple]]:
    """Name → (population a, population b) with equal means."""
    pops = {}
    for c in scoring.summarize(trials, intervals=False):
        if (c.task, c.policy) in (("peg_insertion", "ViTacFormer"), ("book_flip", "DP"),
                                  ("make_hamburger", "ACT")):
            v, n = c.hns_histogram
            pops[f"{c.task}/{c.policy}"] = (v, n / n.sum())
    out = {f"same: {k}": (p, p) for k, p in pops.items()}
    out["same: lattice uniform"] = ((np.arange(13) / 12, np.full(13, 1 / 13)),) * 2
    out["same: skewed"] = ((np.array([0, 1 / 3, 2 / 3, 1]), np.array([0.05, 0.05, 0.1, 0.8])),) * 2
    out["spread: 0.5 vs {0, 1}"] = ((np.array([0.5]), np.array([1.0])),
                                    (np.array([0.0, 1.0]), np.array([0.5, 0.5])))
    out["spread: narrow vs wide, mean 0.7"] = (
        (np.array([2 / 3, 3 / 4]), np.array([0.6, 0.4])),
        (np.array([0.0, 1 / 3, 1.0]), np.array([0.1, 0.3, 0.6])))  # both means 0.7
    return out


def _sample(pop, n, rng):
    v, p = pop
    return v, rng.multinomial(n, p / p.sum())


def _plain_pvalue(a, b, rng) -> float:
    """The plain (not studentized) permutation test of the difference of means (Monte Carlo)."""
    x = np.repeat(*a)
    y = np.repeat(*b)
    pooled = np.concatenate([x, y])
    obs = x.mean() - y.mean()
    idx = rng.permuted(np.tile(np.arange(len(pooled)), (999, 1)), axis=1)
    d = pooled[idx[:, : len(x)]].mean(axis=1) - pooled[idx[:, len(x):]].mean(axis=1)
    tol = 1e-9
    ge = (1 + np.sum(d >= obs - tol)) / 1000
    le = (1 + np.sum(d <= obs + tol)) / 1000
    return min(1.0, 2 * min(ge, le))


def hns_size(pair, n1, n2, reps, rng, *, plain: bool = False) -> float:
    """Share of null samples the Δ HNS test rejects at α."""
    hits = 0
    for _ in range(reps):
        a, b = _sample(pair[0], n1, rng), _sample(pair[1], n2, rng)
        seed = int(rng.integers(2**31))
        p = _plain_pvalue(a, b, rng) if plain else scoring.hns_pvalue(a, b, seed=seed)
        hits += p <= ALPHA
    return hits / reps


def half_vs_coin_size(n1: int, n2: int) -> tuple[float, float]:
    """Exact size of the Δ HNS test under "0.5 for sure against 0 or 1" (arm b's successes
    enumerated): (printed test, permutation test alone). Arm b shows no spread (all 0 or all 1)
    with probability 2^(1 − n2); so does arm a, always: Welch's t is then infinite, and only the
    floor's pseudo-trials (``_permutation.floor_variance``) keep the test from rejecting."""
    pair = ((np.array([0.5]), np.array([1.0])), (np.array([0.0, 1.0]), np.array([0.5, 0.5])))
    return exact_size(pair, n1, n2)


def constant_vs_coin_size(n1: int, n2: int) -> tuple[float, float]:
    """The largest exact size of the Δ HNS test under "c for sure against a coin of c" (arm a
    all at c, arm b 0 or 1 with mean c), over c = 0.05, 0.10, …, 0.95 and both orders (the
    constant arm of n1 trials, then of n2): (size, the c that gives it). A coin arm's sample
    variance is that of its own mean, not of c, so one that lands far from c looks precise;
    Hsu's floor gives a binary arm the variance of its null mean instead."""
    sizes = []
    for c in np.round(np.arange(0.05, 0.951, 0.05), 2):
        pair = ((np.array([c]), np.array([1.0])), (np.array([0.0, 1.0]), np.array([1 - c, c])))
        sizes.append((max(exact_size(pair, n1, n2)[0], exact_size(pair, n2, n1)[0]), c))
    return max(sizes)


def _outcomes(n: int, k: int):
    """Every histogram of n trials over k values (compositions of n into k parts)."""
    if k == 1:
        yield (n,)
        return
    for i in range(n + 1):
        for rest in _outcomes(n - i, k - 1):
            yield (i, *rest)


def exact_size(pair, n1: int, n2: int) -> tuple[float, float]:
    """(printed test, permutation test alone): the exact size under populations ``pair``, every
    pair of sample histograms enumerated and weighted by its multinomial probability."""
    (va, pa), (vb, pb) = pair
    arms = [[(np.array(c, dtype=float), float(stats.multinomial.pmf(c, n, p)))
             for c in _outcomes(n, len(p))] for n, p in ((n1, pa), (n2, pb))]
    size = perm = 0.0
    for ca, wa in arms[0]:
        for cb, wb in arms[1]:
            r = scoring.compare_hns((va, ca), (vb, cb))
            size += wa * wb * (r.p_value <= ALPHA)
            perm += wa * wb * (r.p_permutation <= ALPHA)
    return size, perm


def rate_diff_coverage(n1: int, n2: int, points) -> float:
    """Smallest exact coverage of the Δ success interval over (p1, p2) ``points``."""
    k1, k2 = (g.ravel() for g in np.meshgrid(np.arange(n1 + 1), np.arange(n2 + 1),
                                             indexing="ij"))
    lo, hi = scoring.rate_diff_exact_ci(k1, n1, k2, n2)
    worst = 1.0
    for p1, p2 in points:
        w = stats.binom.pmf(k1, n1, p1) * stats.binom.pmf(k2, n2, p2)
        d = p1 - p2
        worst = min(worst, float(w @ ((lo <= d + 1e-9) & (d - 1e-9 <= hi))))
    return worst


def hns_coverage(pair, n, reps, rng) -> float:
    """Share of samples whose Δ HNS interval holds the true difference of means."""
    (va, pa), (vb, pb) = pair
    true = float(va @ pa - vb @ pb)
    hits = 0
    for _ in range(reps):
        r = scoring.compare_hns(_sample(pair[0], n, rng), _sample(pair[1], n, rng),
                                seed=int(rng.integers(2**31)))
        hits += r.ci_low - 1e-9 <= true <= r.ci_high + 1e-9
    return hits / reps


def paper_pairs(trials) -> dict[tuple[str, str], tuple[tuple, tuple]]:
    """(task, policy) → (ViTacFormer's HNS population on that task, the policy's), for every
    other policy of a task: the paper's 30 comparisons."""
    pops = {}
    for c in scoring.summarize(trials, intervals=False):
        v, k = c.hns_histogram
        pops[(c.task, c.policy)] = (v, k / k.sum())
    return {(t, pol): (pops[(t, "ViTacFormer")], p) for (t, pol), p in pops.items()
            if pol != "ViTacFormer" and (t, "ViTacFormer") in pops}


def exact_hns_coverage(pair, n: int) -> float:
    """P(the Δ HNS interval holds the true difference of means) with n trials per arm, every
    pair of sample histograms enumerated and weighted by its multinomial probability."""
    (va, pa), (vb, pb) = pair
    true = float(va @ pa - vb @ pb)
    arms = [[(np.array(c, dtype=float), float(stats.multinomial.pmf(c, n, p)))
             for c in _outcomes(n, len(v))] for v, p in ((va, pa), (vb, pb))]
    covered = 0.0
    for ca, wa in arms[0]:
        for cb, wb in arms[1]:
            r = scoring.compare_hns((va, ca), (vb, cb))
            covered += wa * wb * (r.ci_low - 1e-9 <= true <= r.ci_high + 1e-9)
    return covered


def exact_coverage_report(trials, ns, *, before: bool = True, print_=print) -> list[dict]:
    """The smallest exact Δ HNS coverage over the paper's pairs outside Make Hamburger (its
    9–10 HNS levels give billions of pairs of samples), at each n, now and (``before``) with
    the previous release's floor (:class:`_PreviousFloor`)."""
    pairs = {k: p for k, p in paper_pairs(trials).items() if k[0] != "make_hamburger"}
    print_(f"\nexact coverage of the 95% Δ HNS interval, smallest over {len(pairs)} of the paper's "
           "pairs (every pair of samples enumerated)")
    print_("| n | now | pair | previous release | pair |")
    print_("|---:|---:|---|---:|---|")
    rows = []
    for n in ns:
        now = min((exact_hns_coverage(p, n), k) for k, p in pairs.items())
        old = (float("nan"), ("", ""))
        if before:
            keep = _permutation._Null
            _permutation._Null = _PreviousFloor
            try:
                old = min((exact_hns_coverage(p, n), k) for k, p in pairs.items())
            finally:
                _permutation._Null = keep
        rows.append(dict(n=n, now=now[0], now_pair=now[1], before=old[0], before_pair=old[1]))
        print_(f"| {n} | {now[0]:.4f} | {' vs '.join(now[1])} | {old[0]:.4f} | "
               f"{' vs '.join(old[1])} |")
    return rows


def success_power(p_a: float, p_b: float, n: int) -> tuple[float, float]:
    """(exact test, Bonferroni Clopper–Pearson interval excluding 0): exact power."""
    k = np.arange(n + 1)
    k1, k2 = (g.ravel() for g in np.meshgrid(k, k, indexing="ij"))
    w = stats.binom.pmf(k1, n, p_a) * stats.binom.pmf(k2, n, p_b)
    lo, hi = scoring.rate_diff_interval(k1, n, k2, n)
    return (scoring.power_exact(p_a, p_b, n).power, float(w @ ((lo > 0) | (hi < 0))))


class _PreviousFloor(_permutation._Null):
    """The previous release's Hsu floor: each arm's own variance (a pseudo-trial at each end
    only for an arm of no spread), no null variance for a binary arm."""

    def __init__(self, va, ca, vb, cb, **kw) -> None:
        super().__init__(va, ca, vb, cb, **kw)
        if self.df is None:
            return
        own = []
        for v, c in ((va, ca), (vb, cb)):
            n = c.sum()
            own.append(_permutation.pseudo_variance(v, c, 1.0) if len(v) == 1 else
                       float(c @ (v - v @ c / n) ** 2) / (n - 1))
        self.se_floor = float(np.sqrt(own[0] / self.na + own[1] / self.nb))
        self.binary = (False, False)


def _without_pseudo_trials(a, b, seed) -> float:
    """The printed test as the previous release computed it (:class:`_PreviousFloor`)."""
    keep = _permutation._Null
    _permutation._Null = _PreviousFloor
    try:
        return scoring.hns_pvalue(a, b, seed=seed)
    finally:
        _permutation._Null = keep


def hns_power(mean_a, mean_b, sd, n, reps, rng) -> tuple[float, float, float]:
    """(permutation test, the same without the pseudo-trials of every arm, Bonferroni betting
    interval excluding 0): simulated power, the same samples for all three."""
    pa, pb = scoring.lattice_population(mean_a, sd), scoring.lattice_population(mean_b, sd)
    test = before = interval = 0
    for _ in range(reps):
        a, b = _sample(pa, n, rng), _sample(pb, n, rng)
        seed = int(rng.integers(2**31))
        test += scoring.hns_pvalue(a, b, seed=seed) <= ALPHA
        before += _without_pseudo_trials(a, b, seed) <= ALPHA
        lo, hi = betting_diff_interval((a[0][None], a[1][None].astype(float)),
                                       (b[0][None], b[1][None].astype(float)), ALPHA)
        interval += bool(lo[0] > 0 or hi[0] < 0)
    return test / reps, before / reps, interval / reps


def paper_counts(trials) -> dict[str, int]:
    """How many of ViTacFormer's 30 comparisons each method finds at 5%."""
    cells = {(c.task, c.policy): c for c in scoring.summarize(trials)}
    found = {"Δ HNS permutation": 0, "Δ HNS permutation, own variances (previous release)": 0,
             "Δ HNS betting (Bonferroni)": 0,
             "success Boschloo": 0, "success CP (Bonferroni)": 0, "comparisons": 0}
    for (task, policy), c in cells.items():
        ours = cells.get((task, "ViTacFormer"))
        if policy == "ViTacFormer" or ours is None:
            continue
        found["comparisons"] += 1
        found["Δ HNS permutation"] += scoring.compare_hns(ours.hns_histogram,
                                                          c.hns_histogram).p_value <= ALPHA
        lo, hi = scoring.mean_diff_interval([(ours.hns_histogram, c.hns_histogram)])
        found["Δ HNS betting (Bonferroni)"] += bool(lo[0] > 0 or hi[0] < 0)
        found["Δ HNS permutation, own variances (previous release)"] += (
            _without_pseudo_trials(ours.hns_histogram, c.hns_histogram, 0) <= ALPHA)
        so, sc = ours.success["success"], c.success["success"]
        found["success Boschloo"] += scoring.exact_test_pvalue(so.k, so.n, sc.k, sc.n) <= ALPHA
        lo, hi = scoring.rate_diff_interval(so.k, so.n, sc.k, sc.n)
        found["success CP (Bonferroni)"] += bool(lo[0] > 0 or hi[0] < 0)
    return found


def report(trials, ns, reps, seed=0, *, exact_coverage_max=10, exact_spread_max=20, coverage_reps=0,
           print_=print) -> dict:
    """Every table of the module docstring; returns the numbers (the CI test reads them)."""
    rng = np.random.default_rng(seed)
    out: dict = {"size": [], "coverage": [], "power": [], "paper": paper_counts(trials)}
    nulls = null_pairs(trials)
    print_(f"size at α = {ALPHA} (Boschloo exact; Δ HNS simulated, {reps} samples each; "
           "largest over the nulls)")
    print_("| n1 | n2 | Boschloo | Δ HNS | Δ HNS, unequal spreads | 0.5 vs {0, 1} exact: Δ HNS "
           "(permutation alone), larger of both orders | narrow vs wide exact, larger of both "
           f"orders (n2 ≤ {exact_spread_max}) | c for sure vs a coin of c exact, largest over c "
           "and both orders | plain permutation, unequal spreads |")
    print_("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n in ns:
        for n1, n2 in ((n, n), (n, 2 * n)):
            same = max(hns_size(p, n1, n2, reps, rng) for k, p in nulls.items()
                       if k.startswith("same"))
            spread = max(hns_size(p, n1, n2, reps, rng) for k, p in nulls.items()
                         if k.startswith("spread"))
            plain = max(hns_size(p, n1, n2, reps, rng, plain=True) for k, p in nulls.items()
                        if k.startswith("spread"))
            orders = [half_vs_coin_size(n1, n2), half_vs_coin_size(n2, n1)]
            exact, exact_perm = (max(o[i] for o in orders) for i in (0, 1))
            narrow = float("nan")
            if n2 <= exact_spread_max:
                wide = nulls["spread: narrow vs wide, mean 0.7"]
                narrow = max(exact_size(wide, n1, n2)[0], exact_size(wide[::-1], n1, n2)[0])
            coin, coin_c = constant_vs_coin_size(n1, n2)
            row = dict(n1=n1, n2=n2, boschloo=boschloo_size(n1, n2), hns=same,
                       hns_spread=spread, plain_spread=plain, hns_half_coin=exact,
                       perm_half_coin=exact_perm, hns_narrow_wide=narrow, hns_constant_coin=coin)
            out["size"].append(row)
            print_(f"| {n1} | {n2} | {row['boschloo']:.4f} | {same:.3f} | {spread:.3f} "
                   f"| {exact:.4f} ({exact_perm:.4f}) | {narrow:.4f} | {coin:.4f} (c = {coin_c:g}) "
                   f"| {plain:.3f} |")
    grid = [(a, b) for a in (0.05, 0.3, 0.5, 0.7, 0.95) for b in (0.05, 0.3, 0.5, 0.7, 0.95)]
    pairs = list(paper_pairs(trials).values())
    cover_reps = coverage_reps or max(reps // 4, 25)
    print_(f"\ncoverage of the 95% Δ intervals (Δ success exact over 25 (p1, p2), smallest; "
           f"Δ HNS simulated over all the paper's {len(pairs)} pairs, {cover_reps} samples each: "
           "all pairs pooled, and the smallest pair with its exact 95% lower bound — a minimum "
           f"over {len(pairs)} noisy shares sits below 0.95 even where every pair covers 95%)")
    print_("| n | Δ success exact unconditional | Δ HNS pooled | Δ HNS smallest pair (lower bound) |")
    print_("|---:|---:|---:|---:|")
    for n in ns:
        rate = rate_diff_coverage(n, n, grid) if n <= exact_coverage_max else float("nan")
        shares = [hns_coverage(p, n, cover_reps, rng) for p in pairs]
        low = stats.binomtest(round(min(shares) * cover_reps), cover_reps).proportion_ci().low
        out["coverage"].append(dict(n=n, success=rate, hns=float(np.mean(shares)),
                                    hns_smallest=min(shares), hns_smallest_low=low))
        print_(f"| {n} | {rate:.3f} | {np.mean(shares):.3f} | {min(shares):.3f} ({low:.3f}) |")
    print_(f"\npower at α = {ALPHA}: the tests printed now against the Bonferroni intervals "
           "printed before (success exact; HNS simulated, SD 0.2 per trial)")
    print_("| n per arm | true Δ | success: Boschloo | success: CP Bonferroni | HNS: permutation "
           "| HNS: permutation, own variances in the floor (previous release) "
           "| HNS: betting Bonferroni |")
    print_("|---:|---:|---:|---:|---:|---:|---:|")
    for n in [n for n in ns if n >= 5]:
        for delta in (0.1, 0.2, 0.3):
            s_test, s_int = success_power(0.9, 0.9 - 2 * delta, n)
            h_test, h_before, h_int = hns_power(0.85, 0.85 - delta, 0.2, n, max(reps // 4, 25),
                                                rng)
            out["power"].append(dict(n=n, delta=delta, success=s_test, success_bonferroni=s_int,
                                     hns=h_test, hns_own_variances=h_before, hns_bonferroni=h_int))
            print_(f"| {n} | {delta:.1f} (success {2 * delta:.1f}) | {s_test:.2f} | {s_int:.2f} "
                   f"| {h_test:.2f} | {h_before:.2f} | {h_int:.2f} |")
    print_("\nthe paper's comparisons (ViTacFormer against each other policy of a task), found "
           "at 5%: " + ", ".join(f"{k} {v}" for k, v in out["paper"].items()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=400)
    ap.add_argument("--ns", default="2,3,5,10,20,50")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--coverage-reps", type=int, default=0,
                    help="samples per pair for the Δ HNS coverage (default: a quarter of --reps)")
    ap.add_argument("--exact-spread-max", type=int, default=20,
                    help="enumerate the narrow-vs-wide null up to this many trials in arm b")
    ap.add_argument("--exact-coverage", default="",
                    help="also enumerate the Δ HNS coverage at these n (e.g. 5,10: 10 takes about "
                    "10 min per floor on one core)")
    args = ap.parse_args()
    bm = scoring.load_benchmark()
    trials = scoring.read_trials_csv(
        Path(scoring.__file__).parent / "data" / "vitacformer_trials.csv", bm)
    t0 = time.perf_counter()
    report(trials, [int(x) for x in args.ns.split(",")], args.reps, args.seed,
           exact_spread_max=args.exact_spread_max, coverage_reps=args.coverage_reps)
    if args.exact_coverage:
        exact_coverage_report(trials, [int(x) for x in args.exact_coverage.split(",")])
    print(f"({time.perf_counter() - t0:.0f} s; permutation tests exact up to "
          f"{_permutation.EXACT_MAX_SPLITS:,} splits, else {_permutation.RESAMPLES:,} draws)")


if __name__ == "__main__":
    main()
