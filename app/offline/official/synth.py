"""Official-layout files for tests and trials: checkpoints, stats, episodes.

``save_vitacformer`` writes what ``imitate_episodes.py`` writes into a run directory
(``policy_best.ckpt`` as format_version 2 or 3, ``dataset_stats.pkl``, ``normalize.pkl``);
``save_act`` what tonyzhaozh/act writes (raw state dict + ``dataset_stats.pkl``). Weights come
from ``seeded_state`` so that two programs can build identical ones from the same key list.
"""

from __future__ import annotations

import hashlib
import pickle
from collections.abc import Mapping
from pathlib import Path

import cv2
import h5py
import numpy as np
import torch

from app.offline.official.inference import CAMERA_PREPROCESS, TACTILE_SENSORS
from app.offline.official.stats import (
    ACTION_KEYS,
    ACTION_REL_KEYS,
    GROUP_SIZES,
    STATE_KEYS,
    TACTILE_KEY,
    TACTILE_NEXT_KEY,
)


def seeded_state(shapes: Mapping[str, tuple[int, ...]], seed: int) -> dict[str, torch.Tensor]:
    """Deterministic weights (numpy PCG64, keys in sorted order), scaled so activations stay O(1).

    Matrices: N(0, 1/fan_in); norm weights 1 + N(0, 0.1²); variances 1 + |N(0, 0.1²)|; others N(0, 0.1²).
    """
    rng = np.random.default_rng(seed)
    state = {}
    for key in sorted(shapes):
        shape = tuple(shapes[key])
        draw = rng.standard_normal(shape).astype(np.float32)
        if len(shape) > 1:
            value = draw / np.sqrt(np.prod(shape[1:]))
        elif key.endswith("running_var"):
            value = 1 + 0.1 * np.abs(draw)
        elif key.endswith("weight") and ("norm" in key or ".bn" in key or "downsample.1" in key):
            value = 1 + 0.1 * draw
        else:
            value = 0.1 * draw
        state[key] = torch.from_numpy(np.asarray(value, dtype=np.float32))
    return state


def _sha(path: Path) -> str:
    """sha256 of a file."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def vitacformer_stats(seed: int = 0, tactile_dim: int = 120) -> dict[str, dict[str, np.ndarray]]:
    """Plausible official statistics for every key the model reads or writes."""
    rng = np.random.default_rng(seed)
    sizes = {**dict(zip(STATE_KEYS, GROUP_SIZES, strict=True)), **dict(zip(ACTION_REL_KEYS, GROUP_SIZES, strict=True))}
    sizes.update(dict(zip(ACTION_KEYS, GROUP_SIZES, strict=True)))
    sizes[TACTILE_KEY] = sizes[TACTILE_NEXT_KEY] = tactile_dim
    stats = {}
    for key, size in sizes.items():
        mean = rng.normal(0, 0.3, size).astype(np.float32)
        std = rng.uniform(0.05, 0.5, size).astype(np.float32)
        stats[key] = {"mean": mean, "std": std, "min": mean - 3 * std, "max": mean + 3 * std}
    return stats


def save_vitacformer(
    run_dir: Path,
    state: Mapping[str, torch.Tensor],
    policy_config: dict,
    *,
    version: int = 3,
    stats: dict | None = None,
    extra: dict | None = None,
) -> Path:
    """A run directory as the official trainer leaves it; returns ``policy_best.ckpt``."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "dataset_stats.pkl").write_bytes(pickle.dumps(stats or vitacformer_stats()))
    # The official normalize.pkl pickles its LinearNormalizer module; vitaceval never opens it.
    (run_dir / "normalize.pkl").write_bytes(pickle.dumps({"opaque": "never unpickled by vitaceval"}))
    model = {k if k.startswith("model.") else f"model.{k}": v for k, v in state.items()}
    checkpoint = {
        "format_version": version,
        "model": model,
        "policy_config": policy_config,
        "epoch": 0,
        "selection": "last",
        **(extra or {}),
    }
    if version == 3:
        checkpoint["normalization"] = {
            "version": 1,
            "dataset_stats": {"filename": "dataset_stats.pkl", "sha256": _sha(run_dir / "dataset_stats.pkl")},
            "normalizer": {"filename": "normalize.pkl", "sha256": _sha(run_dir / "normalize.pkl")},
        }
    path = run_dir / "policy_best.ckpt"
    torch.save(checkpoint, path)
    return path


def save_act(run_dir: Path, state: Mapping[str, torch.Tensor], state_dim: int = 14) -> Path:
    """tonyzhaozh/act's ``policy_best.ckpt`` (raw state dict) and ``dataset_stats.pkl``."""
    run_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(1)
    stats = {
        "qpos_mean": rng.normal(0, 0.3, state_dim).astype(np.float32),
        "qpos_std": rng.uniform(0.05, 0.5, state_dim).astype(np.float32),
        "action_mean": rng.normal(0, 0.3, state_dim).astype(np.float32),
        "action_std": rng.uniform(0.05, 0.5, state_dim).astype(np.float32),
    }
    (run_dir / "dataset_stats.pkl").write_bytes(pickle.dumps(stats))
    path = run_dir / "policy_best.ckpt"
    torch.save({k if k.startswith("model.") else f"model.{k}": v for k, v in state.items()}, path)
    return path


def _smooth_image(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A smooth colour image (compresses small as JPEG)."""
    coarse = rng.integers(0, 255, (6, 8, 3)).astype(np.uint8)
    return cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)


def write_vitacformer_episode(path: Path, frames: int = 24, seed: int = 0) -> Path:
    """One episode in the official ViTacFormer layout (identity aligned indices, JPEG cameras)."""
    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as file:
        for keys in (STATE_KEYS, ACTION_KEYS):
            for key, size in zip(keys, GROUP_SIZES, strict=True):
                file[key] = np.cumsum(rng.normal(0, 0.05, (frames, size)), 0).astype(np.float32)
                file[key.rsplit("/", 1)[0] + "/aligned_index"] = np.arange(frames)
        for key in TACTILE_SENSORS:
            file[key] = rng.normal(0, 1, (frames, 3)).astype(np.float32)
        encoded = h5py.vlen_dtype(np.uint8)
        for name, (crop, _flip, _size) in CAMERA_PREPROCESS.items():
            height, width = (600, 700) if crop else (240, 320)
            data = file.create_dataset(name, (frames,), dtype=encoded)
            for t in range(frames):
                data[t] = np.frombuffer(
                    cv2.imencode(".jpg", _smooth_image(rng, height, width), [cv2.IMWRITE_JPEG_QUALITY, 70])[
                        1
                    ].tobytes(),
                    np.uint8,
                )
    return path


def write_act_episode(
    path: Path,
    cameras: tuple[str, ...] = ("top",),
    frames: int = 24,
    seed: int = 0,
    tactile: bool = False,
    size: tuple[int, int] = (96, 128),
) -> Path:
    """One ``episode_N.hdf5`` in tonyzhaozh/act's layout."""
    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as file:
        file["/observations/qpos"] = rng.normal(0, 0.3, (frames, 14))
        file["/observations/qvel"] = rng.normal(0, 0.1, (frames, 14))
        file["/action"] = rng.normal(0, 0.3, (frames, 14))
        for cam in cameras:
            images = np.stack([_smooth_image(rng, *size) for _ in range(frames)])
            file.create_dataset(f"/observations/images/{cam}", data=images, compression="gzip")
        if tactile:
            file["/observations/tactile"] = rng.normal(0, 1, (frames, 60)).astype(np.float32)
    return path
