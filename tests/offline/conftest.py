"""Shared fixtures for offline evaluation: a synthetic dataset and a checkpoint trained on it."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from app.offline.synth import synthesize
from app.offline.train import TrainOptions, train_policy
from tests.offline.factories import TINY

# One torch thread per test process: CI runs two pytest workers on two cores, and torch's
# spinning threads slow each other down badly when there are more threads than cores.
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def dataset_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Ten synthetic episodes in LeRobot v3 layout (do not modify: copy first)."""
    return synthesize(tmp_path_factory.mktemp("data") / "lerobot", episodes=10, seed=0)


@pytest.fixture(scope="session")
def quick_checkpoint(dataset_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ViTacFormer trained for a few steps: a valid checkpoint, not a good one."""
    out = tmp_path_factory.mktemp("ckpt") / "quick"
    train_policy(dataset_dir, out, TrainOptions(policy="vitacformer", steps=4, model=TINY))
    return out
