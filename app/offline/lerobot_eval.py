"""Offline evaluation and ``predict`` of lerobot policies, run by lerobot in its worker environment.

vitaceval reads the dataset (``app.offline.datasets``), checks its features against the
policy's before any compute, and sends frames to the runner one at a time, episode by
episode (``reset`` at each start), as a robot would. The runner answers with the chunk
lerobot predicts at each frame, in raw units. Errors are computed here exactly as for
vitaceval's own checkpoints (``app.offline.metrics``), in units normalised by the policy's
own action statistics (mean, std from its saved postprocessor), next to the trivial
predictor that holds the last action.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from app.envs.runner.protocol import PROTOCOL
from app.offline.datasets import open_dataset
from app.offline.device import check_device
from app.offline.errors import IncompatibleDatasetError, MissingColumnsError, RunnerError
from app.offline.lerobot_checkpoint import inspect_lerobot
from app.offline.lerobot_reader import camera_name
from app.offline.records import ACTION, STATE, TACTILE, DatasetRecord, Episode

Progress = Callable[[float], None]
BUDGET_MS = 100.0
WARMUP = 3
BACKEND = "lerobot"


def bind_features(spec: dict[str, Any], record: DatasetRecord) -> dict[str, str]:
    """{policy input feature: where it is in the dataset}; a mismatch is refused, naming the feature."""
    problems, missing, bound = [], [], {}
    for key, feature in spec["input_features"].items():
        shape = feature["shape"]
        if feature["type"] == "VISUAL":
            name = camera_name(key)
            found = record.cameras.get(name)
            if found is None:
                missing.append(key)
            elif len(shape) == 3 and list(found[:2]) != shape[1:]:
                problems.append(f"{key} is {found[0]}x{found[1]} in the dataset, the policy expects "
                                f"{shape[1]}x{shape[2]}")
            bound[key] = f"camera:{name}"
        elif key == STATE:
            _dim(problems, key, record.state_dim, shape)
            bound[key] = "state"
        elif key == TACTILE:
            if not record.tactile_dim:
                missing.append(key)
            _dim(problems, key, record.tactile_dim or shape[0], shape)
            bound[key] = "tactile"
        else:
            missing.append(f"{key} (vitaceval reads state, touch and cameras only)")
    _dim(problems, ACTION, record.action_dim, spec["output_features"][ACTION]["shape"])
    if missing:
        raise MissingColumnsError(f"dataset {record.path} lacks what the policy reads: "
                                  f"{', '.join(missing)} (it has: {', '.join(sorted(record.features))})")
    if problems:
        raise IncompatibleDatasetError("; ".join(problems))
    return bound


def _dim(problems: list[str], key: str, found: int, shape: list[int]) -> None:
    if shape and found != shape[0]:
        problems.append(f"{key} has {found} values per frame in the dataset, the policy expects {shape[0]}")


def observation(episode: Episode, bound: dict[str, str], t: int) -> dict[str, np.ndarray]:
    """The policy's inputs at frame ``t``, keyed as lerobot names them (images uint8 HWC)."""
    values: dict[str, np.ndarray] = {}
    for key, where in bound.items():
        if where == "state":
            values[key] = episode.state[t]
        elif where == "tactile":
            values[key] = episode.tactile[t]  # type: ignore[index]
        else:
            values[key] = episode.images[where.split(":", 1)[1]][t]
    return values


def _cameras(bound: dict[str, str]) -> list[str]:
    return [w.split(":", 1)[1] for w in bound.values() if w.startswith("camera:")]


def _summary(meta: dict[str, Any]) -> dict[str, Any]:
    """What a report says about the checkpoint."""
    return {"path": meta["path"], "sha256": meta["sha256"], "policy": meta["policy"],
            "source_format": meta["source_format"], "format": meta["source_format"],
            "step": meta["provenance"].get("step"), "epoch": None, "io_spec": meta["io_spec"],
            "assumed": []}


