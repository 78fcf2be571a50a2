"""Writing a LeRobot v3 dataset: ``meta/info.json``, ``meta/episodes``, ``meta/tasks``,
``meta/stats.json`` and frames in ``data/chunk-XXX/file-XXX.parquet``.

Cameras are ``uint8`` array features of shape (H, W, 3), each frame's pixels stored as one
fixed-size binary value (row-major H x W x 3): no video or PNG decoding, and several times
faster to read than a list column of single bytes.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PER_FILE = 8
TASK = "grasp and lift the object"


class Demo(Protocol):
    """What the writer needs of a demonstration."""

    state: np.ndarray
    action: np.ndarray
    tactile: np.ndarray
    images: dict[str, np.ndarray]


def _column(values: np.ndarray) -> pa.Array:
    """Frames x values -> a fixed-size list column (one list per frame)."""
    flat = values.reshape(len(values), -1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), flat.shape[1])


def _pixels(frames: np.ndarray) -> pa.Array:
    """Frames x H x W x 3 uint8 -> one fixed-size binary value per frame."""
    size = int(np.prod(frames.shape[1:]))
    data = pa.py_buffer(np.ascontiguousarray(frames, dtype=np.uint8).tobytes())
    return pa.Array.from_buffers(pa.binary(size), len(frames), [None, data])


def _frames_table(
    demos: Sequence[Demo], first_episode: int, first_index: int, fps: int
) -> pa.Table:
    """All frames of some demonstrations, in LeRobot's column layout."""
    lengths = [len(d.state) for d in demos]
    columns: dict[str, pa.Array] = {
        "observation.state": _column(np.concatenate([d.state for d in demos])),
        "action": _column(np.concatenate([d.action for d in demos])),
        "observation.tactile": _column(np.concatenate([d.tactile for d in demos])),
    }
    for cam in demos[0].images:
        columns[f"observation.images.{cam}"] = _pixels(
            np.concatenate([d.images[cam] for d in demos])
        )
    frame_index = np.concatenate([np.arange(n) for n in lengths])
    columns["timestamp"] = pa.array((frame_index / fps).astype(np.float32))
    columns["frame_index"] = pa.array(frame_index.astype(np.int64))
    columns["episode_index"] = pa.array(
        np.repeat(np.arange(first_episode, first_episode + len(demos)), lengths).astype(np.int64)
    )
    columns["index"] = pa.array(np.arange(first_index, first_index + sum(lengths), dtype=np.int64))
    columns["task_index"] = pa.array(np.zeros(sum(lengths), np.int64))
    return pa.table(columns)


def _features(demo: Demo, names: dict[str, list[str]]) -> dict[str, Any]:
    """The ``features`` block of info.json."""
    features: dict[str, Any] = {
        key: {"dtype": "float32", "shape": [getattr(demo, attr).shape[1]], "names": names[key]}
        for key, attr in (
            ("observation.state", "state"),
            ("action", "action"),
            ("observation.tactile", "tactile"),
        )
    }
    for cam, frames in demo.images.items():
        features[f"observation.images.{cam}"] = {
            "dtype": "uint8",
            "shape": list(frames.shape[1:]),
            "names": ["height", "width", "channels"],
        }
    for key, dtype in (
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
    ):
        features[key] = {"dtype": dtype, "shape": [1], "names": None}
    return features


def _stats(demos: Sequence[Demo]) -> dict[str, Any]:
    """``meta/stats.json``: mean, std, min, max per numeric feature."""
    stats = {}
    for key, attr in (
        ("observation.state", "state"),
        ("action", "action"),
        ("observation.tactile", "tactile"),
    ):
        values = np.concatenate([getattr(d, attr) for d in demos]).astype(np.float64)
        stats[key] = {
            name: getattr(np, name)(values, axis=0).tolist()
            for name in ("mean", "std", "min", "max")
        }
    return stats


def write_lerobot(
    out: Path, demos: Sequence[Demo], *, fps: int, names: dict[str, list[str]]
) -> None:
    """Write every demonstration; episodes are packed ``EPISODES_PER_FILE`` to a data file."""
    episode_rows: list[dict[str, Any]] = []
    index = 0
    for file_index, start in enumerate(range(0, len(demos), EPISODES_PER_FILE)):
        part = demos[start : start + EPISODES_PER_FILE]
        path = out / DATA_PATH.format(chunk_index=0, file_index=file_index)
        path.parent.mkdir(parents=True, exist_ok=True)
        table = _frames_table(part, start, index, fps)
        pixels = [name for name in table.column_names if name.startswith("observation.images.")]
        pq.write_table(
            table, path, use_dictionary=[c for c in table.column_names if c not in pixels]
        )
        for offset, demo in enumerate(part):
            episode_rows.append(
                {
                    "episode_index": start + offset,
                    "length": len(demo.state),
                    "tasks": [TASK],
                    "data/chunk_index": 0,
                    "data/file_index": file_index,
                    "dataset_from_index": index,
                    "dataset_to_index": index + len(demo.state),
                }
            )
            index += len(demo.state)
    meta = out / "meta"
    (meta / "episodes" / "chunk-000").mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(episode_rows), meta / "episodes/chunk-000/file-000.parquet")
    pq.write_table(pa.table({"task_index": [0], "task": [TASK]}), meta / "tasks.parquet")
    info = {
        "codebase_version": "v3.0",
        "robot_type": "synthetic-gripper",
        "fps": fps,
        "total_episodes": len(demos),
        "total_frames": index,
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_path": DATA_PATH,
        "video_path": None,
        "splits": {"train": f"0:{len(demos)}"},
        "features": _features(demos[0], names),
    }
    (meta / "info.json").write_text(json.dumps(info, indent=2) + "\n")
    (meta / "stats.json").write_text(json.dumps(_stats(demos)) + "\n")
