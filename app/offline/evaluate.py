"""Offline evaluation of a checkpoint on held-out episodes, next to a trivial predictor.

The trivial predictor holds the last action for the whole chunk and repeats the current
touch for every future frame; a model that does not beat it has learned nothing useful.
By default only episodes the checkpoint did not train on are used (from its provenance:
episode indices, and the content hash of each training episode, which also catches a
training episode inside another copy of the data).

Windows are evaluated in batches (every frame of every episode); latency is measured
separately, one window at a time as on the robot, against the 10 Hz (100 ms) budget.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch

from app.offline.checkpoints import LoadedCheckpoint, load_checkpoint
from app.offline.datasets import DatasetRecord, Episode, open_dataset
from app.offline.errors import EvaluationError, IncompatibleDatasetError, TrainingEpisodesError
from app.offline.metrics import ErrorTotals, percentile_summary
from app.offline.spec import CameraSpec, IOSpec
from app.offline.windows import FrameTable, window_batch

Progress = Callable[[float], None]
BUDGET_MS = 100.0  # the 10 Hz control loop
INPUTS = ("state", "images", "tactile")
WARMUP = 3


@dataclass
class _Prepared:
    """A checkpoint and the frames it will be evaluated on."""

    loaded: LoadedCheckpoint
    record: DatasetRecord
    spec: IOSpec
    table: FrameTable
    excluded: list[int]
    warnings: list[str]


def run_evaluation(
    checkpoint: str | Path,
    dataset: str | Path,
    episodes: list[int] | None = None,
    allow_training_episodes: bool = False,
    progress: Progress | None = None,
    *,
    batch_size: int = 256,
    latency_samples: int = 32,
    trace_points: int = 100,
    device: str = "auto",
) -> dict[str, Any]:
    """Evaluate ``checkpoint`` on ``dataset``; returns the JSON-ready report."""
    started = time.perf_counter()
    report = progress or (lambda fraction: None)
    prepared = _prepare(checkpoint, dataset, episodes, allow_training_episodes, report)
    seconds = {"load": time.perf_counter() - started}
    report(0.15)
    target = _device(device)
    model = prepared.loaded.model.to(target)
    passes = _evaluate_windows(model, prepared, batch_size, target, report)
    seconds["forward"] = time.perf_counter() - started - seconds["load"]
    latency = measure_latency(model, prepared.table, prepared.spec, target, latency_samples)
    report(0.97)
    traces = _traces(prepared, passes, trace_points)
    seconds["total"] = time.perf_counter() - started
    result = _report(prepared, passes, latency, traces, seconds, batch_size)
    result["allow_training_episodes"] = allow_training_episodes
    result["latency_ms"].update(device=str(target), threads=torch.get_num_threads())
    report(1.0)
    return result


def _prepare(
    checkpoint: str | Path,
    dataset: str | Path,
    episodes: list[int] | None,
    allow: bool,
    report: Progress,
) -> _Prepared:
    """Load and check the checkpoint, choose and load the episodes, build the frame table."""
    loaded = load_checkpoint(checkpoint)
    source = open_dataset(dataset)
    spec, warnings = bind_spec(loaded.spec, source.record)
    report(0.05)
    touch = spec.uses_touch or spec.tactile_future > 0
    chosen, excluded = select_episodes(source.record, loaded.provenance, episodes, allow)
    frames = source.load(chosen, spec.camera_names, tactile=touch)
    frames, by_content = _drop_trained_content(
        frames, loaded.provenance, explicit=episodes is not None, allow=allow
    )
    table = FrameTable.build(frames, loaded.normalization, spec.camera_names, touch)
    return _Prepared(loaded, source.record, spec, table, sorted(excluded + by_content), warnings)


def _report(
    prepared: _Prepared,
    passes: dict[str, Any],
    latency: dict[str, Any],
    traces: list[dict[str, Any]],
    seconds: dict[str, float],
    batch_size: int,
) -> dict[str, Any]:
    """The report's JSON object (see the module docstring of ``metrics`` for the metrics)."""
    table, record = prepared.table, prepared.record
    return {
        "evaluated_at": datetime.now(UTC).isoformat(),
        "checkpoint": _checkpoint_summary(prepared.loaded),
        "dataset": {k: v for k, v in record.to_dict().items() if k != "lengths"},
        "episodes": table.episodes,
        "excluded_training_episodes": prepared.excluded,
        "training_overlap": _overlap(table.episodes, prepared.loaded.provenance, record),
        "normalization": "z-score: (x - mean) / max(std, std_floor), training statistics",
        "metrics": passes["model"].summary(),
        "trivial": passes["trivial"].summary(),
        "per_episode": _per_episode(table, passes),
        "latency_ms": latency,
        "throughput": {
            "episodes_per_s": len(table.episodes) / seconds["total"],
            "chunks_per_s": len(table) / seconds["total"],
            "windows": len(table),
            "batch_size": batch_size,
            "seconds": seconds,
        },
        "traces": traces,
        "warnings": prepared.warnings,
    }


