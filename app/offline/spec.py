"""The I/O spec of a policy: what it reads and writes, frame by frame.

A spec is read from a checkpoint's config and checked against its tensor shapes; nothing
here has a default dimension, since every robot differs.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class CameraSpec:
    """One camera the policy looks at."""

    name: str
    height: int
    width: int
    channels: int = 3


@dataclass(frozen=True)
class IOSpec:
    """Inputs and outputs of a policy. ``tactile_dim == 0`` means the policy ignores touch."""

    state_dim: int
    state_history: int
    action_dim: int
    chunk_size: int
    cameras: tuple[CameraSpec, ...]
    tactile_dim: int = 0
    tactile_history: int = 0
    tactile_future: int = 0
    joint_groups: dict[str, list[int]] = field(default_factory=dict)
    ee_position: tuple[int, ...] = ()
    ee_rotation: tuple[int, ...] = ()
    fps: float | None = None

    @property
    def camera_names(self) -> list[str]:
        """Names of the cameras, in input order."""
        return [camera.name for camera in self.cameras]

    @property
    def uses_touch(self) -> bool:
        """Whether the policy reads tactile frames."""
        return self.tactile_dim > 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (lists, not tuples)."""
        data = asdict(self)
        data["cameras"] = [asdict(camera) for camera in self.cameras]
        data["ee_position"] = list(self.ee_position)
        data["ee_rotation"] = list(self.ee_rotation)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> IOSpec:
        """Inverse of ``to_dict``."""
        values = dict(data)
        values["cameras"] = tuple(CameraSpec(**camera) for camera in values.get("cameras", []))
        values["ee_position"] = tuple(values.get("ee_position", ()))
        values["ee_rotation"] = tuple(values.get("ee_rotation", ()))
        values["joint_groups"] = {k: list(v) for k, v in values.get("joint_groups", {}).items()}
        known = cls.__dataclass_fields__
        return cls(**{k: v for k, v in values.items() if k in known})


def joint_groups_from_names(names: list[str] | None, dim: int) -> dict[str, list[int]]:
    """Groups from names like ``arm.x``, ``hand.left`` (the part before the dot); else one group."""
    if not names or len(names) != dim or not all("." in name for name in names):
        return {"all": list(range(dim))}
    groups: dict[str, list[int]] = {}
    for index, name in enumerate(names):
        groups.setdefault(name.split(".", 1)[0], []).append(index)
    return groups


EE_POSITION, EE_ROTATION = "ee_pos", "ee_rot"


def end_effector_indices(groups: dict[str, list[int]]) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Action indices of the end-effector position and rotation: groups ``ee_pos``, ``ee_rot``.

    Data with end-effector targets names those action values ``ee_pos.x`` ... and
    ``ee_rot.*``; without them, the end-effector metrics are left out.
    """
    return tuple(groups.get(EE_POSITION, ())), tuple(groups.get(EE_ROTATION, ()))
