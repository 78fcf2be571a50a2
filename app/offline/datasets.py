"""Reading held-out demonstrations: LeRobot v3 datasets and ACT-style ``episode_N.hdf5`` files.

LeRobot v3: ``meta/info.json`` (features, fps), ``meta/episodes/chunk-*/file-*.parquet``
(optional: episode lengths) and frames in ``data/chunk-*/file-*.parquet`` with
``episode_index``, ``frame_index``, ``observation.state``, ``action``, tactile columns
(``observation.tactile`` or several ``observation.tactile.<part>``, concatenated in name
order) and cameras as array features ``observation.images.<camera>`` of shape (H, W, 3).
ACT: ``/observations/qpos``, ``/observations/images/<camera>``, ``/action`` and touch in
``/observations/tactile`` (one array, or a group of arrays concatenated in name order).

A record's ``content_hash`` covers every file of the dataset. An episode's ``content_hash``
covers its state and action values only, so it is the same in either layout and whichever
cameras or touch columns were read.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.offline.errors import DatasetError, MissingColumnsError, UnknownDatasetFormatError
from app.offline.hashing import sha256_arrays, sha256_files

STATE, ACTION, TACTILE, IMAGES = (
    "observation.state",
    "action",
    "observation.tactile",
    "observation.images.",
)


@dataclass(frozen=True)
class DatasetRecord:
    """What a dataset holds: its format, episodes with their lengths, shapes and content hash."""

    path: str
    format: str
    episodes: list[int]
    lengths: dict[int, int]
    content_hash: str
    state_dim: int
    action_dim: int
    tactile_dim: int
    cameras: dict[str, list[int]]
    fps: float | None = None
    action_names: list[str] | None = None
    features: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (episode keys become strings)."""
        data = asdict(self)
        data["lengths"] = {str(k): v for k, v in self.lengths.items()}
        return data


@dataclass
class Episode:
    """One demonstration's frames (frames first in every array)."""

    index: int
    state: np.ndarray
    action: np.ndarray
    tactile: np.ndarray | None
    images: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.state)

    def content_hash(self) -> str:
        """Hash of the state and action values: the same in any layout, whatever else was read."""
        arrays = {"state": self.state, "action": self.action}
        return sha256_arrays({k: np.asarray(v, np.float32) for k, v in arrays.items()})


def open_dataset(path: str | Path) -> LeRobotDataset | ActHdf5Dataset:
    """Open a dataset directory, recognising its layout."""
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"no dataset directory at {root}")
    if (root / "meta" / "info.json").exists():
        return LeRobotDataset(root)
    from app.offline.official.dataset import ViTacFormerDataset, is_vitacformer_layout

    if is_vitacformer_layout(root):
        return ViTacFormerDataset(root)
    if any(root.glob("episode_*.hdf5")):
        return ActHdf5Dataset(root)
    raise UnknownDatasetFormatError(
        f"{root} is neither a LeRobot v3 dataset (meta/info.json), ACT episode_N.hdf5 files, "
        "nor official ViTacFormer episode files"
    )


def require(record: DatasetRecord, *, cameras: list[str], tactile: bool) -> None:
    """Raise MissingColumnsError naming every feature that is needed but absent."""
    missing = [] if tactile is False or record.tactile_dim else [TACTILE]
    missing += [f"{IMAGES}{cam}" for cam in cameras if cam not in record.cameras]
    if missing:
        raise MissingColumnsError(_missing(f"dataset {record.path}", missing, record.features))


def _missing(where: str, missing: list[str], present: Any) -> str:
    """One line naming what is missing and what is there."""
    return f"{where} lacks {', '.join(missing)} (it has: {', '.join(sorted(present))})"


def _files_hash(root: Path) -> str:
    """Content hash over every non-hidden file below ``root``."""
    files = [p for p in root.rglob("*") if p.is_file() and not p.name.startswith(".")]
    return sha256_files(root, files)