def _device(name: str) -> torch.device:
    """``auto`` picks CUDA when present, else the CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def bind_spec(spec: IOSpec, record: DatasetRecord) -> tuple[IOSpec, list[str]]:
    """Check the data against the I/O spec; bind unnamed cameras to the dataset's, in order."""
    problems = [
        f"{name} has {found} values per frame, the checkpoint expects {wanted}"
        for name, found, wanted in (
            ("observation.state", record.state_dim, spec.state_dim),
            ("action", record.action_dim, spec.action_dim),
        )
        if found != wanted
    ]
    if spec.uses_touch and record.tactile_dim and record.tactile_dim != spec.tactile_dim:
        problems.append(
            f"observation.tactile has {record.tactile_dim} values per frame, "
            f"the checkpoint expects {spec.tactile_dim}"
        )
    warnings: list[str] = []
    cameras = list(spec.cameras)
    if all(c.height == 0 for c in cameras) and not set(spec.camera_names) & set(record.cameras):
        names = sorted(record.cameras)[: len(cameras)]
        warnings.append(f"checkpoint does not name its cameras; using {names} in that order")
        cameras = [CameraSpec(n, 0, 0) for n in names]
    bound = []
    for camera in cameras:
        shape = record.cameras.get(camera.name)
        if shape and camera.height and list(shape[:2]) != [camera.height, camera.width]:
            problems.append(
                f"camera {camera.name} is {shape[0]}x{shape[1]}, "
                f"the checkpoint expects {camera.height}x{camera.width}"
            )
        bound.append(replace(camera, height=shape[0], width=shape[1]) if shape else camera)
    if problems:
        raise IncompatibleDatasetError("; ".join(problems))
    return replace(spec, cameras=tuple(bound)), warnings


def _trained_indices(provenance: dict[str, Any], record: DatasetRecord) -> set[int]:
    """Training episode indices that refer to this dataset.

    Indices count when the checkpoint recorded no dataset hash, or recorded no per-episode
    hashes (then indices are all we have), or recorded this very dataset.
    """
    indices = {int(e) for e in provenance.get("training_episodes") or []}
    recorded = (provenance.get("dataset") or {}).get("content_hash")
    has_hashes = bool(provenance.get("training_episode_hashes"))
    if recorded and has_hashes and recorded != record.content_hash:
        return set()
    return indices


def select_episodes(
    record: DatasetRecord,
    provenance: dict[str, Any],
    episodes: list[int] | None,
    allow: bool,
) -> tuple[list[int], list[int]]:
    """(episodes to evaluate, training episodes left out): refuse training episodes unless allowed.

    Default: every episode not trained on. Given episodes must exist and, unless allowed,
    include no training episode.
    """
    trained = _trained_indices(provenance, record)
    if episodes is None:
        chosen = [e for e in record.episodes if allow or e not in trained]
        if not chosen:
            raise TrainingEpisodesError(
                "every episode of this dataset was used to train the checkpoint; pass "
                "--episodes with --allow-training-episodes to evaluate on them anyway"
            )
        return chosen, [] if allow else sorted(trained & set(record.episodes))
    unknown = sorted(set(episodes) - set(record.episodes))
    if unknown:
        raise EvaluationError(
            f"episodes {unknown} are not in the dataset (it has {record.episodes})"
        )
    if not allow and (overlap := sorted(trained & set(episodes))):
        raise TrainingEpisodesError(
            f"episodes {overlap} were used to train this checkpoint; evaluate held-out episodes "
            "or pass --allow-training-episodes"
        )
    return list(dict.fromkeys(episodes)), []


def _drop_trained_content(
    episodes: list[Episode], provenance: dict[str, Any], *, explicit: bool, allow: bool
) -> tuple[list[Episode], list[int]]:
    """Catch training episodes by content (same values, any index or copy of the data)."""
    hashes = set((provenance.get("training_episode_hashes") or {}).values())
    if allow or not hashes:
        return episodes, []
    same = [e.index for e in episodes if e.content_hash() in hashes]
    if same and explicit:
        raise TrainingEpisodesError(
            f"episodes {same} have the same content as episodes this checkpoint was trained on; "
            "pass --allow-training-episodes to evaluate on them anyway"
        )
    kept = [e for e in episodes if e.index not in same]
    if not kept:
        raise TrainingEpisodesError("every chosen episode was used to train the checkpoint")
    return kept, same


def _overlap(evaluated: list[int], provenance: dict[str, Any], record: DatasetRecord) -> list[int]:
    """Evaluated episodes the checkpoint trained on (only non-empty when that was allowed)."""
    return sorted(set(evaluated) & _trained_indices(provenance, record))


