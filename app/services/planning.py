"""Planning a campaign: how many trials tell two success rates apart (``scoring`` computes)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import scoring


@dataclass(frozen=True)
class PowerPlan:
    """The planner's answer: power at n trials per arm, and the n that 80% power needs."""

    p_a: float
    p_b: float
    n: int
    alpha: float
    power: float
    method: str
    target: float
    n_needed: int | None
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {k: getattr(self, k) for k in (
            "p_a", "p_b", "n", "alpha", "power", "method", "target", "n_needed", "note")}


def power_plan(*, p_a: float, p_b: float, n: int, alpha: float = 0.05,
               target: float = 0.8) -> PowerPlan:
    """Power of the exact test at ``n`` trials per arm and the n reaching ``target`` power."""
    res = scoring.power_exact(p_a, p_b, n, alpha)
    needed, note = None, ""
    if p_a == p_b:
        note = "equal rates: no number of trials tells them apart"
    else:
        try:
            needed = scoring.sample_size(p_a, p_b, target, alpha).n
        except ValueError as exc:
            note = str(exc)
    return PowerPlan(p_a=p_a, p_b=p_b, n=n, alpha=alpha, power=res.power, method=res.method,
                     target=target, n_needed=needed, note=note)
