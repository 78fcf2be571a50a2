"""Reading held-out demonstrations: LeRobot v3 datasets and ACT-style ``episode_N.hdf5`` files.

LeRobot v3 is read by ``app.offline.lerobot_reader`` (cameras as arrays, PNG/JPEG images
or mp4 videos). ACT: ``/observations/qpos``, ``/observations/images/<camera>``, ``/action`` and touch in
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
from typing import TYPE_CHECKING, Any

import numpy as np

from app.offline.errors import DatasetError, MissingColumnsError, UnknownDatasetFormatError
from app.offline.hashing import sha256_arrays, sha256_files

if TYPE_CHECKING:
    from app.offline.lerobot_reader import LeRobotDataset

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
    version: str | None = None
    missing: dict[str, str] = field(default_factory=dict)  # declared but absent, with why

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
        from app.offline.lerobot_reader import LeRobotDataset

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


def camera_key(camera: str) -> str:
    """The feature that holds a camera: ``top`` -> ``observation.images.top``."""
    return camera if camera.startswith("observation.") else IMAGES + camera


def require(record: DatasetRecord, *, cameras: list[str], tactile: bool) -> None:
    """Raise MissingColumnsError naming every feature that is needed but absent, and why."""
    missing = [] if tactile is False or record.tactile_dim else [TACTILE]
    missing += [camera_key(cam) for cam in cameras if cam not in record.cameras]
    if missing:
        named = [f"{k} ({record.missing[k]})" if k in record.missing else k for k in missing]
        raise MissingColumnsError(
            missing_message(f"dataset {record.path}", named, record.features)
        )


def missing_message(where: str, missing: list[str], present: Any) -> str:
    """One line naming what is missing and what is there."""
    return f"{where} lacks {', '.join(missing)} (it has: {', '.join(sorted(present))})"


def files_hash(root: Path) -> str:
    """Content hash over every non-hidden file below ``root``."""
    files = [p for p in root.rglob("*") if p.is_file() and not p.name.startswith(".")]
    return sha256_files(root, files)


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
                    raise MissingColumnsError(missing_message(path.name, missing, present))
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