def _evaluate_windows(
    model: torch.nn.Module,
    prepared: _Prepared,
    batch_size: int,
    device: torch.device,
    report: Progress,
) -> dict[str, Any]:
    """Every window through the model in batches; errors of model and trivial predictor."""
    table, spec, norm = prepared.table, prepared.spec, prepared.loaded.normalization
    has_touch = spec.tactile_future > 0 and table.tactile is not None
    scale = norm.scale("action")
    totals = {
        n: ErrorTotals(len(table.episodes), spec, scale, has_touch) for n in ("model", "trivial")
    }
    first_action = torch.zeros(len(table), spec.action_dim)
    first_touch = torch.zeros(len(table), spec.tactile_dim) if has_touch else None
    with torch.inference_mode():
        for lo in range(0, len(table), batch_size):
            frames = torch.arange(lo, min(lo + batch_size, len(table)))
            batch = window_batch(table, frames, spec)
            output = model({k: batch[k].to(device) for k in INPUTS if k in batch})
            actions = output.actions.float().cpu()
            episode = table.episode[frames]
            totals["model"].add_actions(actions, batch["action"], batch["action_valid"], episode)
            held = batch["previous_action"][:, None].expand_as(batch["action"])
            totals["trivial"].add_actions(held, batch["action"], batch["action_valid"], episode)
            first_action[frames] = actions[:, 0]
            if has_touch and output.future_tactile is not None:
                future = output.future_tactile.float().cpu()
                args = (batch["future_tactile"], batch["tactile_valid"], episode)
                totals["model"].add_tactile(future, *args)
                repeat = batch["current_tactile"][:, None].expand_as(batch["future_tactile"])
                totals["trivial"].add_tactile(repeat, *args)
                first_touch[frames] = future[:, 0]  # type: ignore[index]
            report(0.15 + 0.8 * frames[-1].item() / len(table))
    return {**totals, "first_action": first_action, "first_touch": first_touch}


def measure_latency(
    model: torch.nn.Module, table: FrameTable, spec: IOSpec, device: torch.device, samples: int
) -> dict[str, Any]:
    """Milliseconds per action chunk, one window at a time (gather, transfer, forward)."""
    picks = np.linspace(0, len(table) - 1, max(samples, 1) + WARMUP).astype(int)
    times = []
    with torch.inference_mode():
        for i, frame in enumerate(picks):
            began = time.perf_counter()
            batch = window_batch(table, torch.tensor([int(frame)]), spec)
            output = model({k: batch[k].to(device) for k in INPUTS if k in batch})
            output.actions.cpu()
            if i >= WARMUP:  # the first passes warm up caches and allocators
                times.append((time.perf_counter() - began) * 1000.0)
    return percentile_summary(times, BUDGET_MS)


def _checkpoint_summary(loaded: LoadedCheckpoint) -> dict[str, Any]:
    """What the report says about the checkpoint."""
    provenance = loaded.provenance
    return {
        "path": str(loaded.path),
        "sha256": loaded.sha256,
        "policy": loaded.policy,
        "source_format": loaded.source_format,
        "step": provenance.get("step"),
        "epoch": provenance.get("epoch"),
        "io_spec": loaded.spec.to_dict(),
        "assumed": loaded.assumed,
    }


def _per_episode(table: FrameTable, passes: dict[str, Any]) -> list[dict[str, Any]]:
    """One entry per evaluated episode with both predictors' metrics."""
    model, trivial = passes["model"].per_episode(), passes["trivial"].per_episode()
    lengths = (
        table.end[table.start.unique(sorted=True)] - table.start.unique(sorted=True)
    ).tolist()
    return [
        {"episode": e, "frames": n, "metrics": m, "trivial": t}
        for e, n, m, t in zip(table.episodes, lengths, model, trivial, strict=True)
    ]


def _traces(prepared: _Prepared, passes: dict[str, Any], points: int) -> list[dict[str, Any]]:
    """Recorded vs predicted (first chunk step, next touch frame) per episode, raw units."""
    table, record, norm = prepared.table, prepared.record, prepared.loaded.normalization
    traces = []
    for position, episode in enumerate(table.episodes):
        rows = torch.nonzero(table.episode == position).flatten().numpy()
        picks = rows[np.unique(np.linspace(0, len(rows) - 1, min(points, len(rows))).astype(int))]
        trace: dict[str, Any] = {
            "episode": episode,
            "frame": (picks - rows[0]).tolist(),
            "action": {
                "names": record.action_names,
                "recorded": _rounded(norm.unnormalize("action", table.action[picks].numpy())),
                "predicted": _rounded(
                    norm.unnormalize("action", passes["first_action"][picks].numpy())
                ),
            },
        }
        if passes["first_touch"] is not None and table.tactile is not None:
            following = np.minimum(picks + 1, rows[-1])
            trace["tactile"] = {
                "recorded": _rounded(norm.unnormalize("tactile", table.tactile[following].numpy())),
                "predicted": _rounded(
                    norm.unnormalize("tactile", passes["first_touch"][picks].numpy())
                ),
            }
        traces.append(trace)
    return traces


def _rounded(values: np.ndarray) -> list[list[float]]:
    """Four decimals keep traces small and still plot smoothly."""
    return np.round(values.astype(np.float64), 4).tolist()