class LeRobotDataset:
    """A LeRobot v3 dataset on disk."""

    def __init__(self, root: Path) -> None:
        self.root = root
        try:
            self.info = json.loads((root / "meta" / "info.json").read_text())
        except ValueError as error:
            raise DatasetError(f"{root}/meta/info.json is not valid JSON: {error}") from None
        self.files = sorted(root.glob("data/chunk-*/file-*.parquet"))
        if not self.files:
            raise MissingColumnsError(
                f"dataset {root} has meta/info.json but no data/chunk-*/file-*.parquet"
            )
        self.columns = self._columns()
        self.episodes_in: dict[Path, set[int]] = {}
        self._last: tuple[Any, Any] | None = None
        self.tactile_keys = sorted(
            c for c in self.columns if c == TACTILE or c.startswith(TACTILE + ".")
        )
        self.record = self._record()

    def _columns(self) -> set[str]:
        """Columns present in every data file (info.json may promise more than there is)."""
        import pyarrow.parquet as pq

        try:
            columns = [set(pq.read_schema(path).names) for path in self.files]
        except (OSError, ValueError) as error:  # pyarrow's ArrowInvalid is a ValueError
            raise DatasetError(
                f"dataset {self.root}: a data file cannot be read: {error}"
            ) from None
        common = set.intersection(*columns)
        missing = [c for c in (STATE, ACTION, "episode_index", "frame_index") if c not in common]
        if missing:
            raise MissingColumnsError(_missing(f"dataset {self.root}", missing, common))
        return common

    def _shape(self, key: str) -> list[int]:
        """A feature's per-frame shape from info.json."""
        feature = self.info.get("features", {}).get(key)
        if feature is None:
            raise MissingColumnsError(
                f"dataset {self.root}: meta/info.json does not describe {key}"
            )
        return [int(v) for v in feature.get("shape", [1])]

    def _record(self) -> DatasetRecord:
        """Episodes, lengths, shapes and hash."""
        lengths = self._lengths()
        cameras = {}
        for key in sorted(c for c in self.columns if c.startswith(IMAGES)):
            dtype = self.info["features"].get(key, {}).get("dtype")
            if dtype in ("video", "image"):
                raise DatasetError(
                    f"{key} is stored as {dtype}; this reader needs cameras as uint8 arrays "
                    "(H, W, 3): decode the frames into the parquet files first"
                )
            cameras[key[len(IMAGES) :]] = self._shape(key)
        names = self.info.get("features", {}).get(ACTION, {}).get("names")
        if isinstance(names, dict):
            names = next(iter(names.values()), None)
        return DatasetRecord(
            path=str(self.root),
            format="lerobot-v3",
            episodes=sorted(lengths),
            lengths=lengths,
            content_hash=_files_hash(self.root),
            state_dim=int(np.prod(self._shape(STATE))),
            action_dim=int(np.prod(self._shape(ACTION))),
            tactile_dim=sum(int(np.prod(self._shape(k))) for k in self.tactile_keys),
            cameras=cameras,
            fps=self.info.get("fps"),
            action_names=names,
            features=sorted(self.columns),
        )

    def _lengths(self) -> dict[int, int]:
        """Frames per episode, from the episode index column of the data files."""
        import pyarrow.parquet as pq

        counts: dict[int, int] = {}
        for path in self.files:
            values = pq.read_table(path, columns=["episode_index"]).column(0).to_numpy()
            episodes, frames = np.unique(values, return_counts=True)
            self.episodes_in[path] = {int(e) for e in episodes}
            for episode, count in zip(episodes, frames, strict=True):
                counts[int(episode)] = counts.get(int(episode), 0) + int(count)
        return counts

    def load(self, episodes: list[int], cameras: list[str], tactile: bool = True) -> list[Episode]:
        """Frames of the given episodes (in that order), with the named cameras."""
        import pyarrow as pa

        require(self.record, cameras=cameras, tactile=tactile)
        keys = [
            STATE,
            ACTION,
            *(self.tactile_keys if tactile else []),
            *(IMAGES + c for c in cameras),
        ]
        wanted = list(episodes)
        # Whole files with plain column reads: much faster than pyarrow's row filters.
        files = [path for path in self.files if self.episodes_in[path] & set(wanted)]
        columns = ["episode_index", "frame_index", *keys]
        table = pa.concat_tables([self._read(path, columns) for path in files])
        episode_index = table.column("episode_index").to_numpy()
        rows = np.flatnonzero(np.isin(episode_index, wanted))
        frame_index = table.column("frame_index").to_numpy()[rows]
        order = rows[np.lexsort((frame_index, episode_index[rows]))]
        arrays = {key: _column_array(table.column(key), self._shape(key))[order] for key in keys}
        bounds = np.searchsorted(episode_index[order], [[e, e + 1] for e in wanted], side="left")
        return [
            self._episode(e, arrays, slice(lo, hi), tactile, cameras)
            for e, (lo, hi) in zip(wanted, bounds, strict=True)
        ]

    def _read(self, path: Path, columns: list[str]) -> Any:
        """A data file's columns; the last file read is kept: the next group often shares it."""
        import pyarrow.parquet as pq

        key = (path, tuple(columns))
        if self._last is None or self._last[0] != key:
            self._last = (key, pq.read_table(path, columns=columns))
        return self._last[1]

    def _episode(
        self,
        index: int,
        arrays: dict[str, np.ndarray],
        rows: slice,
        tactile: bool,
        cameras: list[str],
    ) -> Episode:
        """One episode's slice of the loaded columns."""
        touch = (
            np.concatenate(
                [arrays[k][rows].reshape(rows.stop - rows.start, -1) for k in self.tactile_keys],
                axis=1,
            )
            if tactile
            else None
        )
        return Episode(
            index=index,
            state=arrays[STATE][rows].reshape(rows.stop - rows.start, -1),
            action=arrays[ACTION][rows].reshape(rows.stop - rows.start, -1),
            tactile=touch,
            images={cam: arrays[IMAGES + cam][rows] for cam in cameras},
        )