class PolicyRun:
    """A checkpoint, a dataset, and the runner that runs the policy."""

    def __init__(self, checkpoint: str | Path, dataset: str | Path, *, seed: int | None = 0,
                 device: str = "auto") -> None:
        check_device(device)
        meta = inspect_lerobot(checkpoint)
        if meta is None:
            raise IncompatibleDatasetError(f"{checkpoint} is not a lerobot pretrained-policy folder")
        self.meta, self.source = meta, open_dataset(dataset)
        self.bound = bind_features(meta["io_spec"], self.source.record)  # before any compute
        self.tasks = episode_tasks(Path(dataset))
        from app.envs.client import RunnerClient
        from app.envs.manage import require_ready

        self.runner = RunnerClient(require_ready(BACKEND, policy_type=meta["policy"]))
        try:
            self.hello = self.runner.request("hello")
            if self.hello.get("protocol") != PROTOCOL:
                raise RunnerError(f"the runner speaks protocol {self.hello.get('protocol')}, this "
                                  f"vitaceval {PROTOCOL}")
            self.loaded = self.runner.request("load", checkpoint=meta["path"], device=device, seed=seed)
        except BaseException:
            self.runner.close()
            raise

    def episode(self, index: int) -> Episode:
        """One episode's frames, with the cameras the policy reads."""
        touch = "tactile" in self.bound.values()
        return self.source.load([index], cameras=_cameras(self.bound), tactile=touch)[0]

    def step(self, episode: Episode, t: int, predict: bool = True) -> dict[str, Any]:
        """The runner's answer for frame ``t``; ``round_trip_ms`` added."""
        began = time.perf_counter()
        reply = self.runner.request("step", observation=observation(episode, self.bound, t),
                                    task=self.tasks.get(episode.index, ""), predict=predict)
        reply["round_trip_ms"] = (time.perf_counter() - began) * 1000.0
        return reply

    def close(self) -> None:
        """Stop the runner."""
        self.runner.close()

    def __enter__(self) -> PolicyRun:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def episode_tasks(root: Path) -> dict[int, str]:
    """Each episode's task string (its first frame's ``task_index`` in ``meta/tasks.parquet``)."""
    import pyarrow.parquet as pq

    tasks_file = root / "meta" / "tasks.parquet"
    if not tasks_file.is_file():
        return {}
    names = {row["task_index"]: row["task"] for row in pq.read_table(tasks_file).to_pylist()}
    found: dict[int, str] = {}
    for path in sorted(root.glob("data/chunk-*/file-*.parquet")):
        if "task_index" not in pq.read_schema(path).names:
            return {}
        table = pq.read_table(path, columns=["episode_index", "task_index"]).to_pydict()
        for episode, task in zip(table["episode_index"], table["task_index"], strict=True):
            found.setdefault(int(episode), names.get(task, ""))
    return found


def predict_lerobot(checkpoint: Path, dataset: Path, episode: int, frame: int,
                    *, seed: int = 0, device: str = "auto") -> dict[str, Any]:
    """The chunk lerobot predicts at one frame: ``{"actions": [[…]…], "checkpoint": {…}}``."""
    with PolicyRun(checkpoint, dataset, seed=seed, device=device) as session:
        if episode not in session.source.record.lengths:
            raise IncompatibleDatasetError(f"the dataset has no episode {episode} "
                                           f"(it has {session.source.record.episodes})")
        frames = session.episode(episode)
        if frame >= len(frames):
            raise IncompatibleDatasetError(f"episode {episode} has {len(frames)} frames; no frame {frame}")
        session.runner.request("reset")
        history = int(session.loaded["policy"].get("n_obs_steps") or 1)
        for t in range(max(0, frame - history + 1), frame):
            session.step(frames, t, predict=False)
        reply = session.step(frames, frame)
        meta = session.meta
        return {"actions": reply["actions"].astype(float).tolist(),
                "checkpoint": {"format": meta["source_format"], "sha256": meta["sha256"],
                               "policy": meta["policy"], "path": meta["path"]},
                "episode": episode, "frame": frame, "seed": seed, "backend": _backend(session),
                "device": session.loaded["policy"]["device"],
                "latency_ms": {"runner": reply["ms"], "round_trip": reply["round_trip_ms"]}}


