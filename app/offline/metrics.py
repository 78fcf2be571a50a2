"""Offline metrics: running sums of prediction errors, per episode, for one predictor.

Per episode (means over every valid chunk step or future frame of every window)::

    action_l1           mean |a_pred - a| in normalised units, over steps and joints
    action_l1_joint     the same in joint units (|error| x std of each joint)
    action_l1_by_group  both, per joint group named in the I/O spec
    tactile_l1          mean |h_pred - h| of future touch, normalised units
    ee_position_l2      mean Euclidean error of the end-effector position (when the spec has one)
    ee_rotation_l1      mean |error| of the end-effector rotation values (when the spec has them)

Aggregates are means over episodes (each demonstration counts once) with the standard
deviation over episodes; ``action_l1_by_step`` and ``tactile_l1_by_horizon`` pool all windows.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from app.offline.spec import IOSpec


class ErrorTotals:
    """Sums of absolute errors (per episode and joint) for one predictor."""

    def __init__(self, episodes: int, spec: IOSpec, action_scale: np.ndarray, tactile: bool):
        self.spec = spec
        self.scale = torch.from_numpy(action_scale).double()
        self.action = torch.zeros(episodes, spec.action_dim, dtype=torch.float64)
        self.action_count = torch.zeros(episodes, dtype=torch.float64)
        self.by_step = torch.zeros(spec.chunk_size, dtype=torch.float64)
        self.by_step_count = torch.zeros(spec.chunk_size, dtype=torch.float64)
        self.ee_position = torch.zeros(episodes, dtype=torch.float64)
        self.ee_rotation = torch.zeros(episodes, dtype=torch.float64)
        self.tactile = None
        if tactile:
            self.tactile = torch.zeros(episodes, dtype=torch.float64)
            self.tactile_count = torch.zeros(episodes, dtype=torch.float64)
            self.by_horizon = torch.zeros(spec.tactile_future, dtype=torch.float64)
            self.by_horizon_count = torch.zeros(spec.tactile_future, dtype=torch.float64)

    def add_actions(
        self, pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, episode: torch.Tensor
    ) -> None:
        """Accumulate a batch of action chunks (B, C, A), normalised, with validity (B, C)."""
        mask = valid.double()
        error = (pred.double() - target.double()).abs() * mask[..., None]
        self.action.index_add_(0, episode, error.sum(1))
        self.action_count.index_add_(0, episode, mask.sum(1))
        self.by_step += error.sum((0, 2))
        self.by_step_count += mask.sum(0) * error.shape[-1]
        if self.spec.ee_position:
            diff = (pred.double() - target.double()) * self.scale
            position = diff[..., list(self.spec.ee_position)].norm(dim=-1) * mask
            self.ee_position.index_add_(0, episode, position.sum(1))
            if self.spec.ee_rotation:
                rotation = diff[..., list(self.spec.ee_rotation)].abs().mean(-1) * mask
                self.ee_rotation.index_add_(0, episode, rotation.sum(1))

    def add_tactile(
        self, pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, episode: torch.Tensor
    ) -> None:
        """Accumulate a batch of future touch (B, F, D), normalised, with validity (B, F)."""
        assert self.tactile is not None
        mask = valid.double()
        error = (pred.double() - target.double()).abs().mean(-1) * mask
        self.tactile.index_add_(0, episode, error.sum(1))
        self.tactile_count.index_add_(0, episode, mask.sum(1))
        self.by_horizon += error.sum(0)
        self.by_horizon_count += mask.sum(0)

    def per_episode(self) -> list[dict[str, Any]]:
        """Metrics of each episode, in the order the episodes were added."""
        count = self.action_count.numpy()[:, None]
        normalized = self.action.numpy() / np.maximum(count, 1)
        joint = normalized * self.scale.numpy()
        rows = []
        for e in range(len(count)):
            row: dict[str, Any] = {
                "action_l1": float(normalized[e].mean()),
                "action_l1_joint": float(joint[e].mean()),
                "action_l1_by_group": {
                    name: {
                        "normalized": float(normalized[e, idx].mean()),
                        "joint_units": float(joint[e, idx].mean()),
                    }
                    for name, idx in self.spec.joint_groups.items()
                },
            }
            if self.spec.ee_position:
                row["ee_position_l2"] = float(self.ee_position[e] / max(count[e, 0], 1))
                if self.spec.ee_rotation:
                    row["ee_rotation_l1"] = float(self.ee_rotation[e] / max(count[e, 0], 1))
            if self.tactile is not None:
                frames = float(self.tactile_count[e])
                row["tactile_l1"] = float(self.tactile[e]) / frames if frames else float("nan")
            rows.append(row)
        return rows

    def summary(self) -> dict[str, Any]:
        """Means (and std) over episodes, plus the pooled error curves."""
        rows = self.per_episode()
        result: dict[str, Any] = {}
        for key in ("action_l1", "action_l1_joint", "ee_position_l2", "ee_rotation_l1"):
            if key in rows[0]:
                result[key], result[f"{key}_std"] = _mean_std([r[key] for r in rows])
        result["action_l1_by_group"] = {
            name: {
                unit: float(np.mean([r["action_l1_by_group"][name][unit] for r in rows]))
                for unit in ("normalized", "joint_units")
            }
            for name in self.spec.joint_groups
        }
        result["action_l1_by_step"] = _curve(self.by_step, self.by_step_count)
        result["tactile_l1"] = result["tactile_l1_std"] = None
        if self.tactile is not None:
            result["tactile_l1"], result["tactile_l1_std"] = _mean_std(
                [r["tactile_l1"] for r in rows]
            )
            result["tactile_l1_by_horizon"] = _curve(self.by_horizon, self.by_horizon_count)
        return result


def _mean_std(values: list[float]) -> tuple[float | None, float | None]:
    """Mean and population std, ignoring NaN (episodes too short to have a future)."""
    array = np.asarray(values, dtype=np.float64)
    array = array[~np.isnan(array)]
    if not array.size:
        return None, None
    return float(array.mean()), float(array.std())


def _curve(sums: torch.Tensor, counts: torch.Tensor) -> list[float | None]:
    """Sum / count per position, None where nothing was counted."""
    return [
        float(s / c) if c else None for s, c in zip(sums.tolist(), counts.tolist(), strict=True)
    ]


def percentile_summary(times_ms: list[float], budget_ms: float) -> dict[str, Any]:
    """p50 / p95 / mean / max of latencies, and whether p95 fits the control budget."""
    array = np.asarray(times_ms, dtype=np.float64)
    p50, p95 = (float(np.percentile(array, q)) for q in (50, 95))
    return {
        "p50": p50,
        "p95": p95,
        "mean": float(array.mean()),
        "max": float(array.max()),
        "samples": int(array.size),
        "budget_ms": budget_ms,
        "within_budget": p95 <= budget_ms,
    }