def _column_array(column: Any, shape: list[int]) -> np.ndarray:
    """A (possibly nested) list column -> (rows, *shape) numpy array, without Python loops."""
    import pyarrow as pa

    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    rows = len(array)
    if pa.types.is_fixed_size_binary(array.type) or pa.types.is_binary(array.type):
        return _binary_array(array, shape)
    while (
        pa.types.is_list(array.type)
        or pa.types.is_fixed_size_list(array.type)
        or pa.types.is_large_list(array.type)
    ):
        array = array.flatten()
    values = array.to_numpy(zero_copy_only=False)
    per_row = int(np.prod(shape))
    if values.size != rows * per_row:
        raise DatasetError(
            f"column {column!r:.40} has {values.size} values, expected {rows}x{shape}"
        )
    dtype = np.uint8 if values.dtype == np.uint8 else np.float32
    return values.astype(dtype, copy=False).reshape(rows, *shape)


def _binary_array(array: Any, shape: list[int]) -> np.ndarray:
    """One binary value of raw uint8 pixels per row -> (rows, *shape), read in place."""
    import pyarrow as pa

    per_row, rows = int(np.prod(shape)), len(array)
    if pa.types.is_fixed_size_binary(array.type):
        sizes = np.array([array.type.byte_width])
        start, stop = array.offset * per_row, (array.offset + rows) * per_row
        data = array.buffers()[1]
    else:
        offsets = np.frombuffer(array.buffers()[1], np.int32)[
            array.offset : array.offset + rows + 1
        ]
        sizes = np.diff(offsets)
        start, stop, data = int(offsets[0]), int(offsets[-1]), array.buffers()[2]
    if np.any(sizes != per_row):
        raise DatasetError(f"binary pixel values are not all {per_row} bytes (shape {shape})")
    return np.frombuffer(data, np.uint8)[start:stop].reshape(rows, *shape)


