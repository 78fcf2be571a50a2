"""Writing a LeRobot v3 dataset the way the ``lerobot`` library writes one (0.4.4 to 0.6.1).

- ``data/chunk-000/file-NNN.parquet``: ``EPISODES_PER_FILE`` episodes per file, one row group
  per episode, values as fixed-size float32 lists, ``timestamp`` float32, indices int64, and
  the ``huggingface`` schema metadata ``datasets`` reads the column types from;
- cameras as ``image`` (PNG bytes in a ``struct<bytes, path>`` column) or ``video`` (one AV1
  mp4 per camera and data file under ``videos/<key>/chunk-000/``, lerobot's encoder settings,
  episodes one after the other);
- ``meta/episodes/chunk-000/file-000.parquet``: per episode its tasks, length, data and video
  locations (``videos/<key>/from_timestamp`` ...) and ``stats/<feature>/<stat>``;
- ``meta/tasks.parquet``: ``task_index`` indexed by the ``task`` string, as lerobot looks tasks up;
- ``meta/stats.json``: min, max, mean, std, count and the quantiles q01, q10, q50, q90, q99 of
  every feature (cameras per channel, scaled to [0, 1], shaped (3, 1, 1));
- ``meta/info.json``: codebase version v3.0, fps, totals, path templates and the features.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from app.offline.cameras import VIDEO_CODEC, VIDEO_OPTIONS, encode_image, encode_video

DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PER_FILE = 8
TASK = "grasp and lift the object"
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
VALUES = (("observation.state", "state"), ("action", "action"), ("observation.tactile", "tactile"))
INDICES = ("frame_index", "episode_index", "index", "task_index")
CAMERA_STORAGE = ("image", "video")


class Demo(Protocol):
    """What the writer needs of a demonstration."""

    state: np.ndarray
    action: np.ndarray
    tactile: np.ndarray
    images: dict[str, np.ndarray]


def feature_stats(values: np.ndarray) -> dict[str, list]:
    """Min, max, mean, std, count and quantiles (numpy's linear ones) over frames (axis 0)."""
    data = values.reshape(len(values), -1).astype(np.float64)
    stats = {"min": data.min(axis=0), "max": data.max(axis=0)}
    stats.update(mean=data.mean(axis=0), std=data.std(axis=0))
    stats.update(zip(QUANTILES, np.quantile(data, list(QUANTILES.values()), axis=0), strict=True))
    return {**{k: v.tolist() for k, v in stats.items()}, "count": [len(values)]}


def pixel_histogram(frames: np.ndarray) -> np.ndarray:
    """(frames, H, W, C) uint8 -> (C, 256) counts of each level per channel."""
    channels = frames.shape[-1]
    counts = [
        np.bincount(np.ascontiguousarray(frames[..., c]).reshape(-1), minlength=256)
        for c in range(channels)
    ]
    return np.stack(counts)


def image_stats(counts: np.ndarray, frames: int) -> dict[str, list]:
    """The same statistics over every pixel, per channel, scaled to [0, 1], from the histogram.

    Exact from each channel's counts of the 256 levels (histograms of episodes add up); a
    quantile q is the lowest level whose cumulative share reaches q. Values are shaped
    (C, 1, 1), as lerobot shapes image statistics; ``count`` is the number of frames.
    """
    levels = np.arange(256) / 255.0
    total = counts.sum(axis=1, keepdims=True)
    mean = (counts * levels).sum(axis=1) / total[:, 0]
    seen = counts > 0
    cumulative = np.cumsum(counts, axis=1) / total
    stats = {
        "min": levels[seen.argmax(axis=1)],
        "max": levels[255 - seen[:, ::-1].argmax(axis=1)],
        "mean": mean,
        "std": np.sqrt((counts * (levels - mean[:, None]) ** 2).sum(axis=1) / total[:, 0]),
    }
    for name, q in QUANTILES.items():
        stats[name] = levels[(cumulative >= q - 1e-12).argmax(axis=1)]
    return {**{k: v.reshape(-1, 1, 1).tolist() for k, v in stats.items()}, "count": [frames]}


def _column(values: np.ndarray, dtype: Any = pa.float32()) -> pa.Array:
    """Frames x values -> a fixed-size list column (one list per frame)."""
    flat = values.reshape(len(values), -1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1), dtype), flat.shape[1])


def _images(frames: np.ndarray, frame_index: np.ndarray) -> pa.Array:
    """Frames x H x W x C uint8 -> ``struct<bytes, path>`` with PNG bytes, as ``datasets.Image``."""
    paths = [f"frame-{i:06d}.png" for i in frame_index]
    return pa.StructArray.from_arrays(
        [pa.array([encode_image(f) for f in frames], pa.binary()), pa.array(paths, pa.string())],
        names=["bytes", "path"],
    )


