"""Offline evaluation of a checkpoint on held-out episodes, next to a trivial predictor.

The trivial predictor holds the last action for the whole chunk and repeats the current
touch for every future frame; a model that does not beat it has learned nothing useful.
By default only episodes the checkpoint did not train on are used (``heldout``).

Every window (every frame of every episode) goes through the model in batches. Episodes
are read in groups of at most ``GROUP_FRAMES`` frames by a background thread while the
model works on the previous group, so memory stays bounded and reading overlaps compute.
Latency is measured apart, one window at a time as on the robot, against the 10 Hz budget:
up to ``latency_samples`` windows, fewer (at least 8) if that would take more than a tenth
of the batched pass or half a second, whichever is more.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch

from app.offline.checkpoints import LoadedCheckpoint, load_checkpoint
from app.offline.datasets import open_dataset
from app.offline.device import torch_device
from app.offline.errors import IncompatibleDatasetError
from app.offline.heldout import Selection, choose_episodes
from app.offline.metrics import ErrorTotals, percentile_summary
from app.offline.records import DatasetRecord, require
from app.offline.spec import CameraSpec, IOSpec
from app.offline.windows import FrameTable, window_batch

Progress = Callable[[float], None]
BUDGET_MS = 100.0  # the 10 Hz control loop
GROUP_FRAMES, MIN_GROUP_FRAMES = 20_000, 512
INPUTS = ("state", "images", "tactile")
WARMUP = 3
MIN_LATENCY_SAMPLES = 8
LATENCY_SHARE = 0.1  # of the time spent on the batched windows


@dataclass
class _Results:
    """What the window passes accumulate: error sums, traces, frames per episode."""

    model: ErrorTotals
    trivial: ErrorTotals
    traces: list[dict[str, Any]] = field(default_factory=list)
    frames: list[int] = field(default_factory=list)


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
    target = torch_device(device)  # auto: CUDA, else MPS, else the CPU; one this host lacks is refused
    loaded = load_checkpoint(checkpoint)
    source = open_dataset(dataset)
    spec, warnings = bind_spec(loaded.spec, source.record)
    selection = choose_episodes(source, loaded.provenance, episodes, allow_training_episodes)
    report(0.05)
    model = loaded.model.to(target)
    touch = spec.uses_touch or spec.tactile_future > 0
    require(source.record, cameras=spec.camera_names, tactile=touch)
    scale = loaded.normalization.scale("action")
    count = len(selection.episodes)
    future = spec.tactile_future > 0
    results = _Results(*(ErrorTotals(count, spec, scale, future) for _ in range(2)))
    seconds = {"prepare": time.perf_counter() - started}
    stream = _Stream(model, loaded, source, spec, target, batch_size, trace_points, report)
    last_table = stream.run(selection.episodes, results)
    seconds["windows"] = time.perf_counter() - started - seconds["prepare"]
    budget = max(0.5, LATENCY_SHARE * seconds["windows"])
    latency = measure_latency(model, last_table, spec, target, latency_samples, budget)
    latency.update(device=str(target), threads=torch.get_num_threads())
    seconds["total"] = time.perf_counter() - started
    result = _report(loaded, source.record, selection, results, latency, seconds, batch_size)
    if not loaded.provenance.get("training_episodes"):
        warnings.append("the checkpoint does not record its training episodes; none were left out")
    result.update(allow_training_episodes=allow_training_episodes, warnings=warnings)
    report(1.0)
    return result


@dataclass
class _Stream:
    """Evaluates groups of episodes while a background thread reads the next group."""

    model: torch.nn.Module
    loaded: LoadedCheckpoint
    source: Any
    spec: IOSpec
    device: torch.device
    batch_size: int
    trace_points: int
    report: Progress

    def run(self, episodes: list[int], results: _Results) -> FrameTable:
        """All groups in order; returns the last group's table (for latency sampling)."""
        self.total = sum(self.source.record.lengths[e] for e in episodes)
        # At least four groups, so that reading overlaps computing even on small datasets.
        limit = min(GROUP_FRAMES, max(MIN_GROUP_FRAMES, -(-self.total // 4)))
        groups = episode_groups(episodes, self.source.record.lengths, limit)
        self.done, offset = 0, 0
        with ThreadPoolExecutor(max_workers=1) as pool:
            pending = pool.submit(self._load, groups[0])
            for i, group in enumerate(groups):
                table = pending.result()
                if i + 1 < len(groups):
                    pending = pool.submit(self._load, groups[i + 1])
                self._evaluate(table, results, offset)
                offset += len(group)
        return table

    def _load(self, group: list[int]) -> FrameTable:
        """Read and normalise one group of episodes."""
        touch = self.spec.uses_touch or self.spec.tactile_future > 0
        frames = self.source.load(group, self.spec.camera_names, tactile=touch)
        return FrameTable.build(frames, self.loaded.normalization, self.spec.camera_names, touch)

    def _evaluate(self, table: FrameTable, results: _Results, offset: int) -> None:
        """Every window of one table through the model and the trivial predictor."""
        spec = self.spec
        first_action = torch.zeros(len(table), spec.action_dim)
        first_touch = (
            torch.zeros(len(table), spec.tactile_dim) if results.model.tactile is not None else None
        )
        with torch.inference_mode():
            for lo in range(0, len(table), self.batch_size):
                frames = torch.arange(lo, min(lo + self.batch_size, len(table)))
                batch = window_batch(table, frames, spec)
                output = self.model({k: batch[k].to(self.device) for k in INPUTS if k in batch})
                episode = table.episode[frames] + offset
                first_action[frames] = _add_actions(results, output, batch, episode)
                if first_touch is not None and output.future_tactile is not None:
                    first_touch[frames] = _add_touch(results, output, batch, episode)
                self.done += len(frames)
                self.report(0.05 + 0.9 * self.done / self.total)
        results.frames.extend(torch.bincount(table.episode).tolist())
        results.traces.extend(
            _traces(
                table, first_action, first_touch, self.loaded, self.source.record, self.trace_points
            )
        )


def _add_actions(
    results: _Results, output: Any, batch: dict[str, torch.Tensor], episode: torch.Tensor
) -> torch.Tensor:
    """Action errors of model and trivial predictor; returns the model's first chunk step."""
    actions = output.actions.float().cpu()
    results.model.add_actions(actions, batch["action"], batch["action_valid"], episode)
    held = batch["previous_action"][:, None].expand_as(batch["action"])
    results.trivial.add_actions(held, batch["action"], batch["action_valid"], episode)
    return actions[:, 0]


def _add_touch(
    results: _Results, output: Any, batch: dict[str, torch.Tensor], episode: torch.Tensor
) -> torch.Tensor:
    """Future-touch errors of model and trivial predictor; returns the model's next frame."""
    future = output.future_tactile.float().cpu()
    args = (batch["future_tactile"], batch["tactile_valid"], episode)
    results.model.add_tactile(future, *args)
    repeat = batch["current_tactile"][:, None].expand_as(batch["future_tactile"])
    results.trivial.add_tactile(repeat, *args)
    return future[:, 0]


def episode_groups(episodes: list[int], lengths: dict[int, int], limit: int) -> list[list[int]]:
    """Consecutive runs of episodes with at most ``limit`` frames each (one episode at least)."""
    groups: list[list[int]] = [[]]
    frames = 0
    for episode in episodes:
        if groups[-1] and frames + lengths[episode] > limit:
            groups.append([])
            frames = 0
        groups[-1].append(episode)
        frames += lengths[episode]
    return groups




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
        if len(record.cameras) < len(cameras):
            raise IncompatibleDatasetError(
                f"the checkpoint reads {len(cameras)} cameras, "
                f"the dataset has {len(record.cameras)}"
            )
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


def measure_latency(
    model: torch.nn.Module,
    table: FrameTable,
    spec: IOSpec,
    device: torch.device,
    samples: int,
    budget_s: float = float("inf"),
) -> dict[str, Any]:
    """Milliseconds per action chunk, one window at a time (gather, transfer, forward).

    Stops early, after at least ``MIN_LATENCY_SAMPLES``, once ``budget_s`` seconds are spent,
    so that a slow machine does not spend most of an evaluation on this.
    """
    picks = np.linspace(0, len(table) - 1, max(samples, 1) + WARMUP).astype(int)
    times: list[float] = []
    started = time.perf_counter()
    with torch.inference_mode():
        for i, frame in enumerate(picks):
            began = time.perf_counter()
            batch = window_batch(table, torch.tensor([int(frame)]), spec)
            output = model({k: batch[k].to(device) for k in INPUTS if k in batch})
            output.actions.cpu()
            if i >= WARMUP:  # the first passes warm up caches and allocators
                times.append((time.perf_counter() - began) * 1000.0)
            spent = time.perf_counter() - started
            if len(times) >= MIN_LATENCY_SAMPLES and spent > budget_s:
                break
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


def _report(
    loaded: LoadedCheckpoint,
    record: DatasetRecord,
    selection: Selection,
    results: _Results,
    latency: dict[str, Any],
    seconds: dict[str, float],
    batch_size: int,
) -> dict[str, Any]:
    """The report's JSON object (``metrics`` documents the metrics)."""
    windows = sum(results.frames)
    per_episode = [
        {"episode": e, "frames": n, "metrics": m, "trivial": t}
        for e, n, m, t in zip(
            selection.episodes,
            results.frames,
            results.model.per_episode(),
            results.trivial.per_episode(),
            strict=True,
        )
    ]
    return {
        "evaluated_at": datetime.now(UTC).isoformat(),
        "checkpoint": _checkpoint_summary(loaded),
        "dataset": {k: v for k, v in record.to_dict().items() if k != "lengths"},
        "episodes": selection.episodes,
        "excluded_training_episodes": selection.excluded,
        "training_overlap": selection.overlap,
        "normalization": "z-score: (x - mean) / max(std, std_floor), training statistics",
        "metrics": results.model.summary(),
        "trivial": results.trivial.summary(),
        "per_episode": per_episode,
        "latency_ms": latency,
        "throughput": {
            "episodes_per_s": len(selection.episodes) / seconds["total"],
            "chunks_per_s": windows / seconds["total"],
            "windows": windows,
            "batch_size": batch_size,
            "seconds": seconds,
        },
        "traces": results.traces,
    }


def _traces(
    table: FrameTable,
    first_action: torch.Tensor,
    first_touch: torch.Tensor | None,
    loaded: LoadedCheckpoint,
    record: DatasetRecord,
    points: int,
) -> list[dict[str, Any]]:
    """Recorded vs predicted (first chunk step, next touch frame) per episode, raw units."""
    norm = loaded.normalization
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
                "predicted": _rounded(norm.unnormalize("action", first_action[picks].numpy())),
            },
        }
        if first_touch is not None and table.tactile is not None:
            following = np.minimum(picks + 1, rows[-1])
            trace["tactile"] = {
                "recorded": _rounded(norm.unnormalize("tactile", table.tactile[following].numpy())),
                "predicted": _rounded(norm.unnormalize("tactile", first_touch[picks].numpy())),
            }
        traces.append(trace)
    return traces


def _rounded(values: np.ndarray) -> list[list[float]]:
    """Four decimals keep traces small and still plot smoothly."""
    return np.round(values.astype(np.float64), 4).tolist()
