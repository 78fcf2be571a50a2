"""Normalisation statistics: from ``normalization.json`` or a ``dataset_stats.pkl``.

Normalised value = (x - mean) / max(std, std_floor). The floor keeps a feature that never
moves in the training data (a finger that never touched) from blowing up to infinity.
A pickled normalizer module (``normalize.pkl``) is never loaded: it is rebuilt from the stats.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.offline.errors import CheckpointError
from app.offline.safe_pickle import safe_load_pickle

FEATURES = ("state", "action", "tactile")
DEFAULT_STD_FLOOR = 1e-2
_ALIASES = {
    "state": ("state", "observation.state", "qpos", "observation.qpos", "joint"),
    "action": ("action", "actions"),
    "tactile": ("tactile", "observation.tactile", "touch", "force"),
}


@dataclass(frozen=True)
class FeatureStats:
    """Per-value statistics of one feature."""

    mean: np.ndarray
    std: np.ndarray
    min: np.ndarray | None = None
    max: np.ndarray | None = None

    @classmethod
    def of(cls, values: np.ndarray) -> FeatureStats:
        """Statistics of rows of values (frames x dims)."""
        values = np.asarray(values, dtype=np.float64)
        return cls(
            *(f(values, axis=0).astype(np.float32) for f in (np.mean, np.std, np.min, np.max))
        )

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-ready lists."""
        items = {"mean": self.mean, "std": self.std, "min": self.min, "max": self.max}
        return {
            k: np.asarray(v, dtype=np.float64).tolist() for k, v in items.items() if v is not None
        }


@dataclass(frozen=True)
class Normalization:
    """Statistics per feature (``state``, ``action``, ``tactile``) and the std floor."""

    stats: dict[str, FeatureStats]
    std_floor: float = DEFAULT_STD_FLOOR

    def scale(self, feature: str) -> np.ndarray:
        """The divisor used for a feature: its std, floored."""
        return np.maximum(self.stats[feature].std, self.std_floor).astype(np.float32)

    def normalize(self, feature: str, values: np.ndarray) -> np.ndarray:
        """Raw values to normalised ones."""
        return ((values - self.stats[feature].mean) / self.scale(feature)).astype(np.float32)

    def unnormalize(self, feature: str, values: np.ndarray) -> np.ndarray:
        """Normalised values back to raw units."""
        return (values * self.scale(feature) + self.stats[feature].mean).astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        """The ``normalization.json`` document."""
        return {
            "std_floor": self.std_floor,
            "features": {name: stats.to_dict() for name, stats in self.stats.items()},
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Normalization:
        """Parse a ``normalization.json`` document (or a bare ``{feature: stats}`` mapping)."""
        features = data.get("features", data)
        stats = {}
        for key, value in features.items():
            if isinstance(value, dict) and (name := canonical_feature(key)):
                stats[name] = _stats_from_mapping(value, key)
        return cls(stats=stats, std_floor=float(data.get("std_floor", DEFAULT_STD_FLOOR)))


def canonical_feature(key: str) -> str | None:
    """``qpos``/``observation.state`` -> ``state`` and so on; None for anything else."""
    lowered = key.lower()
    for name, aliases in _ALIASES.items():
        if lowered in aliases:
            return name
    return None


def _stats_from_mapping(value: dict[str, Any], key: str) -> FeatureStats:
    """FeatureStats from ``{mean, std[, min, max]}``, refusing anything without mean and std."""
    if "mean" not in value or "std" not in value:
        raise CheckpointError(f"normalisation stats for {key!r} need 'mean' and 'std'")
    arrays = {
        k: np.asarray(value[k], dtype=np.float32).reshape(-1)
        for k in value
        if k in ("mean", "std", "min", "max")
    }
    return FeatureStats(**arrays)


def load_normalization_json(path: str | Path) -> Normalization:
    """Read ``normalization.json``."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        raise CheckpointError(f"{Path(path).name} is not readable JSON: {error}") from None
    return Normalization.from_dict(data)


def load_dataset_stats_pickle(path: str | Path) -> Normalization:
    """Read ``dataset_stats.pkl`` with the restricted unpickler.

    Two layouts exist: ViTacFormer's ``{key: {mean, std, min, max}}`` and ACT's flat
    ``{qpos_mean, qpos_std, action_mean, ...}``.
    """
    data = safe_load_pickle(path)
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: expected a dict of statistics, found {type(data).__name__}")
    if any(isinstance(v, dict) for v in data.values()):
        return Normalization.from_dict({"features": data})
    nested: dict[str, dict[str, Any]] = {}
    for key, value in data.items():
        base, _, stat = str(key).rpartition("_")
        if stat in ("mean", "std", "min", "max") and base:
            nested.setdefault(base, {})[stat] = value
    return Normalization.from_dict({"features": nested})