def _frames(demos: Sequence[Demo], attr: str) -> np.ndarray:
    """One attribute of several demonstrations, frames concatenated."""
    return np.concatenate([getattr(d, attr) for d in demos])


def _frames_table(
    demos: Sequence[Demo], first_episode: int, first_index: int, fps: int, cameras: str
) -> pa.Table:
    """All frames of some demonstrations, in lerobot's column layout."""
    lengths = [len(d.state) for d in demos]
    frame_index = np.concatenate([np.arange(n) for n in lengths])
    columns: dict[str, pa.Array] = {key: _column(_frames(demos, attr)) for key, attr in VALUES}
    if cameras == "image":
        for cam in demos[0].images:
            frames = np.concatenate([d.images[cam] for d in demos])
            columns[f"observation.images.{cam}"] = _images(frames, frame_index)
    columns["timestamp"] = pa.array((frame_index / fps).astype(np.float32))
    columns["frame_index"] = pa.array(frame_index.astype(np.int64))
    episodes = np.arange(first_episode, first_episode + len(demos))
    columns["episode_index"] = pa.array(np.repeat(episodes, lengths).astype(np.int64))
    columns["index"] = pa.array(np.arange(first_index, first_index + sum(lengths), dtype=np.int64))
    columns["task_index"] = pa.array(np.zeros(sum(lengths), np.int64))
    return pa.table(columns)


def _hf_features(features: dict[str, Any]) -> dict[str, Any]:
    """The ``datasets`` feature types of the data parquet (what lerobot's loader casts to)."""
    out: dict[str, Any] = {}
    for key, feature in features.items():
        if feature["dtype"] == "video":
            continue
        if feature["dtype"] == "image":
            out[key] = {"_type": "Image"}
        elif feature["shape"] == [1]:
            out[key] = {"dtype": feature["dtype"], "_type": "Value"}
        else:
            value = {"dtype": feature["dtype"], "_type": "Value"}
            out[key] = {"feature": value, "length": feature["shape"][0], "_type": "List"}
    return out


def _write_frames(path: Path, table: pa.Table, features: dict[str, Any]) -> None:
    """One parquet file, one row group per episode, with the ``huggingface`` metadata."""
    path.parent.mkdir(parents=True, exist_ok=True)
    metadata = {"huggingface": json.dumps({"info": {"features": _hf_features(features)}})}
    table = table.replace_schema_metadata(metadata)
    episodes = table.column("episode_index").to_numpy()
    starts = np.flatnonzero(np.diff(episodes, prepend=-1))
    with pq.ParquetWriter(path, table.schema, compression="snappy") as writer:
        for start, stop in zip(starts, [*starts[1:], len(episodes)], strict=True):
            writer.write_table(table.slice(start, stop - start))


def _write_videos(
    out: Path, demos: Sequence[Demo], file_index: int, fps: int
) -> dict[str, list[float]]:
    """One mp4 per camera for these demonstrations; returns each episode's start time (s)."""
    lengths = np.array([len(d.state) for d in demos])
    starts = (np.cumsum(lengths) - lengths) / fps
    for cam in demos[0].images:
        key = f"observation.images.{cam}"
        path = out / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=file_index)
        encode_video(path, (frame for d in demos for frame in d.images[cam]), fps)
    return {cam: starts.tolist() for cam in demos[0].images}


def _episode_row(
    demo: Demo, episode: int, index: int, file_index: int, starts: dict[str, float], fps: int
) -> dict[str, Any]:
    """One row of ``meta/episodes``: where the episode is, and its statistics."""
    length = len(demo.state)
    row: dict[str, Any] = {
        "episode_index": episode,
        "tasks": [TASK],
        "length": length,
        "data/chunk_index": 0,
        "data/file_index": file_index,
        "dataset_from_index": index,
        "dataset_to_index": index + length,
    }
    for cam, start in starts.items():
        prefix = f"videos/observation.images.{cam}/"
        row.update({prefix + "chunk_index": 0, prefix + "file_index": file_index})
        row.update(
            {prefix + "from_timestamp": start, prefix + "to_timestamp": start + length / fps}
        )
    for key, stats in _all_stats([demo], episode, index, fps).items():
        row.update({f"stats/{key}/{name}": value for name, value in stats.items()})
    row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
    return row


