"""Confidence intervals for the mean of a score bounded in [0, 1], valid at every n (betting).

Method: Waudby-Smith & Ramdas, "Estimating means of bounded random variables by betting",
JRSS-B 86(1), 2024 — the hedged capital process (§4) with a mixture of constant bets (the
"diversified" bets of §5). For a candidate mean m and a bet λ, a gambler's wealth after the
sample is

    K⁺_λ(m) = Π_i (1 + λ⁺(m)·(x_i − m)),    K⁻_λ(m) = Π_i (1 − λ⁻(m)·(x_i − m)),

with λ⁺(m) = min(λ, c/m) and λ⁻(m) = min(λ, c/(1 − m)) so wealth stays positive (c = 0.9).
If m is the true mean each K is a nonnegative martingale with expectation 1, and so is the
average K±(m) over a fixed grid of λ. Markov's inequality then gives
P(K⁺(m) ≥ 2/α or K⁻(m) ≥ 2/α) ≤ α, so the interval {m : K⁺(m) < 2/α and K⁻(m) < 2/α} covers
the mean with probability at least 1 − α for every distribution on [0, 1] and every n ≥ 1,
with no large-sample approximation. K⁺ falls and K⁻ rises with m, and both are continuous, so
each bound is the root of log K − log(2/α) in a bracket: at m = mean both wealths are at most 1
(Jensen), so the interval always holds the mean and is never of zero width unless the data are
all 0 or all 1 at the boundary. The roots are found by Chandrupatla's bracketing method
(``scipy.optimize.elementwise.find_root``, each cell on its own), which keeps a bracket and
returns its outer end: the printed bound lies outside the exact one by less than 2⁻⁴⁴, never
inside it, in about ten evaluations where bisection needs forty.

Constant bets make the wealth a product over trials, so it depends on the sample only through
its outcome histogram (distinct values with counts): log K_λ(m) = Σ_j c_j·log(1 + λ(v_j − m)).
Every interval here is computed from histograms, in O(distinct values × bets) per step,
whatever the number of trials. The λ grid doubles from λ₀ = ½·√(8·log(2/α)/n) (half the bet
that is best for the widest variance, ¼, at this n) up to 64.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize.elementwise import find_root

CAP = 0.9  # largest fraction of the wealth a bet may risk
_XATOL = 2.0**-44  # width of the final bracket: bounds within 6e-14 of the exact ones


def bet_grid(n: int, alpha: float) -> np.ndarray:
    """The constant bets λ mixed for a sample of n trials (depends on n and α only, not on data)."""
    lam0 = 0.5 * np.sqrt(8 * np.log(2 / alpha) / max(n, 1))
    k = int(np.ceil(np.log2(64 / lam0))) + 1
    return lam0 * 2.0 ** np.arange(max(k, 1))


def betting_interval(values: np.ndarray, counts: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """[low, high] for each histogram row: ``values``/``counts`` of shape (cells, distinct).

    Padding entries carry count 0. Rows with no trials get NaN. All rows are searched together;
    each has its own bet grid (it depends on the row's n), padded and masked to one width.
    """
    values = np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0)
    counts = np.asarray(counts, dtype=np.float64)
    n = counts.sum(axis=1)
    low = np.full(len(n), np.nan)
    high = np.full(len(n), np.nan)
    rows = np.flatnonzero(n > 0)
    if not len(rows):
        return low, high
    grids = [bet_grid(int(size), alpha) for size in n[rows]]
    lam = np.zeros((len(rows), max(2, *(len(g) for g in grids))))  # ≥ 2 columns: see _log_wealth
    valid = np.zeros(lam.shape, dtype=bool)
    for i, g in enumerate(grids):
        lam[i, : len(g)] = g
        valid[i, : len(g)] = True
    v, c = values[rows], counts[rows]
    mean = np.cumsum(v.T * c.T, axis=0)[-1] / n[rows]  # in order (see _in_order)
    threshold = np.log(2 / alpha) + np.log(valid.sum(axis=1))
    # The upper bound is 1 − the lower bound of the mirrored scores 1 − x: both in one search.
    both = _lower_bound(np.concatenate([v, 1 - v]), np.concatenate([c, c]),
                        np.concatenate([mean, 1 - mean]), np.concatenate([lam, lam]),
                        np.concatenate([valid, valid]), np.concatenate([threshold, threshold]))
    low[rows], high[rows] = both[: len(rows)], 1 - both[len(rows):]
    return low, high


def _lower_bound(v, c, mean, lam, valid, threshold) -> np.ndarray:
    """inf {m ∈ [0, mean] : log Σ_λ K⁺_λ(m) < threshold}, from below (K⁺ falls with m).

    Where m = 0 is already accepted the bound is 0; elsewhere the root of
    log Σ K⁺ − threshold lies in [0, mean] (positive at 0, negative at the mean) and the lower
    end of the final bracket is returned (or the root itself where the excess is exactly 0),
    so the bound never cuts into the confidence set.
    """
    def excess(m: np.ndarray, row: np.ndarray) -> np.ndarray:
        shape = np.broadcast_shapes(m.shape, row.shape)
        m, row = np.broadcast_to(m, shape).ravel(), np.broadcast_to(row, shape).ravel()
        out = _log_wealth(v[row], c[row], m, lam[row], valid[row]) - threshold[row]
        return out.reshape(shape)

    rows = np.arange(len(v))
    low = np.zeros(len(v))
    todo = excess(np.zeros(len(v)), rows) >= 0
    if todo.any():
        res = find_root(excess, (np.zeros(int(todo.sum())), mean[todo]), args=(rows[todo],),
                        tolerances={"xatol": _XATOL, "xrtol": 0.0, "fatol": 0.0, "frtol": 0.0})
        # The search ends on a bracket 2⁻⁴⁴ wide or on a point where the excess is exactly 0.
        low[todo] = np.where(res.f_x == 0, res.x, res.bracket[0])
    return low


def _log_wealth(v: np.ndarray, c: np.ndarray, m: np.ndarray, lam: np.ndarray,
                valid: np.ndarray) -> np.ndarray:
    """log Σ_λ K⁺_λ(m) for each row over its valid bets (the 1/L of the average is in the
    threshold).

    Both sums add in order, so the padding at the end of a row (zero counts, masked bets) adds
    exact zeros: a row's value does not depend on how wide the other rows made the arrays, and
    a cell's bounds are its own whatever it is computed with. numpy adds pairwise only along
    the fastest-varying axis; the sum over values runs along the slowest of (values, bets,
    rows), and there are always at least two bet columns, so it is never the fastest.
    """
    bet = np.minimum(lam.T, CAP / np.maximum(m, 1e-300))  # (bets, rows)
    log_k = (c.T[:, None, :] * np.log1p(bet * (v.T[:, None, :] - m))).sum(axis=0)
    log_k = np.where(valid.T, log_k, -np.inf)
    top = log_k.max(axis=0)
    return top + np.log(_in_order(np.exp(log_k - top)))


def _in_order(terms: np.ndarray) -> np.ndarray:
    """Σ over the first axis, added strictly in order, whatever the array's layout (a plain
    ``sum`` may add pairwise, which would let the zeros of padding change the last bit)."""
    total = terms[0].copy()
    for row in terms[1:]:
        total += row
    return total


def betting_diff_interval(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray],
                          alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Interval of mean(a) − mean(b) for independent samples: [L_a − U_b, U_a − L_b].

    Each one-sample interval is taken at confidence 1 − α/2, so both cover at once with
    probability at least 1 − α (Bonferroni) and the difference interval inherits it.
    """
    (va, ca), (vb, cb) = a, b
    width = max(np.shape(va)[1], np.shape(vb)[1])
    values = np.concatenate([_widen(va, width), _widen(vb, width)])
    counts = np.concatenate([_widen(ca, width), _widen(cb, width)])
    low, high = betting_interval(values, counts, alpha / 2)  # a row's bounds are its own
    size = len(va)
    return low[:size] - high[size:], high[:size] - low[size:]


def _widen(x, width: int) -> np.ndarray:
    """Rows padded with zeros (zero counts) to ``width`` columns."""
    x = np.asarray(x, dtype=np.float64)
    return np.pad(x, ((0, 0), (0, width - x.shape[1])))