class ActHdf5Dataset:
    """A directory of ACT-style ``episode_N.hdf5`` files."""

    def __init__(self, root: Path) -> None:
        self.root = root
        pattern = re.compile(r"episode_(\d+)\.hdf5$")
        self.paths = {
            int(m.group(1)): p for p in root.glob("episode_*.hdf5") if (m := pattern.search(p.name))
        }
        self.record = self._record()

    def _record(self) -> DatasetRecord:
        """Shapes from the first file, lengths and required arrays checked in every file."""

        lengths, dims, names, fps, features = {}, None, None, None, set()
        for index, path in sorted(self.paths.items()):
            with _open_hdf5(path) as handle:
                present = _hdf5_keys(handle)
                missing = [k for k in ("observations/qpos", "action") if k not in present]
                if missing:
                    raise MissingColumnsError(_missing(path.name, missing, present))
                lengths[index] = int(handle["action"].shape[0])
                file_dims = _hdf5_dims(handle)
                dims = dims or file_dims
                if file_dims != dims:
                    raise DatasetError(
                        f"{path.name} has shapes {file_dims}, the first episode {dims}"
                    )
                features = present if not features else features & present
                if "names" in handle.attrs:
                    names = json.loads(handle.attrs["names"]).get(ACTION)
                fps = handle.attrs.get("fps", fps)
        assert dims is not None
        return DatasetRecord(
            path=str(self.root),
            format="act-hdf5",
            episodes=sorted(lengths),
            lengths=lengths,
            content_hash=sha256_files(self.root, self.paths.values()),
            state_dim=dims["state"],
            action_dim=dims["action"],
            tactile_dim=dims["tactile"],
            cameras=dims["cameras"],
            fps=None if fps is None else float(fps),
            action_names=names,
            features=sorted("/" + k for k in features),
        )

    def load(self, episodes: list[int], cameras: list[str], tactile: bool = True) -> list[Episode]:
        """Frames of the given episodes (in that order), with the named cameras."""
        import h5py

        require(self.record, cameras=cameras, tactile=tactile)
        loaded = []
        for index in episodes:
            with h5py.File(self.paths[index], "r") as handle:
                obs = handle["observations"]
                loaded.append(
                    Episode(
                        index=index,
                        state=_flat(obs["qpos"][()]),
                        action=_flat(handle["action"][()]),
                        tactile=_hdf5_tactile(obs) if tactile else None,
                        images={cam: obs["images"][cam][()] for cam in cameras},
                    )
                )
        return loaded


def _open_hdf5(path: Path) -> Any:
    """An episode file, or a DatasetError when it is not a readable HDF5 file."""
    import h5py

    try:
        return h5py.File(path, "r")
    except OSError as error:
        raise DatasetError(f"{path.name} cannot be read as HDF5: {error}") from None


def _flat(values: np.ndarray) -> np.ndarray:
    """(T, ...) -> (T, values) float32."""
    return np.asarray(values, np.float32).reshape(len(values), -1)


def _hdf5_keys(handle: Any) -> set[str]:
    """Paths of every dataset in an HDF5 file."""
    keys: set[str] = set()
    handle.visit(lambda name: keys.add(name) if hasattr(handle[name], "shape") else None)
    return keys


def _hdf5_tactile(obs: Any) -> np.ndarray | None:
    """Touch frames: one array, or a group of arrays concatenated in name order."""
    if "tactile" not in obs:
        return None
    node = obs["tactile"]
    if hasattr(node, "shape"):
        return _flat(node[()])
    return np.concatenate([_flat(node[k][()]) for k in sorted(node)], axis=1)


def _hdf5_dims(handle: Any) -> dict[str, Any]:
    """Per-frame sizes of one episode file."""
    obs = handle["observations"]
    tactile = 0
    if "tactile" in obs:
        node = obs["tactile"]
        parts = [node] if hasattr(node, "shape") else [node[k] for k in sorted(node)]
        tactile = sum(int(np.prod(p.shape[1:])) for p in parts)
    cameras = {cam: list(obs["images"][cam].shape[1:]) for cam in sorted(obs.get("images", {}))}
    return {
        "state": int(np.prod(obs["qpos"].shape[1:])),
        "action": int(np.prod(handle["action"].shape[1:])),
        "tactile": tactile,
        "cameras": cameras,
    }
