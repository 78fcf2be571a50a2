"""Training: the curriculum switch, what the checkpoint records, the held-out split."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from app.offline.checkpoints import load_checkpoint
from app.offline.datasets import open_dataset
from app.offline.errors import DatasetError
from app.offline.models import build_policy
from app.offline.train import (
    TrainOptions,
    curriculum_switch_step,
    make_spec,
    split_episodes,
    train_policy,
)
from tests.offline.factories import TINY, random_batch, tiny_spec


def test_curriculum_switches_to_predicted_touch_at_75_percent(
    tmp_path: Path, dataset_dir: Path
) -> None:
    result = train_policy(
        dataset_dir, tmp_path / "ck", TrainOptions("vitacformer", steps=8, model=TINY)
    )
    assert [h["teacher_forcing"] for h in result.history] == [True] * 6 + [False] * 2
    assert result.provenance["curriculum"] == {
        "mode": "hard_switch",
        "teacher_forcing_fraction": 0.75,
        "switch_step": 6,
    }
    assert curriculum_switch_step(100, 0.75) == 75 and curriculum_switch_step(10, 0.5) == 5
    assert curriculum_switch_step(10, 0.0) == 0 and curriculum_switch_step(10, 1.0) == 10


def test_teacher_forcing_feeds_ground_truth_touch_to_the_action_decoder() -> None:
    spec = tiny_spec()
    model = build_policy("vitacformer", spec, TINY).eval()
    batch = random_batch(spec)
    other = {**batch, "future_tactile": batch["future_tactile"] + 3.0}
    with torch.inference_mode():
        forced, forced_other = (
            model(batch, teacher_forcing=True),
            model(other, teacher_forcing=True),
        )
        own, own_other = model(batch), model(other)
    assert not torch.allclose(forced.actions, forced_other.actions)  # reads the given touch
    assert torch.equal(own.actions, own_other.actions)  # ignores it: uses its prediction
    assert not torch.allclose(own.actions, forced.actions)


def test_checkpoint_records_what_it_was_trained_on(tmp_path: Path, dataset_dir: Path) -> None:
    result = train_policy(
        dataset_dir, tmp_path / "ck", TrainOptions("act", steps=3, seed=5, model=TINY)
    )
    assert sorted(p.name for p in (tmp_path / "ck").iterdir()) == [
        "config.json",
        "model.safetensors",
        "normalization.json",
        "provenance.json",
    ]
    saved = json.loads((tmp_path / "ck/provenance.json").read_text())
    trained, held = saved["training_episodes"], saved["held_out_episodes"]
    assert (
        sorted(trained + held) == list(range(10))
        and len(held) == 2
        and not set(trained) & set(held)
    )
    (trained_again, held_again) = split_episodes(list(range(10)), 0.2, seed=5)
    assert (trained, held) == (trained_again, held_again)
    hashes = {str(e.index): e.content_hash() for e in open_dataset(dataset_dir).load(trained, [])}
    assert saved["training_episode_hashes"] == hashes
    assert saved["dataset"]["content_hash"] == open_dataset(dataset_dir).record.content_hash
    assert (saved["seed"], saved["step"], saved["policy"]) == (5, 3, "act")
    assert saved["curriculum"]["mode"] == "none"
    commit = saved["code_commit"]
    assert commit is None or len(commit.removesuffix("-dirty")) == 40
    loaded = load_checkpoint(tmp_path / "ck")
    assert loaded.provenance == result.provenance
    assert loaded.spec.joint_groups == {"arm": [0, 1], "hand": [2, 3]}
    assert loaded.spec.camera_names == ["top", "wrist"] and loaded.spec.tactile_dim == 0


def test_given_episodes_are_the_training_set(tmp_path: Path, dataset_dir: Path) -> None:
    options = TrainOptions("act-tactile", steps=2, episodes=[1, 3, 3], model=TINY)
    provenance = train_policy(dataset_dir, tmp_path / "ck", options).provenance
    assert provenance["training_episodes"] == [1, 3]
    assert provenance["held_out_episodes"] == [0, 2, 4, 5, 6, 7, 8, 9]
    with pytest.raises(DatasetError, match=r"episodes \[42\] are not in the dataset"):
        train_policy(dataset_dir, tmp_path / "x", TrainOptions("act", steps=1, episodes=[42]))


def test_end_effector_targets_are_found_by_name(dataset_dir: Path) -> None:
    names = ["arm.j1", "ee_pos.x", "ee_pos.y", "ee_pos.z", "ee_rot.yaw"]
    record = replace(open_dataset(dataset_dir).record, action_dim=5, action_names=names)
    spec = make_spec(record, TrainOptions("act", steps=1))
    assert (spec.ee_position, spec.ee_rotation) == ((1, 2, 3), (4,))
    assert make_spec(open_dataset(dataset_dir).record, TrainOptions("act", 1)).ee_position == ()
