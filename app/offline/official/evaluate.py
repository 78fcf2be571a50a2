"""``predict`` and ``evaluate`` for official checkpoints: one code path for both.

Metrics per frame t (frames 0, s, 2s, … with stride s):
- chunk L1 = mean |a_t[i] - y_t[i]| over the chunk's steps inside the episode;
- temporal ensembling (ACT's, k = 0.01): â_t = Σ_j w_j a_{t_j}[t - t_j] / Σ_j w_j over the
  chunks predicted at evaluated frames t_j ≤ t with t - t_j < chunk, oldest first,
  w_j = exp(-k j); its L1 against y_t[0];
- query frequency q = s: each chunk executed open-loop for q steps, L1 over its first q steps.
- future tactile (ViTacFormer with touch): L1 between the predicted next 18 tactile frames and
  the dataset's, both normalised with the official ``…/next`` statistics.
Each beside holding still: joint targets = the current state; touch = the current touch repeated.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.offline.device import torch_device
from app.offline.files import load_torch_file
from app.offline.official import episodes as ep
from app.offline.official.formats import OfficialCheckpoint, load_official, recognise
from app.offline.official.inference import Prediction, predict_frames

ENSEMBLE_K = 0.01
CPU_STRIDE = 10


def open_official(path: Path, device: str = "auto") -> OfficialCheckpoint | None:
    """The official checkpoint at ``path`` (a file, or a run directory's policy_best.ckpt), or None."""
    if path.is_dir():
        candidates = [path / "policy_best.ckpt"] + sorted(path.glob("*.ckpt"))
        path = next((p for p in candidates if p.is_file()), path)
    if not path.is_file() or path.suffix not in (".ckpt", ".pth", ".pt"):
        return None
    target = torch_device(device)  # auto: a Ray job that asked for a GPU got one
    obj = load_torch_file(path)
    if not recognise(obj):
        return None
    ckpt = load_official(path, obj)
    ckpt.policy.to(target)
    return ckpt


def _bind_cameras(ckpt: OfficialCheckpoint, episode: Path) -> None:
    """An ACT file does not name its cameras: take the episode's, and say so."""
    if ckpt.config.family == "act" and not ckpt.config.camera_names:
        names = tuple(ep.act_cameras(episode))
        ckpt.config = dataclasses.replace(ckpt.config, camera_names=names)
        ckpt.policy.model.cfg = ckpt.config
        ckpt.assumed.append(
            f"camera_names {list(names)} (the episode's order; put policy_config.camera_names in config.json)"
        )


def predict(ckpt: OfficialCheckpoint, dataset: Path, episode: int, frame: int) -> dict[str, Any]:
    """The action chunk (absolute joint targets) and predicted tactile for one frame."""
    path = ep.resolve_episode(dataset, episode, ckpt.config.family)
    _bind_cameras(ckpt, path)
    out = predict_frames(ckpt, path, [frame], batch_size=1)
    return {
        "actions": out.actions[0].tolist(),
        "tactile": None if out.tactile is None else out.tactile[0].tolist(),
        "checkpoint": {"format": ckpt.format, "sha256": ckpt.sha256},
        "episode": str(path),
        "frame": frame,
        "assumed": ckpt.assumed,
    }


def chunk_l1(pred: Prediction, valid: np.ndarray, steps: int | None = None) -> float:
    """Mean absolute error over chunk steps inside the episode (the first ``steps`` if given)."""
    err = np.abs(pred.actions - pred.truth).mean(-1)
    mask = valid if steps is None else valid[:, :steps]
    err = err if steps is None else err[:, :steps]
    return float((err * mask).sum() / max(mask.sum(), 1))


def ensembled_l1(pred: Prediction) -> float:
    """L1 of ACT's temporal ensembling at each evaluated frame (see module docstring)."""
    frames, chunk = np.array(pred.frames), pred.actions.shape[1]
    errors = []
    for row, t in enumerate(frames):
        sources = [j for j, f in enumerate(frames) if f <= t and t - f < chunk]
        weights = np.exp(-ENSEMBLE_K * np.arange(len(sources)))
        stacked = np.stack([pred.actions[j, t - frames[j]] for j in sources])
        action = (stacked * weights[:, None]).sum(0) / weights.sum()
        errors.append(np.abs(action - pred.truth[row, 0]).mean())
    return float(np.mean(errors))


def _valid_steps(frames: list[int], chunk: int, length: int) -> np.ndarray:
    """True where a chunk step falls inside the episode."""
    return (np.array(frames)[:, None] + np.arange(chunk)[None, :]) < length


def hold_still(pred: Prediction) -> Prediction:
    """The trivial predictor: every chunk step targets the current joint state."""
    held = np.repeat(pred.reference[:, None, :], pred.truth.shape[1], axis=1)
    return Prediction(pred.frames, held, None, pred.truth, pred.reference, pred.seconds_per_window)


def _episode_row(
    ckpt: OfficialCheckpoint, dataset: Path, episode: int, stride: int, batch_size: int
) -> tuple[dict, list[float]]:
    """Metrics of one episode, and the seconds each window took."""
    path = ep.resolve_episode(dataset, episode, ckpt.config.family)
    _bind_cameras(ckpt, path)
    length = ep.frame_count(path, ckpt.config.family)
    frames = list(range(0, length, stride))
    pred = predict_frames(ckpt, path, frames, batch_size)
    valid = _valid_steps(frames, pred.actions.shape[1], length)
    row = {"episode": episode, "frames": len(frames)}
    for prefix, p in (("", pred), ("trivial_", hold_still(pred))):
        row[f"{prefix}action_l1_joint"] = chunk_l1(p, valid)
        row[f"{prefix}temporal_ensemble_l1"] = ensembled_l1(p)
        row[f"{prefix}query_frequency_l1"] = chunk_l1(p, valid, stride)
    if pred.tactile_l1 is not None:
        row["tactile_l1"], row["trivial_tactile_l1"] = float(pred.tactile_l1.mean()), float(pred.tactile_hold_l1.mean())
    return row, pred.seconds_per_window


METRICS = ("action_l1_joint", "temporal_ensemble_l1", "query_frequency_l1")


def evaluate(
    ckpt: OfficialCheckpoint, dataset: Path, episodes: list[int], stride: int = CPU_STRIDE, batch_size: int = 8
) -> dict[str, Any]:
    """Raw chunk L1, temporal-ensembling L1 and query-frequency L1 over episodes, beside holding still."""
    started, rows, seconds = time.perf_counter(), [], []
    for episode in episodes:
        row, took = _episode_row(ckpt, dataset, episode, stride, batch_size)
        rows.append(row)
        seconds += took
    elapsed = time.perf_counter() - started
    weights = np.array([r["frames"] for r in rows], dtype=float)

    def mean(key: str) -> float:
        return float(np.average([r[key] for r in rows], weights=weights))

    def spread(key: str) -> float:
        return float(np.std([r[key] for r in rows]))

    names = METRICS + (("tactile_l1",) if "tactile_l1" in rows[0] else ())
    metrics = {k: mean(k) for k in names} | {f"{k}_std": spread(k) for k in names}
    return {
        "checkpoint": {"format": ckpt.format, "sha256": ckpt.sha256, "path": str(ckpt.path)},
        "source_format": ckpt.format,
        "model": ckpt.config.to_dict(),
        "episodes": [r["episode"] for r in rows],
        "per_episode": rows,
        "stride": stride,
        "query_frequency": stride,
        "ensemble_k": ENSEMBLE_K,
        "metrics": metrics,
        "trivial": {k: mean(f"trivial_{k}") for k in names},
        "latency_ms": {
            "p50": float(np.percentile(seconds, 50) * 1000),
            "p95": float(np.percentile(seconds, 95) * 1000),
            "device": str(next(ckpt.policy.parameters()).device),
            "batch_size": batch_size,
        },
        "throughput": {
            "windows": len(seconds),
            "windows_per_s": len(seconds) / elapsed,
            "episodes_per_s": len(rows) / elapsed,
        },
        "assumed": ckpt.assumed,
    }


def evaluate_official(
    checkpoint: Path, dataset: Path, episodes: list[int] | None, stride: int | None, batch_size: int,
    device: str = "auto",
) -> dict[str, Any] | None:
    """The evaluation report when the checkpoint is an official one, else None (every episode
    when none are named: the official files do not record a split)."""
    ckpt = open_official(checkpoint, device)
    if ckpt is None:
        return None
    if episodes is None:
        if ckpt.config.family == "act":
            episodes = sorted(ep.act_episodes(dataset))
        else:
            episodes = list(range(len(ep.vitacformer_episodes(dataset))))
    return evaluate(ckpt, dataset, episodes, stride or CPU_STRIDE, min(batch_size, 16))
