"""Recognising a lerobot pretrained-policy folder, without lerobot or torch.

A folder is one when its ``config.json`` names a policy ``type`` (act, diffusion, pi0,
smolvla, vqbet, …) beside ``model.safetensors``; vitaceval's own folders say
``"format": "vitaceval.policy"`` instead. What is read: the config (input and output
features, cameras, chunk size, observation history, normalisation modes), the train
config (dataset, episodes, steps, seed), the saved processors (their normaliser
statistics, from ``*.safetensors``) and the safetensors header of the weights. A pickle
anywhere in the folder (``.pkl``, ``.bin``, ``.pt``…) is refused before anything is read:
loading it would run code, exactly as the registry refuses any.

The policy itself runs in the ``lerobot`` worker environment (``app.envs``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from app.core.storage import sha256_file
from app.offline.errors import CheckpointError, UnsafeCheckpointError
from app.offline.safetensors_header import read_header

SOURCE_FORMAT = "lerobot"
CONFIG, WEIGHTS, TRAIN_CONFIG = "config.json", "model.safetensors", "train_config.json"
PICKLE_SUFFIXES = (".pkl", ".pickle", ".bin", ".pt", ".pth", ".ckpt", ".npy", ".joblib")
ACTION = "action"


def is_lerobot_folder(path: str | Path) -> bool:
    """Whether ``path`` (a folder, or its config/weights file) is a lerobot pretrained policy."""
    folder = _folder(Path(path))
    config = folder / CONFIG
    if not (config.is_file() and (folder / WEIGHTS).is_file()):
        return False
    try:
        data = json.loads(config.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and isinstance(data.get("type"), str) and "format" not in data


def _folder(path: Path) -> Path:
    return path.parent if path.name in (CONFIG, WEIGHTS) else path


def refuse_pickles(folder: Path) -> None:
    """Refuse a folder holding any file that would need unpickling."""
    pickles = sorted(p.name for p in folder.rglob("*") if p.suffix.lower() in PICKLE_SUFFIXES)
    if pickles:
        raise UnsafeCheckpointError(
            f"refused {folder.name}: {', '.join(pickles)} would need unpickling, which runs code; "
            "a lerobot policy folder loads from safetensors and JSON only: remove the file(s) "
            "or save the policy again with save_pretrained")


def inspect_lerobot(path: str | Path) -> dict[str, Any] | None:
    """What the folder says about its policy (registry metadata), or None if it is no lerobot folder."""
    folder = _folder(Path(path))
    if not is_lerobot_folder(folder):
        return None
    refuse_pickles(folder)
    read_header(folder / WEIGHTS)  # complete, or refused as truncated
    config = _json(folder / CONFIG)
    train = _json(folder / TRAIN_CONFIG) if (folder / TRAIN_CONFIG).is_file() else {}
    files = {p.name: sha256_file(p) for p in sorted(folder.iterdir()) if p.is_file()}
    spec = io_spec(config, normalization_stats(folder))
    return {
        "policy": config["type"],
        "source_format": SOURCE_FORMAT,
        "path": str(folder),
        "sha256": files[WEIGHTS],
        "files": files,
        "io_spec": spec,
        "provenance": provenance(train, config),
        "parameters": _parameters(folder / WEIGHTS),
        "assumed": [],
    }


def _json(path: Path) -> dict[str, Any]:
    """A JSON object, or a CheckpointError naming the file."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise CheckpointError(f"{path.name} is not readable JSON: {error}") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{path.name} should hold a JSON object")
    return data


def _features(config: dict[str, Any], side: str) -> dict[str, dict[str, Any]]:
    """``input_features`` / ``output_features`` as {key: {type, shape}}."""
    raw = config.get(f"{side}_features") or {}
    if not isinstance(raw, dict):
        raise CheckpointError(f"{CONFIG}: {side}_features should be an object")
    return {k: {"type": str(v.get("type", "")), "shape": [int(s) for s in v.get("shape", [])]}
            for k, v in raw.items()}


def io_spec(config: dict[str, Any], stats: dict[str, list[str]]) -> dict[str, Any]:
    """The I/O spec as the checkpoint page shows it: features, cameras, chunk, statistics."""
    inputs, outputs = _features(config, "input"), _features(config, "output")
    if ACTION not in outputs:
        raise CheckpointError(f"{CONFIG} declares no 'action' output feature (it has: "
                              f"{', '.join(outputs) or 'none'})")
    cameras = [
        {"name": key, "channels": shape[0], "height": shape[1], "width": shape[2]}
        for key, feature in inputs.items()
        if feature["type"] == "VISUAL" and len(shape := feature["shape"]) == 3
    ]
    state = inputs.get("observation.state", {}).get("shape", [0])
    queued = config["type"] in ("diffusion", "vqbet")
    chunk = config.get("n_action_steps") if queued else config.get("chunk_size")
    return {
        "backend": "lerobot",
        "policy_type": config["type"],
        "input_features": inputs,
        "output_features": outputs,
        "cameras": cameras,
        "state_dim": int(state[0]) if state else 0,
        "state_history": int(config.get("n_obs_steps") or 1),
        "action_dim": int(outputs[ACTION]["shape"][0]),
        "chunk_size": int(chunk or config.get("n_action_steps") or 1),
        "n_action_steps": config.get("n_action_steps"),
        "normalization_mapping": config.get("normalization_mapping") or {},
        "normalization_stats": {k: v for k, v in stats.items() if k in inputs or k in outputs},
        "tactile_dim": 0,
        "device": config.get("device"),
    }


def normalization_stats(folder: Path) -> dict[str, list[str]]:
    """Features the saved processors hold statistics for, with which ones (mean, std, min…)."""
    found: dict[str, set[str]] = {}
    for path in sorted(folder.glob("policy_*processor*.safetensors")):
        for key in read_header(path):
            feature, _, stat = key.rpartition(".")
            if feature:
                found.setdefault(feature, set()).add(stat)
    return {feature: sorted(stats) for feature, stats in sorted(found.items())}


def _parameters(path: Path) -> int:
    """Values in the weights file, from its header."""
    total = 0
    for entry in read_header(path).values():
        count = 1
        for size in entry.get("shape", []):
            count *= int(size)
        total += count
    return total


def provenance(train: dict[str, Any], config: dict[str, Any]) -> dict[str, Any]:
    """Training facts from ``train_config.json``: dataset, episodes, steps, seed, lerobot version."""
    dataset = train.get("dataset") or {}
    episodes = dataset.get("episodes")
    return {
        "trainer": "lerobot",
        "lerobot_version": train.get("lerobot_version") or config.get("lerobot_version"),
        "step": train.get("steps"),
        "seed": train.get("seed"),
        "training_episodes": sorted(int(e) for e in episodes) if isinstance(episodes, list) else None,
        "dataset": {"repo_id": dataset.get("repo_id"), "root": dataset.get("root")},
        "device": config.get("device"),
    }
