"""Offline evaluation: beating the trivial predictor, held-out episodes only, clear refusals."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from safetensors.torch import load_file

from app.offline.errors import IncompatibleDatasetError, MissingColumnsError, TrainingEpisodesError
from app.offline.evaluate import run_evaluation
from app.offline.metrics import ErrorTotals
from app.offline.synth import synthesize
from app.offline.train import TrainOptions, train_policy
from tests.offline.factories import TINY, tiny_spec


@pytest.mark.slow
def test_trained_vitacformer_beats_the_trivial_predictor(tmp_path: Path) -> None:
    """Synthetic data -> 300 training steps -> evaluation on the held-out episodes.

    30 demonstrations (24 to train on): with fewer, the model learns the training scenes'
    touch but not yet the held-out ones'.
    """
    dataset = synthesize(tmp_path / "data", episodes=30, seed=0)
    result = train_policy(dataset, tmp_path / "ck", TrainOptions("vitacformer", steps=300))
    report = run_evaluation(tmp_path / "ck", dataset)
    model, trivial = report["metrics"], report["trivial"]
    assert report["episodes"] == result.provenance["held_out_episodes"]
    assert len(report["episodes"]) == 6
    assert model["action_l1"] < 0.8 * trivial["action_l1"]
    assert model["tactile_l1"] < 0.95 * trivial["tactile_l1"]
    # Holding the last action is good one step ahead and worse along the chunk.
    steps = trivial["action_l1_by_step"]
    assert steps[0] < steps[-1]
    json.dumps(report, allow_nan=False)


def test_report_has_the_promised_fields(quick_checkpoint: Path, dataset_dir: Path) -> None:
    seen: list[float] = []
    report = run_evaluation(quick_checkpoint, dataset_dir, progress=seen.append)
    for section in ("metrics", "trivial"):
        for key in ("action_l1", "action_l1_joint", "tactile_l1", "tactile_l1_std"):
            assert isinstance(report[section][key], float)
        assert set(report[section]["action_l1_by_group"]) == {"arm", "hand"}
        assert "ee_position_l2" not in report[section]  # the synthetic data has no end effector
    latency = report["latency_ms"]
    assert 0 < latency["p50"] <= latency["p95"] and latency["budget_ms"] == 100.0
    assert report["throughput"]["episodes_per_s"] > 0 and report["throughput"]["windows"] == 128
    assert seen == sorted(seen) and seen[-1] == 1.0
    trace = report["traces"][0]
    assert len(trace["frame"]) == 64 and len(trace["action"]["predicted"][0]) == 4
    assert len(trace["tactile"]["recorded"]) == 64
    assert len(report["per_episode"]) == len(report["episodes"]) == 2
    json.dumps(report, allow_nan=False)


def test_training_episodes_are_refused_unless_allowed(
    quick_checkpoint: Path, dataset_dir: Path
) -> None:
    provenance = json.loads((quick_checkpoint / "provenance.json").read_text())
    trained, held = provenance["training_episodes"], provenance["held_out_episodes"]
    assert run_evaluation(quick_checkpoint, dataset_dir)["episodes"] == held
    with pytest.raises(TrainingEpisodesError, match=rf"episodes \[{trained[0]}\] were used"):
        run_evaluation(quick_checkpoint, dataset_dir, episodes=[held[0], trained[0]])
    allowed = run_evaluation(
        quick_checkpoint, dataset_dir, episodes=trained[:2], allow_training_episodes=True
    )
    assert allowed["episodes"] == trained[:2] and allowed["training_overlap"] == trained[:2]


def test_training_episodes_are_recognised_in_another_copy_of_the_data(
    tmp_path: Path, quick_checkpoint: Path
) -> None:
    """Same demonstrations as ACT hdf5 files: another dataset hash, same episode content."""
    copy = synthesize(tmp_path / "act", fmt="act-hdf5", episodes=10, seed=0)
    provenance = json.loads((quick_checkpoint / "provenance.json").read_text())
    report = run_evaluation(quick_checkpoint, copy)
    assert report["episodes"] == provenance["held_out_episodes"]
    assert report["excluded_training_episodes"] == provenance["training_episodes"]
    with pytest.raises(TrainingEpisodesError, match="same content"):
        run_evaluation(quick_checkpoint, copy, episodes=provenance["training_episodes"][:1])


def test_legacy_state_dict_with_dataset_stats_is_evaluated(
    tmp_path: Path, quick_checkpoint: Path, dataset_dir: Path
) -> None:
    """An older run: a raw state dict and dataset_stats.pkl, no config naming the cameras."""
    weights = load_file(str(quick_checkpoint / "model.safetensors"))
    torch.save({f"model.{k}": v for k, v in weights.items()}, tmp_path / "policy_best.ckpt")
    stats = json.loads((quick_checkpoint / "normalization.json").read_text())["features"]
    arrays = {k: {s: np.asarray(v) for s, v in stat.items()} for k, stat in stats.items()}
    (tmp_path / "dataset_stats.pkl").write_bytes(pickle.dumps(arrays))
    legacy = run_evaluation(
        tmp_path / "policy_best.ckpt", dataset_dir, allow_training_episodes=True
    )
    native = run_evaluation(quick_checkpoint, dataset_dir, allow_training_episodes=True)
    assert legacy["checkpoint"]["source_format"] == "vitacformer-legacy"
    assert "does not name its cameras" in legacy["warnings"][0]
    assert "does not record its training episodes" in legacy["warnings"][1]
    assert native["warnings"] == []
    assert legacy["metrics"]["action_l1"] == pytest.approx(native["metrics"]["action_l1"])
    assert legacy["metrics"]["tactile_l1"] == pytest.approx(native["metrics"]["tactile_l1"])


def test_data_of_other_shapes_is_refused(tmp_path: Path, quick_checkpoint: Path) -> None:
    copy = synthesize(tmp_path / "act", fmt="act-hdf5", episodes=3, seed=3)
    for path in copy.glob("*.hdf5"):
        with h5py.File(path, "a") as handle:
            qpos = handle["observations/qpos"][()]
            del handle["observations/qpos"]
            handle["observations/qpos"] = np.concatenate([qpos, qpos[:, :1]], axis=1)
    with pytest.raises(IncompatibleDatasetError, match="state has 5 values per frame.*expects 4"):
        run_evaluation(quick_checkpoint, copy)


def test_touch_policy_on_data_without_touch_is_refused(
    tmp_path: Path, quick_checkpoint: Path, dataset_dir: Path
) -> None:
    copy = shutil.copytree(dataset_dir, tmp_path / "copy")
    for path in copy.glob("data/*/*.parquet"):
        pq.write_table(pq.read_table(path).drop_columns(["observation.tactile"]), path)
    with pytest.raises(MissingColumnsError, match="lacks observation.tactile"):
        run_evaluation(quick_checkpoint, copy)


def test_policy_without_touch_reports_no_touch_metrics(tmp_path: Path, dataset_dir: Path) -> None:
    train_policy(dataset_dir, tmp_path / "act", TrainOptions("act", steps=2, model=TINY))
    report = run_evaluation(tmp_path / "act", dataset_dir, latency_samples=2)
    assert report["metrics"]["tactile_l1"] is None and report["trivial"]["tactile_l1"] is None
    assert (
        isinstance(report["metrics"]["action_l1"], float) and "tactile" not in report["traces"][0]
    )


def test_error_totals_by_hand() -> None:
    """Two episodes, known errors: normalised, joint units, groups, steps, end effector."""
    spec = tiny_spec(
        action_dim=3,
        chunk_size=2,
        joint_groups={"xy": [0, 1], "grip": [2]},
        ee_position=(0, 1),
        tactile_future=2,
        tactile_dim=1,
    )
    totals = ErrorTotals(2, spec, np.array([1.0, 2.0, 10.0]), tactile=True)
    target = torch.zeros(2, 2, 3)
    pred = torch.tensor([[[3.0, 4.0, 1.0], [3.0, 4.0, 1.0]], [[0.0, 0.0, 2.0], [9.0, 9.0, 9.0]]])
    valid = torch.tensor([[True, True], [True, False]])  # the last step is past the end
    totals.add_actions(pred, target, valid, torch.tensor([0, 1]))
    touch = torch.tensor([[[0.5], [1.5]], [[1.0], [1.0]]])
    totals.add_tactile(touch, torch.zeros(2, 2, 1), valid, torch.tensor([0, 1]))
    first, second = totals.per_episode()
    assert first["action_l1"] == pytest.approx(8 / 3)
    assert first["action_l1_joint"] == pytest.approx((3 + 8 + 10) / 3)
    assert first["action_l1_by_group"]["xy"] == {"normalized": 3.5, "joint_units": 5.5}
    assert first["ee_position_l2"] == pytest.approx(np.hypot(3, 8))
    assert second["action_l1"] == pytest.approx(2 / 3) and second["tactile_l1"] == 1.0
    assert first["tactile_l1"] == 1.0
    summary = totals.summary()
    assert summary["action_l1"] == pytest.approx((8 / 3 + 2 / 3) / 2)
    assert summary["action_l1_std"] == pytest.approx(1.0)
    assert summary["action_l1_by_step"] == pytest.approx([(8 + 2) / 6, 8 / 3])
    assert summary["tactile_l1_by_horizon"] == pytest.approx([0.75, 1.5])
