"""RoboArena's task-aware ranking: latent task buckets, task difficulty, policy–task offsets, EM.

Every task k belongs to one of B latent buckets (prior νᵦ); all pairs of a task share it.
In bucket b, policy i succeeds with probability sᵢᵦ = σ(θᵢ − τᵦ + ψᵢᵦ): θ its global ability
(centred), τᵦ the bucket's difficulty, ψᵢᵦ the policy's offset there (Gaussian penalty
λ/2·Σψ², which keeps θ the policies' level across buckets). A pair of i (A) and j (B) prefers
the one that succeeded when only one did, and is a tie when both or neither did:

    P(A | b) = sᵢᵦ(1 − sⱼᵦ),   P(B | b) = sⱼᵦ(1 − sᵢᵦ),   P(tie | b) = sᵢᵦsⱼᵦ + (1 − sᵢᵦ)(1 − sⱼᵦ).

EM (Dempster, Laird & Rubin 1977): the E-step gives each task's bucket responsibilities
rₖᵦ ∝ νᵦ·Πₚ P(yₚ | b); the M-step sets ν to the mean responsibility and maximises the
expected penalised log-likelihood in (θ, τ, ψ) with ``scipy.optimize.minimize`` (BFGS,
analytic gradient), warm-started, a few steps per M-step (generalised EM: each M-step
only has to improve). The start is seeded; open tasks named once each make one-pair tasks.

Intervals (:func:`task_aware_ranking`) treat the offsets as what the penalty says they are, random
effects ψ ~ N(0, 1/λ), and the task buckets as missing data. The covariance of the centred
abilities is the θ block of the inverse of the penalised objective's observed information at
the fit, in all of (θ, τ, ψ, η) with η the bucket prior's logits: the Hessian of the observed
log-likelihood, Louis's (1982) correction for the unknown buckets included (central differences
of its Fisher-identity gradient, responsibilities re-computed at each point). With the offsets
random this is the prediction-error variance of Henderson's mixed-model equations: it holds the
sampling error and what the pairs cannot tell apart (a policy's level from its offsets in only a
few buckets), so the intervals keep a floor of about σ_ψ/√buckets however many pairs are run.
Seeded Gaussian draws of the abilities (``resamples`` of them) give percentile intervals on the
abilities and, from the same draws, on the ranks. In simulated arenas (8 policies, 2,000 pairs,
40 tasks in 3 buckets, offsets drawn afresh with sd 1/√λ) they cover the true centred abilities
94% of the time over 50 arenas, 99% with offsets smaller than λ assumes (sd 0.3; bench/arena.py).
The linear bootstrap of the pairs used before (buckets held at the fit) covered 53% and 70%, and
a full EM refit per resample (100 of them, 15–30 s) 63% and 80%: resampling the pairs never
redraws the offsets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize, sparse
from scipy.special import expit, log_expit, logsumexp

from ._arena import DEFAULT_RESAMPLES, ArenaError, ArenaPairs, _ranks, one_blas_thread


@dataclass(frozen=True, eq=False)
class TaskAwareFit:
    """θ (centred), τ per bucket, ψ (policies × buckets), ν, each task's bucket responsibilities."""

    policies: tuple[str, ...]
    tasks: tuple[str, ...]
    ability: np.ndarray
    difficulty: np.ndarray
    offsets: np.ndarray
    bucket_prior: np.ndarray
    task_buckets: np.ndarray
    loglik: float
    iterations: int
    converged: bool

    @property
    def rank(self) -> np.ndarray:
        """Rank 1 for the highest global ability."""
        return _ranks(self.ability)


@dataclass(frozen=True, eq=False)
class _Design:
    """Pairs tallied by (task, lower policy, higher policy): the policies, a task map, outcome counts."""

    lo: np.ndarray
    hi: np.ndarray
    task: sparse.csr_matrix
    counts: np.ndarray  # (cells, 3): lower better, higher better, tie