def _backend(session: PolicyRun) -> dict[str, Any]:
    """Which environment ran the policy."""
    return {"name": BACKEND, "python": session.hello["python"], "packages": session.hello["packages"],
            "protocol": session.hello["protocol"]}


def action_stats(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """The policy's own action mean and std (from its saved postprocessor's statistics)."""
    from safetensors.numpy import load_file

    for path in sorted(folder.glob("policy_postprocessor*.safetensors")):
        tensors = load_file(str(path))
        if "action.mean" in tensors and "action.std" in tensors:
            return tensors["action.mean"].astype(np.float32), tensors["action.std"].astype(np.float32)
    raise MissingColumnsError(f"{folder.name} has no action mean/std in its saved postprocessor; "
                              "save the policy again with lerobot-train or save_pretrained")


def evaluate_lerobot(checkpoint: Path, dataset: Path, episodes: list[int] | None,
                     allow_training_episodes: bool = False, progress: Progress | None = None,
                     *, seed: int = 0, trace_points: int = 100, device: str = "auto") -> dict[str, Any]:
    """Every frame of the held-out episodes through lerobot; the native path's report."""
    from app.offline.heldout import choose_episodes

    started = time.perf_counter()
    report = progress or (lambda fraction: None)
    with PolicyRun(checkpoint, dataset, seed=seed, device=device) as session:
        selection = choose_episodes(session.source, session.meta["provenance"], episodes,
                                    allow_training_episodes)
        report(0.05)
        passes = _Passes(session, selection.episodes)
        prepared = time.perf_counter() - started
        for done, index in enumerate(selection.episodes):
            passes.run(index, trace_points)
            report(0.05 + 0.9 * (done + 1) / len(selection.episodes))
        seconds = {"prepare": prepared, "windows": time.perf_counter() - started - prepared}
        seconds["total"] = time.perf_counter() - started
        result = passes.report(selection, seconds)
    if not session.meta["provenance"].get("training_episodes"):
        result["warnings"].append("the checkpoint does not record its training episodes; none were left out")
    result["allow_training_episodes"] = allow_training_episodes
    report(1.0)
    return result


class _Passes:
    """Error sums, traces and timings over the episodes of one evaluation."""

    def __init__(self, session: PolicyRun, episodes: list[int]) -> None:
        import torch

        from app.offline.metrics import ErrorTotals
        from app.offline.spec import IOSpec

        self.session, self.torch = session, torch
        io = session.meta["io_spec"]
        self.mean, self.std = action_stats(Path(session.meta["path"]))
        self.scale = np.maximum(self.std, 1e-8)
        self.spec = IOSpec(state_dim=io["state_dim"], state_history=io["state_history"],
                           action_dim=io["action_dim"], chunk_size=int(session.loaded["policy"]["chunk_size"]),
                           cameras=(), joint_groups={"all": list(range(io["action_dim"]))})
        self.model = ErrorTotals(len(episodes), self.spec, self.scale, False)
        self.trivial = ErrorTotals(len(episodes), self.spec, self.scale, False)
        self.position = {e: i for i, e in enumerate(episodes)}
        self.frames: list[int] = []
        self.traces: list[dict[str, Any]] = []
        self.round_trip: list[float] = []
        self.runner_ms: list[float] = []
        self.model_ms: list[float] = []

    def run(self, index: int, trace_points: int) -> None:
        """One episode, frame by frame, from a reset policy."""
        torch, session = self.torch, self.session
        frames = session.episode(index)
        session.runner.request("reset")
        recorded = (frames.action - self.mean) / self.scale
        length, chunk = len(frames), self.spec.chunk_size
        predicted = np.empty((length, chunk, self.spec.action_dim), np.float32)
        for t in range(length):
            reply = session.step(frames, t)
            predicted[t] = (reply["actions"][:chunk] - self.mean) / self.scale
            if len(self.frames) or t >= WARMUP:  # the first windows warm up caches
                self.round_trip.append(reply["round_trip_ms"])
                self.runner_ms.append(reply["ms"]["total"])
                self.model_ms.append(reply["ms"]["model"])
        steps = np.arange(length)[:, None] + np.arange(chunk)
        target = recorded[np.minimum(steps, length - 1)]
        valid = torch.from_numpy(steps <= length - 1)
        episode = torch.full((length,), self.position[index], dtype=torch.long)
        self.model.add_actions(torch.from_numpy(predicted), torch.from_numpy(target), valid, episode)
        held = np.broadcast_to(_previous(recorded, frames, self.mean, self.scale)[:, None], target.shape)
        self.trivial.add_actions(torch.from_numpy(np.ascontiguousarray(held)), torch.from_numpy(target),
                                 valid, episode)
        self.frames.append(length)
        self.traces.append(self._trace(index, frames, predicted, trace_points))

    def _trace(self, index: int, frames: Episode, predicted: np.ndarray, points: int) -> dict[str, Any]:
        """Recorded vs predicted first chunk step, raw units, at most ``points`` frames."""
        picks = np.unique(np.linspace(0, len(frames) - 1, min(points, len(frames))).astype(int))
        first = predicted[picks, 0] * self.scale + self.mean
        return {"episode": index, "frame": picks.tolist(),
                "action": {"names": self.session.source.record.action_names,
                           "recorded": np.round(frames.action[picks].astype(np.float64), 4).tolist(),
                           "predicted": np.round(first.astype(np.float64), 4).tolist()}}

    def report(self, selection: Any, seconds: dict[str, float]) -> dict[str, Any]:
        """The same JSON object as the native path's report, plus the backend that ran it."""
        from app.offline.metrics import percentile_summary

        session, windows = self.session, sum(self.frames)
        per_episode = [{"episode": e, "frames": n, "metrics": m, "trivial": t} for e, n, m, t in zip(
            selection.episodes, self.frames, self.model.per_episode(), self.trivial.per_episode(), strict=True)]
        latency = percentile_summary(self.round_trip or [0.0], BUDGET_MS)
        latency.update(device=session.loaded["policy"]["device"], threads=None,
                       runner=percentile_summary(self.runner_ms or [0.0], BUDGET_MS),
                       model=percentile_summary(self.model_ms or [0.0], BUDGET_MS),
                       protocol=percentile_summary([t - r for t, r in zip(self.round_trip, self.runner_ms,
                                                                          strict=True)] or [0.0], BUDGET_MS),
                       measured="every window, one at a time, round trip through the runner protocol")
        record = session.source.record
        return {
            "evaluated_at": datetime.now(UTC).isoformat(),
            "checkpoint": _summary(session.meta),
            "dataset": {k: v for k, v in record.to_dict().items() if k != "lengths"},
            "episodes": selection.episodes,
            "excluded_training_episodes": selection.excluded,
            "training_overlap": selection.overlap,
            "normalization": "z-score with the policy's own action statistics: (a - mean) / std",
            "metrics": self.model.summary(),
            "trivial": self.trivial.summary(),
            "per_episode": per_episode,
            "latency_ms": latency,
            "throughput": {"episodes_per_s": len(selection.episodes) / seconds["total"],
                           "chunks_per_s": windows / seconds["total"], "windows": windows,
                           "batch_size": 1, "seconds": seconds},
            "traces": self.traces,
            "backend": _backend(session),
            "features": self.session.bound,
            "warnings": [],
        }


def _previous(recorded: np.ndarray, frames: Episode, mean: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """The action before each frame; at the first, the state read as an action (as the native path)."""
    previous = np.roll(recorded, 1, axis=0)
    if frames.state.shape[1] == frames.action.shape[1]:
        previous[0] = (frames.state[0] - mean) / scale
    else:
        previous[0] = recorded[0]
    return previous
