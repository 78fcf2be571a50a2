"""Inputs and outputs built as the official inference builds them, for frames of an episode.

ViTacFormer (``dataset/data_tactile.py`` test pipeline + ``inference.py``):

- state: the five joint groups at frames t-15, t-12, …, t (every 3rd frame, 6 frames),
  normalised per group, hand joints masked (mask ``HAND_MASK`` at indices 7 and 35), flattened
  frame-major to 6 x 58 = 348 values;
- tactile: 20 sensors x 3 at frames t-17 … t (18 frames), concatenated with the same window
  minus its first frame (absolute + relative = 120), normalised, flattened to 2160;
- cameras: head cameras resized to 180x320, wrist fisheye cameras cropped to rows 27:552,
  columns 103:660, flipped on both axes and resized to 256x280 (``cv2.resize``), scaled to
  [0, 1], ImageNet-normalised, then resized to 224x320 (bilinear, antialiased, as
  torchvision's ``resize`` on tensors);
- output: relative actions unnormalised per group plus the last state = absolute joint
  targets; the predicted future tactile, unnormalised with the ``…/next`` statistics.

ACT (``imitate_episodes.py``): qpos -> (qpos - mean)/std; images /255 in CHW, ImageNet-normalised
inside the policy; actions -> a*std + mean (absolute targets).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import h5py
import numpy as np
import torch
import torch.nn.functional as F

from app.offline.errors import DatasetError, EvaluationError
from app.offline.official import episodes as ep
from app.offline.official.formats import OfficialCheckpoint
from app.offline.official.stats import (
    ACTION_KEYS,
    ACTION_REL_KEYS,
    GROUP_SIZES,
    STATE_KEYS,
    TACTILE_KEY,
    TACTILE_NEXT_KEY,
    require_keys,
)

IMAGENET_MEAN, IMAGENET_STD = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])
MODEL_IMAGE_SIZE = (224, 320)
HAND_MASK = (0, 1, 1, 1, 0, 1, 1, 1, 0, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1)
HAND_STARTS = (7, 35)
STATE_STEP = 3
TACTILE_SENSORS = tuple(
    f"/observe/tactile/{side}_{finger}/{kind}"
    for side in ("right", "left")
    for finger in ("thumb", "index", "middle", "ring", "little")
    for kind in ("force", "torque")
)
# Per camera: (crop rows/columns as [r0, c0, r1, c1], flip both axes, size (h, w)).
CAMERA_PREPROCESS = {
    "/observe/vision/head/stereo/lefteye/rgb": (None, False, (180, 320)),
    "/observe/vision/head/stereo/righteye/rgb": (None, False, (180, 320)),
    "/observe/vision/right_wrist/fisheye/rgb": ((27, 103, 552, 660), True, (256, 280)),
    "/observe/vision/left_wrist/fisheye/rgb": ((27, 103, 552, 660), True, (256, 280)),
}


@dataclass
class Prediction:
    """Per frame: absolute action chunk, predicted tactile (or None), the dataset's chunk."""

    frames: list[int]
    actions: np.ndarray
    tactile: np.ndarray | None
    truth: np.ndarray
    reference: np.ndarray
    seconds_per_window: list[float]
    tactile_l1: np.ndarray | None = None
    tactile_hold_l1: np.ndarray | None = None