def _design(pairs: ArenaPairs) -> _Design:
    """Each cell's two policies, the tasks × cells one-hot map and the cells' counts."""
    n = len(pairs.policies)
    k = max(len(pairs.tasks), 1)
    task = pairs.task if pairs.task.size else np.zeros(len(pairs), dtype=np.int64)
    lo, hi = np.minimum(pairs.a, pairs.b), np.maximum(pairs.a, pairs.b)
    lower_won = np.where(pairs.a == lo, pairs.outcome, -pairs.outcome)
    cls = np.where(lower_won == 1, 0, np.where(lower_won == -1, 1, 2))
    cell = (task * n + lo) * n + hi
    keys, inverse = np.unique(cell, return_inverse=True)
    counts = np.zeros((keys.size, 3))
    np.add.at(counts, (inverse, cls), 1.0)
    rows, one = np.arange(keys.size), np.ones(keys.size)
    task_map = sparse.csr_matrix((one, (keys // (n * n), rows)), shape=(k, keys.size))
    return _Design((keys // n) % n, keys % n, task_map, counts)


def _unpack(x: np.ndarray, n: int, buckets: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """θ, τ, ψ from the flat parameter vector."""
    return x[:n], x[n:n + buckets], x[n + buckets:].reshape(n, buckets)


def _cell_terms(x: np.ndarray, design: _Design, n: int, buckets: int, grad: bool):  # noqa: ANN202
    """Σ log P(y | b) per cell (cells × buckets) and its derivatives in each side's logit."""
    theta, tau, psi = _unpack(x, n, buckets)
    logit = theta[:, None] - tau[None, :] + psi
    xa, xb = logit[design.lo], logit[design.hi]
    cw, cl, ct = (design.counts[:, i, None] for i in range(3))
    u, v = expit(xa), expit(xb)
    tie = np.maximum(u * v + (1 - u) * (1 - v), 1e-300)
    logp = (cw * (log_expit(xa) + log_expit(-xb)) + cl * (log_expit(-xa) + log_expit(xb))
            + ct * np.log(tie))
    if not grad:
        return logp, None, None
    ga = cw * (1 - u) - cl * u + ct * (2 * v - 1) * u * (1 - u) / tie
    gb = -cw * v + cl * (1 - v) + ct * (2 * u - 1) * v * (1 - v) / tie
    return logp, ga, gb


def _per_policy(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sum the (cells × buckets) values into (policies × buckets) by each cell's policy."""
    buckets = values.shape[1]
    flat = (index[:, None] * buckets + np.arange(buckets)).ravel()
    return np.bincount(flat, weights=values.ravel(), minlength=n * buckets).reshape(n, buckets)


def _m_step(x: np.ndarray, resp_cells: np.ndarray, design: _Design, n: int, buckets: int,
            penalty: float) -> np.ndarray:
    """Maximise Σ r·log P(y | b) − λ/2·Σψ² − (Σθ)²/2 over (θ, τ, ψ) from ``x``."""

    def fun(z: np.ndarray) -> tuple[float, np.ndarray]:
        logp, ga, gb = _cell_terms(z, design, n, buckets, grad=True)
        theta, _, psi = _unpack(z, n, buckets)
        g_logit = _per_policy(design.lo, resp_cells * ga, n) + _per_policy(design.hi, resp_cells * gb, n)
        value = -(resp_cells * logp).sum() + penalty / 2 * (psi**2).sum() + theta.sum() ** 2 / 2
        g_theta = -g_logit.sum(axis=1) + theta.sum()
        g_tau = g_logit.sum(axis=0)
        g_psi = -g_logit + penalty * psi
        return float(value), np.concatenate([g_theta, g_tau, g_psi.ravel()])

    return optimize.minimize(fun, x, jac=True, method="BFGS", options={"maxiter": 15, "gtol": 1e-6}).x


@one_blas_thread
def fit_task_aware(pairs: ArenaPairs, *, buckets: int = 3, seed: int = 0, penalty: float = 1.0,
                   max_iter: int = 300, tol: float = 1e-7) -> TaskAwareFit:
    """Global abilities with task buckets and policy–task offsets, by EM (module docstring)."""
    n = len(pairs.policies)
    if len(pairs) == 0:
        raise ArenaError("no pairs yet: run some A/B pairs before ranking")
    if buckets < 1:
        raise ArenaError(f"buckets must be at least 1, not {buckets}")
    design = _design(pairs)
    rng = np.random.default_rng(seed)
    tau0 = np.linspace(-1.0, 1.0, buckets) + rng.normal(0, 0.05, buckets) if buckets > 1 else np.zeros(1)
    x = np.concatenate([np.zeros(n), tau0, np.zeros(n * buckets)])
    prior = np.full(buckets, 1.0 / buckets)
    previous, converged, it = -np.inf, False, 0
    for it in range(1, max_iter + 1):  # noqa: B007
        task_ll = design.task @ _cell_terms(x, design, n, buckets, grad=False)[0]  # (K, B)
        joint = np.log(prior)[None, :] + task_ll
        loglik = float(logsumexp(joint, axis=1).sum() - penalty / 2 * (_unpack(x, n, buckets)[2] ** 2).sum())
        resp = np.exp(joint - logsumexp(joint, axis=1, keepdims=True))
        if abs(loglik - previous) <= tol * max(1.0, abs(loglik)):
            converged = True
            break
        previous = loglik
        prior = np.maximum(resp.mean(axis=0), 1e-12)
        x = _m_step(x, design.task.T @ resp, design, n, buckets, penalty)
    theta, tau, psi = _unpack(x, n, buckets)
    shift = theta.mean()
    return TaskAwareFit(pairs.policies, pairs.tasks, theta - shift, tau - shift, psi, prior, resp,
                        loglik, it, converged)


@dataclass(frozen=True, eq=False)
class TaskAwareRanking:
    """A task-aware fit with percentile intervals on global abilities and ranks (module docstring)."""

    fit: TaskAwareFit
    pairs: np.ndarray
    confidence: float
    resamples: int
    ability_ci: np.ndarray
    rank_ci: np.ndarray

    def rows(self) -> list[dict]:
        """One dict per policy, best first (the columns of ``Ranking.rows``)."""
        rank = self.fit.rank
        return [{"policy": self.fit.policies[i], "rank": int(rank[i]), "ability": float(self.fit.ability[i]),
                 "ability_ci": tuple(map(float, self.ability_ci[i])), "rank_ci": tuple(map(int, self.rank_ci[i])),
                 "pairs": int(self.pairs[i])} for i in np.argsort(rank, kind="stable")]

    def buckets(self) -> list[dict]:
        """Each bucket's difficulty τ and prior ν, easiest first, with the tasks most likely in it."""
        fit = self.fit
        best = fit.task_buckets.argmax(axis=1) if fit.task_buckets.size else np.zeros(0, dtype=int)
        order = np.argsort(fit.difficulty, kind="stable")
        return [{"bucket": n + 1, "difficulty": float(fit.difficulty[b]), "prior": float(fit.bucket_prior[b]),
                 "tasks": [t for t, k in zip(fit.tasks, best, strict=False) if k == b]}
                for n, b in enumerate(order)]


def _observed_gradient(z: np.ndarray, design: _Design, n: int, buckets: int, penalty: float) -> np.ndarray:
    """The gradient of the penalised observed-data objective in (θ, τ, ψ, η), η the bucket prior's
    logits against the first bucket; by Fisher's identity it is the M-step's gradient with the
    task responsibilities re-computed at ``z`` (so its derivative carries Louis's correction)."""
    x, eta = z[:z.size - (buckets - 1)], z[z.size - (buckets - 1):]
    log_prior = np.concatenate([[0.0], eta])
    log_prior = log_prior - logsumexp(log_prior)
    logp, ga, gb = _cell_terms(x, design, n, buckets, grad=True)
    joint = log_prior[None, :] + design.task @ logp
    resp = np.exp(joint - logsumexp(joint, axis=1, keepdims=True))
    resp_cells = design.task.T @ resp
    theta, _, psi = _unpack(x, n, buckets)
    g_logit = _per_policy(design.lo, resp_cells * ga, n) + _per_policy(design.hi, resp_cells * gb, n)
    g_eta = -(resp - np.exp(log_prior)[None, :]).sum(axis=0)[1:]
    return np.concatenate([-g_logit.sum(axis=1) + theta.sum(), g_logit.sum(axis=0),
                           (-g_logit + penalty * psi).ravel(), g_eta])


def _ability_covariance(fit: TaskAwareFit, design: _Design, penalty: float) -> np.ndarray:
    """The centred abilities' covariance: the θ block of the inverse observed information (module docstring)."""
    n, buckets = fit.ability.size, fit.difficulty.size
    log_prior = np.log(fit.bucket_prior)
    z = np.concatenate([fit.ability, fit.difficulty, fit.offsets.ravel(), log_prior[1:] - log_prior[0]])
    step = 1e-5
    hess = np.stack([(_observed_gradient(z + e, design, n, buckets, penalty)
                      - _observed_gradient(z - e, design, n, buckets, penalty)) / (2 * step)
                     for e in np.eye(z.size) * step])
    hess = (hess + hess.T) / 2
    # a bucket no task is in tells nothing of its difficulty or prior: those are held at the fit
    empty = fit.bucket_prior * max(len(fit.tasks), 1) < 1e-3
    keep = np.ones(z.size, dtype=bool)
    keep[n:n + buckets] = ~empty
    keep[z.size - (buckets - 1):] = ~empty[1:]
    if empty[0] and buckets > 1:  # the logits' reference bucket: measure them against a filled one
        keep[z.size - (buckets - 1):] = False
    hess = hess[np.ix_(keep, keep)]
    try:
        np.linalg.cholesky(hess)
    except np.linalg.LinAlgError:
        raise ArenaError("the task-aware fit is not at a maximum of the likelihood (its observed information "
                         "is not positive definite): no intervals; try fewer buckets") from None
    centre = np.eye(n) - 1.0 / n
    unit = np.zeros((hess.shape[0], n))
    unit[:n] = centre
    cov = centre @ np.linalg.solve(hess, unit)[:n]
    return (cov + cov.T) / 2


@one_blas_thread
def task_aware_ranking(pairs: ArenaPairs, *, buckets: int = 3, seed: int = 0, penalty: float = 1.0,
                       resamples: int = DEFAULT_RESAMPLES, confidence: float = 0.95) -> TaskAwareRanking:
    """:func:`fit_task_aware` with intervals from seeded draws of the abilities (module docstring)."""
    if resamples < 2:
        raise ArenaError(f"intervals need at least 2 resamples, not {resamples}")
    fit = fit_task_aware.__wrapped__(pairs, buckets=buckets, seed=seed, penalty=penalty)
    n = len(pairs.policies)
    cov = _ability_covariance(fit, _design(pairs), penalty)
    values, vectors = np.linalg.eigh(cov)
    root = vectors * np.sqrt(np.clip(values, 0.0, None))
    theta = fit.ability[None, :] + np.random.default_rng(seed).standard_normal((resamples, n)) @ root.T
    alpha = (1 - confidence) / 2
    ability_ci = np.quantile(theta, [alpha, 1 - alpha], axis=0).T
    ranks = _ranks(theta)
    rank_ci = np.stack([np.quantile(ranks, alpha, axis=0, method="lower"),
                        np.quantile(ranks, 1 - alpha, axis=0, method="higher")], axis=1).astype(int)
    played = np.bincount(np.concatenate([pairs.a, pairs.b]), minlength=n)
    return TaskAwareRanking(fit, played, confidence, resamples, ability_ci, rank_ci)


def simulate_pairs(abilities: np.ndarray, *, n_pairs: int, seed: int, tie: float = 0.0,
                   policies: tuple[str, ...] | None = None) -> ArenaPairs:
    """Pairs drawn from Davidson's model (uniform pair of policies, random run order)."""
    rng = np.random.default_rng(seed)
    theta = np.asarray(abilities, dtype=float)
    n = theta.size
    a = rng.integers(0, n, n_pairs)
    b = (a + rng.integers(1, n, n_pairs)) % n
    d = theta[a] - theta[b]
    denom = 2 * np.cosh(d / 2) + tie
    u = rng.random(n_pairs)
    p_a, p_tie = np.exp(d / 2) / denom, tie / denom
    outcome = np.where(u < p_a, 1, np.where(u < p_a + p_tie, 0, -1)).astype(np.int8)
    names = policies or tuple(f"policy {i + 1}" for i in range(n))
    return ArenaPairs(names, a, b, outcome)


def simulate_task_arena(abilities: np.ndarray, *, difficulty: np.ndarray, n_tasks: int, n_pairs: int,
                        seed: int, offset_sd: float = 0.3,
                        policies: tuple[str, ...] | None = None) -> tuple[ArenaPairs, np.ndarray]:
    """Pairs drawn from the task-aware model, and each task's true bucket."""
    rng = np.random.default_rng(seed)
    theta, tau = np.asarray(abilities, dtype=float), np.asarray(difficulty, dtype=float)
    n, buckets = theta.size, tau.size
    psi = rng.normal(0, offset_sd, (n, buckets))
    bucket = rng.integers(0, buckets, n_tasks)
    task = rng.integers(0, n_tasks, n_pairs)
    a = rng.integers(0, n, n_pairs)
    b = (a + rng.integers(1, n, n_pairs)) % n
    s = expit(theta[:, None] - tau[None, :] + psi)
    ok_a = rng.random(n_pairs) < s[a, bucket[task]]
    ok_b = rng.random(n_pairs) < s[b, bucket[task]]
    outcome = (ok_a.astype(np.int8) - ok_b.astype(np.int8))
    names = policies or tuple(f"policy {i + 1}" for i in range(n))
    tasks = tuple(f"task {k + 1}" for k in range(n_tasks))
    return ArenaPairs(names, a, b, outcome, tasks, task), bucket
