"""Randomised, counterbalanced schedules: blocks in which every policy runs once.

A schedule compares ``n_arms`` policies on one task in ``n_blocks`` blocks. Every block runs
each policy exactly once, one after another, on the same initial condition, so the trials of
a block are matched (see :mod:`scoring._paired`).

Counterbalancing (the order of the policies inside each block):

- blocks come in groups of ``n_arms``; each full group runs the rows of a fresh random Latin
  square (a cyclic square with its rows, columns and symbols permuted at random), in a random
  order, so within the group every policy runs exactly once in every position;
- when ``n_blocks`` is a multiple of ``n_arms`` every policy therefore holds every position
  equally often over the whole schedule; the blocks left over after the last full group take
  distinct rows of one more random Latin square (no policy holds a position twice there);
- initial conditions: listed ones are used in the given order, one per block; drawn ones come
  from the declared set without replacement while it is large enough, otherwise every
  condition is used ⌊n_blocks / set size⌋ times and the rest are drawn without replacement,
  all in a random block order.

Everything is drawn from ``numpy.random.default_rng(seed)``, so a stored seed reproduces the
schedule exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ._errors import ScoringError

MAX_ARMS = 26
MAX_BLOCKS = 1000
COUNTERBALANCING = ("Latin-square rows in groups of {k} blocks: every policy runs once per "
                    "block, in every position equally often{rest}")


@dataclass(frozen=True)
class ScheduledTrial:
    """One slot of a schedule: block and position (1-based), the arm (0-based) and the
    initial condition it runs on."""

    block: int
    position: int
    arm: int
    initial_condition: str


def draw_schedule(*, n_arms: int, n_blocks: int, seed: int,
                  initial_conditions: Sequence[str], draw: bool = False) -> list[ScheduledTrial]:
    """The schedule's slots, block by block and position by position (module docstring)."""
    _check(n_arms, n_blocks, initial_conditions, draw)
    rng = np.random.default_rng(seed)
    orders = _orders(rng, n_arms, n_blocks)
    conditions = (_drawn_conditions(rng, initial_conditions, n_blocks) if draw
                  else list(initial_conditions))
    return [ScheduledTrial(block=b + 1, position=pos + 1, arm=int(arm),
                           initial_condition=conditions[b])
            for b, order in enumerate(orders) for pos, arm in enumerate(order)]


def counterbalancing(n_arms: int, n_blocks: int) -> str:
    """How a schedule of this size is counterbalanced, in words."""
    rest = n_blocks % n_arms
    tail = "" if rest == 0 else (f"; the last {rest} block(s) use distinct rows of one more "
                                 "Latin square, so positions are balanced up to one block")
    return COUNTERBALANCING.format(k=n_arms, rest=tail)


def position_counts(slots: Sequence[ScheduledTrial], n_arms: int) -> np.ndarray:
    """How often each arm (rows) runs in each position (columns): the balance check."""
    out = np.zeros((n_arms, n_arms), dtype=np.int64)
    for s in slots:
        out[s.arm, s.position - 1] += 1
    return out


def _latin_square(rng: np.random.Generator, k: int) -> np.ndarray:
    """A random k×k Latin square: a cyclic one with rows, columns and symbols permuted."""
    base = (np.arange(k)[:, None] + np.arange(k)[None, :]) % k
    square = base[rng.permutation(k)][:, rng.permutation(k)]
    return rng.permutation(k)[square]


def _orders(rng: np.random.Generator, k: int, n_blocks: int) -> list[np.ndarray]:
    orders: list[np.ndarray] = []
    while len(orders) < n_blocks:
        square = _latin_square(rng, k)
        rows = rng.permutation(k)[: min(k, n_blocks - len(orders))]
        orders += [square[r] for r in rows]
    return orders


def _drawn_conditions(rng: np.random.Generator, pool: Sequence[str], n_blocks: int) -> list[str]:
    repeats, rest = divmod(n_blocks, len(pool))
    chosen = list(pool) * repeats + [pool[i] for i in rng.choice(len(pool), rest, replace=False)]
    return [chosen[i] for i in rng.permutation(n_blocks)]


def _check(n_arms: int, n_blocks: int, conditions: Sequence[str], draw: bool) -> None:
    if not 2 <= n_arms <= MAX_ARMS:
        raise ScoringError(f"a schedule compares 2 to {MAX_ARMS} policies, got {n_arms}")
    if not 1 <= n_blocks <= MAX_BLOCKS:
        raise ScoringError(f"a schedule has 1 to {MAX_BLOCKS} blocks, got {n_blocks}")
    if not conditions or any(not str(c).strip() for c in conditions):
        raise ScoringError("name at least one initial condition, none of them empty")
    if draw and len(set(conditions)) != len(conditions):
        raise ScoringError("the declared set of initial conditions names one condition twice")
    if not draw and len(conditions) != n_blocks:
        raise ScoringError(f"list one initial condition per block: {n_blocks} block(s), "
                           f"{len(conditions)} condition(s) listed (or draw them from a set)")