def _all_stats(
    demos: Sequence[Demo], first_episode: int, first_index: int, fps: int
) -> dict[str, Any]:
    """``feature_stats`` of every feature of some demonstrations, cameras and indices included."""
    stats = {key: feature_stats(_frames(demos, attr)) for key, attr in VALUES}
    for cam in demos[0].images:
        counts = sum(pixel_histogram(d.images[cam]) for d in demos)
        frames = sum(len(d.images[cam]) for d in demos)
        stats[f"observation.images.{cam}"] = image_stats(counts, frames)
    lengths = [len(d.state) for d in demos]
    frame_index = np.concatenate([np.arange(n) for n in lengths])
    indices = {
        "timestamp": frame_index / fps,
        "frame_index": frame_index,
        "episode_index": np.repeat(np.arange(first_episode, first_episode + len(demos)), lengths),
        "index": np.arange(first_index, first_index + sum(lengths)),
        "task_index": np.zeros(sum(lengths)),
    }
    stats.update({key: feature_stats(values) for key, values in indices.items()})
    return stats


def _features(demo: Demo, names: dict[str, list[str]], cameras: str, fps: int) -> dict[str, Any]:
    """The ``features`` block of info.json."""
    features: dict[str, Any] = {
        key: {"dtype": "float32", "shape": [getattr(demo, attr).shape[1]], "names": names[key]}
        for key, attr in VALUES
    }
    for cam, frames in demo.images.items():
        height, width, channels = frames.shape[1:]
        feature = {
            "dtype": cameras,
            "shape": [height, width, channels],
            "names": ["height", "width", "channels"],
        }
        if cameras == "video":
            feature["info"] = _video_info(height, width, channels, fps)
        features[f"observation.images.{cam}"] = feature
    features["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    features.update({key: {"dtype": "int64", "shape": [1], "names": None} for key in INDICES})
    return features


def _video_info(height: int, width: int, channels: int, fps: int) -> dict[str, Any]:
    """The ``info`` block lerobot gives a video feature."""
    return {
        "video.height": height,
        "video.width": width,
        "video.codec": "av1" if VIDEO_CODEC == "libsvtav1" else VIDEO_CODEC,
        "video.pix_fmt": "yuv420p",
        "video.is_depth_map": False,
        "video.fps": fps,
        "video.channels": channels,
        "video.g": int(VIDEO_OPTIONS["g"]),
        "video.crf": int(VIDEO_OPTIONS["crf"]),
        "has_audio": False,
    }


def _write_tasks(meta: Path) -> None:
    """``meta/tasks.parquet``: ``task_index`` with the task string as the (pandas) index."""
    import pandas as pd

    frame = pd.DataFrame({"task_index": [0]}, index=pd.Index([TASK], name="task"))
    table = pa.Table.from_pandas(frame)
    at = table.schema.get_field_index("task")
    table = table.cast(table.schema.set(at, pa.field("task", pa.string())))  # not large_string
    pq.write_table(table, meta / "tasks.parquet")


def write_lerobot(
    out: Path,
    demos: Sequence[Demo],
    *,
    fps: int,
    names: dict[str, list[str]],
    cameras: str = "video",
) -> None:
    """Write every demonstration, cameras stored as ``image`` or ``video``."""
    if cameras not in CAMERA_STORAGE:
        raise ValueError(f"cameras are stored as image or video, not {cameras!r}")
    features = _features(demos[0], names, cameras, fps)
    rows: list[dict[str, Any]] = []
    index = 0
    for file_index, first in enumerate(range(0, len(demos), EPISODES_PER_FILE)):
        part = demos[first : first + EPISODES_PER_FILE]
        table = _frames_table(part, first, index, fps, cameras)
        _write_frames(out / DATA_PATH.format(chunk_index=0, file_index=file_index), table, features)
        starts = _write_videos(out, part, file_index, fps) if cameras == "video" else {}
        for offset, demo in enumerate(part):
            at = {cam: s[offset] for cam, s in starts.items()}
            rows.append(_episode_row(demo, first + offset, index, file_index, at, fps))
            index += len(demo.state)
    meta = out / "meta"
    (meta / "episodes" / "chunk-000").mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows), meta / "episodes/chunk-000/file-000.parquet")
    _write_tasks(meta)
    info = {
        "codebase_version": "v3.0",
        "robot_type": "synthetic-gripper",
        "total_episodes": len(demos),
        "total_frames": index,
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{len(demos)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if cameras == "video" else None,
        "features": features,
    }
    (meta / "info.json").write_text(json.dumps(info, indent=4) + "\n")
    (meta / "stats.json").write_text(json.dumps(_all_stats(demos, 0, 0, fps), indent=4) + "\n")
