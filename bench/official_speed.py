"""Windows per second of official checkpoints at their real sizes on this machine's CPU.

Real-size ViTacFormer (tactile, format 3; 397 tensors, 94.0M values) and original ACT
(344 tensors, 84.0M values; 4 cameras 480x640 as on ALOHA), random weights in the official
container, evaluated through the same code path as ``vitaceval evaluate`` on synthetic
official-layout episodes. Prints windows/s per batch size, for the input pipeline alone and
end to end (inputs + forward + outputs).

    python bench/official_speed.py [--windows 8] [--batch-sizes 1,4,8] [--threads N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import h5py
import torch

from app.offline.official import synth
from app.offline.official.evaluate import open_official
from app.offline.official.inference import act_inputs, predict_frames, vitacformer_inputs
from app.offline.official.models import OfficialConfig, OfficialPolicy


def _vitacformer(root: Path) -> tuple[Path, Path]:
    """A real-size ViTacFormer run directory and a 40-frame episode."""
    state = OfficialPolicy(OfficialConfig("vitacformer", tactile=True)).state_dict()
    ckpt = synth.save_vitacformer(root / "vitac", state, {"nheads": 8, "use_tactile": True})
    episode = synth.write_vitacformer_episode(root / "vitac_data" / "episode_0.hdf5", frames=40)
    return ckpt, episode


def _act(root: Path) -> tuple[Path, Path]:
    """A real-size ACT file with 4 cameras named in config.json, and a 40-frame episode."""
    cams = ("cam_high", "cam_low", "cam_left_wrist", "cam_right_wrist")
    state = OfficialPolicy(OfficialConfig("act", action_dim=14, state_input_dim=14, camera_names=cams)).state_dict()
    ckpt = synth.save_act(root / "act", state)
    (root / "act" / "config.json").write_text(
        '{"policy_config": {"nheads": 8, "camera_names": ["cam_high", "cam_low", "cam_left_wrist", "cam_right_wrist"]}}'
    )
    episode = synth.write_act_episode(root / "act_data" / "episode_0.hdf5", cameras=cams, frames=40, size=(480, 640))
    return ckpt, episode


def _measure(name: str, ckpt_path: Path, episode: Path, windows: int, batch_sizes: list[int]) -> None:
    """Print input-only and end-to-end windows/s for each batch size."""
    ckpt = open_official(ckpt_path)
    frames = list(range(0, 40, max(1, 40 // windows)))[:windows]
    build = act_inputs if ckpt.config.family == "act" else vitacformer_inputs
    with h5py.File(episode, "r") as file:
        began = time.perf_counter()
        for t in frames:
            build(file, t, ckpt)
        inputs = len(frames) / (time.perf_counter() - began)
    predict_frames(ckpt, episode, frames[:1], 1)  # warm-up
    for batch in batch_sizes:
        began = time.perf_counter()
        predict_frames(ckpt, episode, frames, batch)
        rate = len(frames) / (time.perf_counter() - began)
        print(f"{name:12s} batch {batch:2d}: {rate:6.3f} windows/s end to end ({inputs:6.1f} windows/s inputs only)")


def main() -> None:
    """Build the checkpoints, measure, print."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, default=8)
    parser.add_argument("--batch-sizes", default="1,4,8")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--only", choices=("vitacformer", "act"), default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    sizes = [int(b) for b in args.batch_sizes.split(",")]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {args.windows} windows")
    with tempfile.TemporaryDirectory() as tmp:
        for name, make in (("vitacformer", _vitacformer), ("act", _act)):
            if args.only in (None, name):
                _measure(name, *make(Path(tmp)), args.windows, sizes)


if __name__ == "__main__":
    main()
