"""Run inside the lerobot worker environment by the tests: the real lerobot makes a tiny dataset,
trains tiny ACT and Diffusion Policy checkpoints, and computes lerobot's own prediction.

    python lerobot_tools.py dataset OUT
    python lerobot_tools.py train POLICY DATASET OUT
    python lerobot_tools.py reference CHECKPOINT DATASET EPISODE FRAME SEED OUT.json
    python lerobot_tools.py config TYPE OUT        (config.json only, saved by lerobot's config class)

Nothing of vitaceval is imported here.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

LENGTHS = (16, 12, 14)
FPS = 10
HEIGHT, WIDTH = 24, 32
TASKS = ("push the block", "lift the block")
# Tiny networks: a few seconds of training on a CPU, still lerobot's own classes.
POLICY_ARGS = {
    "act": ["--policy.chunk_size=5", "--policy.n_action_steps=5", "--policy.dim_model=32",
            "--policy.n_heads=2", "--policy.dim_feedforward=64", "--policy.n_encoder_layers=1",
            "--policy.n_decoder_layers=1", "--policy.latent_dim=8", "--policy.n_vae_encoder_layers=1",
            "--policy.pretrained_backbone_weights=null"],
    "diffusion": ["--policy.n_obs_steps=2", "--policy.horizon=8", "--policy.n_action_steps=4",
                  "--policy.down_dims=[16,32]", "--policy.diffusion_step_embed_dim=16",
                  "--policy.num_train_timesteps=10", "--policy.num_inference_steps=3",
                  "--policy.crop_shape=null", "--policy.spatial_softmax_num_keypoints=8",
                  "--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true"],
}


def frame(episode: int, t: int) -> dict:
    """One frame: a moving square, state and action that follow it."""
    image = np.full((HEIGHT, WIDTH, 3), 40, np.uint8)
    x = (2 + t + 3 * episode) % (WIDTH - 6)
    image[8:14, x : x + 6] = (230, 60, 20 + 40 * episode)
    phase = 0.3 * t + episode
    state = np.array([np.sin(phase), np.cos(phase), x / WIDTH, episode / 3], np.float32)
    action = np.array([np.sin(phase + 0.3), np.cos(phase + 0.3), (x + 1) / WIDTH, 0.5], np.float32)
    return {"observation.state": state, "action": action, "observation.images.top": image,
            "task": TASKS[episode % 2]}


def make_dataset(out: Path) -> None:
    """Three episodes recorded with LeRobotDataset.create / add_frame / save_episode."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    names = ["x", "y", "block", "phase"]
    features = {
        "observation.state": {"dtype": "float32", "shape": (4,), "names": names},
        "action": {"dtype": "float32", "shape": (4,), "names": names},
        "observation.images.top": {"dtype": "image", "shape": (HEIGHT, WIDTH, 3),
                                   "names": ["height", "width", "channels"]},
    }
    dataset = LeRobotDataset.create(repo_id="vitaceval/tiny", fps=FPS, root=out, features=features,
                                    use_videos=False, image_writer_threads=0, robot_type="tiny")
    for episode, length in enumerate(LENGTHS):
        for t in range(length):
            dataset.add_frame(frame(episode, t))
        dataset.save_episode()
    dataset.finalize()


def train(policy: str, dataset: Path, out: Path) -> None:
    """lerobot-train, on the CPU, two episodes, a few steps."""
    command = [sys.executable, "-m", "lerobot.scripts.lerobot_train", f"--policy.type={policy}",
               "--dataset.repo_id=vitaceval/tiny", f"--dataset.root={dataset}",
               "--dataset.episodes=[0,1]", f"--output_dir={out}", "--steps=3", "--batch_size=4",
               "--num_workers=0", "--save_freq=3", "--log_freq=1", "--seed=7",
               "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false",
               *POLICY_ARGS[policy]]
    env = dict(os.environ, HF_HUB_OFFLINE="1", HF_DATASETS_OFFLINE="1")
    subprocess.run(command, check=True, env=env)


def reference(checkpoint: Path, dataset: Path, episode: int, frame_index: int, seed: int, out: Path) -> None:
    """lerobot's own call: its dataset item (history by delta_timestamps), processors, the chunk."""
    import torch
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    config = PreTrainedConfig.from_pretrained(checkpoint)
    config.device = "cpu"
    policy = get_policy_class(config.type).from_pretrained(checkpoint, config=config).eval()
    pre, post = make_pre_post_processors(policy_cfg=config, pretrained_path=str(checkpoint))
    steps = getattr(config, "n_obs_steps", 1)
    deltas = None
    if steps > 1:
        history = [i / FPS for i in range(1 - steps, 1)]
        deltas = {key: history for key in config.input_features}
    data = LeRobotDataset("vitaceval/tiny", root=dataset, delta_timestamps=deltas)
    start = int(data.meta.episodes[episode]["dataset_from_index"])
    item = data[start + frame_index]
    batch = {k: (v.unsqueeze(0) if isinstance(v, torch.Tensor) else v) for k, v in item.items()
             if k in config.input_features or k == "task"}
    batch["task"] = [item["task"]]
    policy.reset()
    with torch.inference_mode():
        batch = pre(batch)
        torch.manual_seed(seed)
        chunk = policy.predict_action_chunk(batch)
        actions = post(chunk)
    out.write_text(json.dumps({"actions": actions[0].float().numpy().tolist()}))


def config(policy_type: str, out: Path) -> None:
    """A policy's config.json as lerobot saves it (π0, SmolVLA: their weights cannot be had here)."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.factory import make_policy_config

    made = make_policy_config(
        policy_type, device="cpu", push_to_hub=False,
        input_features={"observation.state": PolicyFeature(FeatureType.STATE, (4,)),
                        "observation.images.top": PolicyFeature(FeatureType.VISUAL, (3, HEIGHT, WIDTH))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (4,))})
    out.mkdir(parents=True, exist_ok=True)
    made._save_pretrained(out)


if __name__ == "__main__":
    verb, *args = sys.argv[1:]
    if verb == "dataset":
        make_dataset(Path(args[0]))
    elif verb == "train":
        train(args[0], Path(args[1]), Path(args[2]))
    elif verb == "config":
        config(args[0], Path(args[1]))
    elif verb == "reference":
        reference(Path(args[0]), Path(args[1]), int(args[2]), int(args[3]), int(args[4]), Path(args[5]))
    else:
        raise SystemExit(f"unknown verb {verb!r}")
