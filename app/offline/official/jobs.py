"""Official checkpoints in offline jobs: what an ``inspect`` job stores, and ``evaluate``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from app.offline.official.evaluate import open_official
from app.offline.official.formats import OfficialCheckpoint
from app.offline.official.inference import CAMERA_PREPROCESS, MODEL_IMAGE_SIZE, STATE_STEP
from app.offline.official.stats import ACTION_KEYS, GROUP_SIZES


def io_spec(ckpt: OfficialCheckpoint) -> dict[str, Any]:
    """The I/O a registry shows: state history, chunk, cameras, touch, joint groups."""
    cfg = ckpt.config
    height, width = MODEL_IMAGE_SIZE if cfg.family == "vitacformer" else (0, 0)
    spec = {
        "state_dim": cfg.action_dim,
        "action_dim": cfg.action_dim,
        "state_history": cfg.state_input_dim // cfg.action_dim,
        "state_step": STATE_STEP if cfg.family == "vitacformer" else 1,
        "chunk_size": cfg.chunk_size,
        "cameras": [
            {"name": c, "height": height, "width": width, "preprocess": c in CAMERA_PREPROCESS}
            for c in cfg.camera_names
        ],
        "tactile_dim": cfg.tactile_dim if cfg.tactile else 0,
        "tactile_history": cfg.tactile_frames if cfg.tactile else 0,
        "tactile_future": cfg.tactile_frames if cfg.tactile else 0,
    }
    if cfg.family == "vitacformer":
        offsets, groups = 0, {}
        for key, size in zip(ACTION_KEYS, GROUP_SIZES, strict=True):
            groups[key.split("/")[2]] = list(range(offsets, offsets + size))
            offsets += size
        spec["joint_groups"] = groups
    return spec


def inspect_official(path: str | Path) -> dict[str, Any] | None:
    """The inspection result for an official checkpoint, or None when the file is not one."""
    ckpt = open_official(Path(path))
    if ckpt is None:
        return None
    described = ckpt.describe()
    provenance = {
        k: described[k] for k in ("epoch", "global_step", "selection", "metric_name", "metric") if k in described
    }
    return {
        **described,
        "source_format": ckpt.format,
        "policy": ckpt.config.family,
        "io_spec": io_spec(ckpt),
        "provenance": provenance,
    }
