"""Reading the episodes the official code trains on.

ViTacFormer (``dataset/pipelines_v2``): one HDF5 file per episode (found recursively, sorted,
skipping names with features/kinematic/point/stepmeta/tactile/anno), datasets named by path
(``/state/right_arm/joint_angle``, ``/state/right_arm/aligned_index``, ``/action/...``,
``/observe/tactile/right_thumb/force``, JPEG-encoded ``/observe/vision/.../rgb``). A frame ``t``
indexes the camera timeline; windows follow the official ``SliceLoader``: offsets outside the
episode repeat the closest loaded sample, state is read through its ``aligned_index``
(value = state[aligned_index[t + o]]), the action chunk starts at action's ``aligned_index[t]``.

ACT (tonyzhaozh/act): ``episode_N.hdf5`` with ``/observations/qpos``, ``/observations/images/<cam>``
(H, W, 3 uint8), ``/action``, and ``/observations/tactile`` where a lab recorded it.
"""

from __future__ import annotations

import fnmatch
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from app.offline.errors import DatasetError

if TYPE_CHECKING:
    import h5py

_SKIPPED = ("features", "kinematic", "point", "stepmeta", "tactile", "anno")


def vitacformer_episodes(directory: Path) -> list[Path]:
    """The episode files the official dataset finds under ``directory``, in its order."""
    found = []
    for root, _dirs, names in os.walk(directory):
        for name in fnmatch.filter(names, "*.h*5"):
            if not any(word in name for word in _SKIPPED):
                found.append(Path(root) / name)
    return sorted(found, key=str)


def act_episodes(directory: Path) -> dict[int, Path]:
    """``episode_N.hdf5`` files by N."""
    pattern = re.compile(r"episode_(\d+)\.hdf5$")
    return {int(m.group(1)): p for p in directory.iterdir() if (m := pattern.match(p.name))}


def closest_indices(length: int, start: int, offsets: Sequence[int]) -> np.ndarray:
    """start + offsets, where out-of-range entries repeat the first/last in-range one."""
    wanted = [start + o for o in offsets]
    valid = [i for i in wanted if 0 <= i < length]
    if not valid:
        raise DatasetError(
            f"frame {start} with offsets {offsets[0]}..{offsets[-1]} reads nothing from {length} samples"
        )
    return np.array([valid[0] if i < 0 else valid[-1] if i >= length else i for i in wanted])


def index_key(key: str, name: str = "aligned_index") -> str:
    """``/state/right_arm/joint_angle`` -> ``/state/right_arm/aligned_index``."""
    return key.rsplit("/", 1)[0] + "/" + name


def read_rows(file: h5py.File, key: str, rows: np.ndarray) -> np.ndarray:
    """Rows of a dataset in the order given (h5py needs increasing unique indices)."""
    if key not in file:
        raise DatasetError(f"{Path(file.filename).name} has no {key!r}")
    unique, inverse = np.unique(rows, return_inverse=True)
    return np.asarray(file[key][unique])[inverse]


def state_window(file: h5py.File, key: str, frame: int, offsets: Sequence[int]) -> np.ndarray:
    """State values at the aligned indices of frame + offsets (float32)."""
    aligned = np.asarray(file[index_key(key)])
    rows = aligned[closest_indices(len(aligned), frame, offsets)].astype(np.int64)
    return read_rows(file, key, rows).astype(np.float32)


def action_window(file: h5py.File, key: str, frame: int, length: int) -> np.ndarray:
    """The action chunk from action's aligned index of the frame (float32)."""
    start = int(np.asarray(file[index_key(key)][frame]))
    rows = closest_indices(file[key].shape[0], start, range(length))
    return read_rows(file, key, rows).astype(np.float32)


def plain_window(file: h5py.File, key: str, frame: int, offsets: Sequence[int]) -> np.ndarray:
    """Values at frame + offsets with closest padding (float32)."""
    rows = closest_indices(file[key].shape[0], frame, offsets)
    return read_rows(file, key, rows).astype(np.float32)


def camera_image(file: h5py.File, key: str, frame: int) -> np.ndarray:
    """The frame's image as the official loader decodes it (``cv2.imdecode``: BGR order)."""
    if key not in file:
        raise DatasetError(f"{Path(file.filename).name} has no camera {key!r}")
    data = np.asarray(file[key][min(frame, file[key].shape[0] - 1)])
    if data.ndim == 3:
        return data
    import cv2  # only here: registering a dataset (web process) must not need it

    image = cv2.imdecode(data.astype(np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(f"{key} frame {frame} is not a decodable image")
    return image


def episode_length(file: h5py.File, key: str) -> int:
    """Frames on the timeline that ``frame`` indexes (the state's aligned index)."""
    return int(file[index_key(key)].shape[0])


def resolve_episode(dataset: Path, episode: int, family: str) -> Path:
    """Episode ``episode`` of an official dataset: ACT's episode_N.hdf5, ViTacFormer's N-th file."""
    if dataset.is_file():
        return dataset
    if not dataset.is_dir():
        raise DatasetError(f"no dataset at {dataset}")
    if family == "act":
        found = act_episodes(dataset)
        if episode not in found:
            raise DatasetError(f"{dataset} has no episode_{episode}.hdf5 (found {sorted(found)[:8]})")
        return found[episode]
    files = vitacformer_episodes(dataset)
    if not 0 <= episode < len(files):
        raise DatasetError(f"{dataset} has {len(files)} ViTacFormer episode files; episode {episode} is not one")
    return files[episode]


def act_cameras(path: Path) -> list[str]:
    """Camera names an ACT episode stores, in the file's order."""
    import h5py

    with h5py.File(path, "r") as file:
        if "/observations/images" not in file:
            raise DatasetError(f"{path.name} has no /observations/images")
        return list(file["/observations/images"].keys())


def frame_count(path: Path, family: str) -> int:
    """Frames of an official episode."""
    import h5py

    with h5py.File(path, "r") as file:
        if family == "act":
            return int(file["/observations/qpos"].shape[0])
        return episode_length(file, "/state/right_arm/joint_angle")