def preprocess_camera(image: np.ndarray, name: str) -> np.ndarray:
    """Crop/flip/resize as configured, /255, ImageNet-normalise; (3, H, W) float32."""
    crop, flip, size = CAMERA_PREPROCESS.get(name, (None, False, None))
    if crop is not None:
        image = image[crop[0] : crop[2], crop[1] : crop[3]]
    if flip:
        image = cv2.flip(image, -1)
    if size is not None:
        image = cv2.resize(image, (size[1], size[0]))
    scaled = (image / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
    return scaled.transpose(2, 0, 1).astype(np.float32)


def resize_for_model(images: torch.Tensor) -> torch.Tensor:
    """(N, 3, h, w) -> (N, 3, 224, 320), bilinear with antialiasing."""
    return F.interpolate(images, size=MODEL_IMAGE_SIZE, mode="bilinear", align_corners=False, antialias=True)


def _masked_state(window: torch.Tensor, ckpt: OfficialCheckpoint) -> torch.Tensor:
    """Normalise (frames, 58) per joint group, mask hand joints, flatten frame-major."""
    parts = torch.split(window, GROUP_SIZES, dim=-1)
    normed = torch.cat([ckpt.stats.affine[k].normalize(p) for k, p in zip(STATE_KEYS, parts, strict=True)], -1)
    mask = torch.tensor(HAND_MASK, dtype=normed.dtype)
    for start in HAND_STARTS:
        normed[..., start : start + len(mask)] *= mask
    return normed.reshape(-1)


def _tactile_window(file: h5py.File, frame: int, frames: int) -> np.ndarray:
    """(frames, 120): 20 sensors x 3 absolute, then the same minus the window's first frame."""
    offsets = range(-(frames - 1), 1)
    absolute = np.concatenate([ep.plain_window(file, k, frame, offsets) for k in TACTILE_SENSORS], -1)
    return np.concatenate([absolute, absolute - absolute[0]], -1)


def vitacformer_inputs(file: h5py.File, frame: int, ckpt: OfficialCheckpoint) -> dict[str, torch.Tensor]:
    """One frame's model inputs, reference state and dataset chunk (ViTacFormer)."""
    cfg = ckpt.config
    history = cfg.state_input_dim // cfg.action_dim
    offsets = range(-(history - 1) * STATE_STEP, 1, STATE_STEP)
    window = np.concatenate([ep.state_window(file, k, frame, offsets) for k in STATE_KEYS], -1)
    truth = np.concatenate([ep.action_window(file, k, frame, cfg.chunk_size) for k in ACTION_KEYS], -1)
    cams = [torch.from_numpy(preprocess_camera(ep.camera_image(file, c, frame), c)) for c in cfg.camera_names]
    inputs = {
        "state": _masked_state(torch.from_numpy(window), ckpt),
        "images": torch.cat([resize_for_model(c[None]) for c in cams]),
        "reference": torch.from_numpy(window[-1]),
        "truth": torch.from_numpy(truth),
    }
    if cfg.tactile:
        tactile = torch.from_numpy(_tactile_window(file, frame, cfg.tactile_frames))
        inputs["tactile"] = ckpt.stats.affine[TACTILE_KEY].normalize(tactile).reshape(-1)
        inputs.update(_future_touch(file, frame, cfg.tactile_frames, tactile[-1, : tactile.shape[1] // 2], ckpt))
    return inputs


def _future_touch(file: h5py.File, frame: int, frames: int, current: torch.Tensor, ckpt: OfficialCheckpoint) -> dict:
    """The dataset's next ``frames`` tactile frames (abs + relative to the first, as the official
    ``…/next`` target) and the hold-still guess (current touch repeated), both normalised."""
    nxt = ckpt.stats.affine[TACTILE_NEXT_KEY]
    future = np.concatenate([ep.plain_window(file, k, frame, range(frames)) for k in TACTILE_SENSORS], -1)
    held = current.numpy()[None].repeat(frames, 0)
    pack = lambda x: torch.from_numpy(np.concatenate([x, x - x[0]], -1))  # noqa: E731
    return {"tactile_truth": nxt.normalize(pack(future)), "tactile_hold": nxt.normalize(pack(held))}


def vitacformer_outputs(ckpt: OfficialCheckpoint, a_hat: torch.Tensor, reference: torch.Tensor, tactile_hat):  # noqa: ANN001, ANN201
    """Relative actions -> absolute joint targets; predicted tactile -> raw units."""
    parts = torch.split(a_hat, GROUP_SIZES, dim=-1)
    relative = torch.cat([ckpt.stats.affine[k].unnormalize(p) for k, p in zip(ACTION_REL_KEYS, parts, strict=True)], -1)
    actions = relative + reference[:, None, :]
    if tactile_hat is None:
        return actions, None
    nxt = ckpt.stats.affine.get(TACTILE_NEXT_KEY)
    return actions, (nxt.unnormalize(tactile_hat) if nxt else tactile_hat)


def act_inputs(file: h5py.File, frame: int, ckpt: OfficialCheckpoint) -> dict[str, torch.Tensor]:
    """One frame's inputs for the original ACT: normalised qpos, images /255 then ImageNet."""
    act = ckpt.stats.act
    qpos = np.asarray(file["/observations/qpos"][frame])
    images = np.stack([np.asarray(file[f"/observations/images/{c}"][frame]) for c in ckpt.config.camera_names])
    images = torch.from_numpy(images.transpose(0, 3, 1, 2) / 255.0).float()
    mean, std = torch.tensor([0.485, 0.456, 0.406])[:, None, None], torch.tensor([0.229, 0.224, 0.225])[:, None, None]
    actions = np.asarray(file["/action"])
    rows = ep.closest_indices(len(actions), frame, range(ckpt.config.chunk_size))
    return {
        "state": torch.from_numpy((qpos - act["qpos_mean"]) / act["qpos_std"]).float(),
        "images": (images - mean) / std,
        "truth": torch.from_numpy(actions[rows].astype(np.float32)),
        "reference": torch.from_numpy(qpos.astype(np.float32)),
    }


def check_stats(ckpt: OfficialCheckpoint) -> None:
    """The statistics this checkpoint needs, present and of the right sizes."""
    if ckpt.stats is None:
        raise EvaluationError(
            f"{ckpt.path.name}: no dataset_stats.pkl beside it; the official code writes one into the run directory"
        )
    if ckpt.config.family == "act":
        if ckpt.stats.act is None:
            raise EvaluationError(f"{ckpt.stats.path.name} holds ViTacFormer statistics, not ACT's qpos/action stats")
        return
    require_keys(ckpt.stats, STATE_KEYS + ACTION_REL_KEYS, GROUP_SIZES * 2)
    if ckpt.config.tactile:
        require_keys(ckpt.stats, (TACTILE_KEY, TACTILE_NEXT_KEY), (ckpt.config.tactile_dim,) * 2)


@torch.inference_mode()
def predict_frames(ckpt: OfficialCheckpoint, episode: Path, frames: list[int], batch_size: int = 8) -> Prediction:
    """Run the policy on frames of one episode, ``batch_size`` windows per forward pass."""
    check_stats(ckpt)
    build = act_inputs if ckpt.config.family == "act" else vitacformer_inputs
    out: dict[str, list] = {k: [] for k in ("actions", "tactile", "truth", "reference", "seconds", "touch", "hold")}
    with h5py.File(episode, "r") as file:
        _check_frames(file, frames, ckpt)
        for start in range(0, len(frames), batch_size):
            began = time.perf_counter()
            batch = [build(file, t, ckpt) for t in frames[start : start + batch_size]]
            stacked = {k: torch.stack([b[k] for b in batch]) for k in batch[0]}
            actions, tactile = _run(ckpt, stacked)
            out["seconds"] += [(time.perf_counter() - began) / len(batch)] * len(batch)
            for key, value in (("actions", actions), ("truth", stacked["truth"]), ("reference", stacked["reference"])):
                out[key].append(value.numpy())
            if tactile is not None:
                out["tactile"].append(tactile.numpy())
                predicted = ckpt.stats.affine[TACTILE_NEXT_KEY].normalize(tactile)
                out["touch"].append((predicted - stacked["tactile_truth"]).abs().mean((1, 2)).numpy())
                out["hold"].append((stacked["tactile_hold"] - stacked["tactile_truth"]).abs().mean((1, 2)).numpy())
    joined = {k: np.concatenate(out[k]) for k in ("actions", "truth", "reference")}
    tactile = np.concatenate(out["tactile"]) if out["tactile"] else None
    touch = (np.concatenate(out["touch"]), np.concatenate(out["hold"])) if out["touch"] else (None, None)
    return Prediction(frames, joined["actions"], tactile, joined["truth"], joined["reference"], out["seconds"], *touch)


def _run(ckpt: OfficialCheckpoint, batch: dict[str, torch.Tensor]):  # noqa: ANN202
    """One forward pass; outputs in the dataset's action space."""
    device = next(ckpt.policy.parameters()).device
    tactile = batch.get("tactile")
    a_hat, tactile_hat = ckpt.policy(
        batch["state"].to(device), batch["images"].to(device), None if tactile is None else tactile.to(device)
    )
    a_hat, tactile_hat = a_hat.cpu(), None if tactile_hat is None else tactile_hat.cpu()
    if ckpt.config.family == "act":
        act = ckpt.stats.act
        return torch.from_numpy(a_hat.numpy() * act["action_std"] + act["action_mean"]), None
    return vitacformer_outputs(ckpt, a_hat, batch["reference"], tactile_hat)


def _check_frames(file: h5py.File, frames: list[int], ckpt: OfficialCheckpoint) -> None:
    """Frames within the episode; cameras the checkpoint reads present."""
    if ckpt.config.family == "act":
        length = file["/observations/qpos"].shape[0] if "/observations/qpos" in file else 0
    else:
        length = ep.episode_length(file, STATE_KEYS[0]) if ep.index_key(STATE_KEYS[0]) in file else 0
    if length == 0:
        raise DatasetError(f"{Path(file.filename).name} is not an official {ckpt.config.family} episode (no state)")
    bad = [t for t in frames if not 0 <= t < length]
    if bad:
        raise DatasetError(f"frame {bad[0]} is outside the episode (frames 0..{length - 1})")
