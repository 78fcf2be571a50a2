"""Reading datasets: LeRobot v3 and ACT hdf5 records, content hashes, missing columns."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest

from app.offline.datasets import open_dataset
from app.offline.errors import DatasetError, MissingColumnsError, UnknownDatasetFormatError
from app.offline.synth import STIFFNESS, _Physics, _Scene, synthesize


def test_lerobot_record_lists_episodes_lengths_and_shapes(dataset_dir: Path) -> None:
    info = json.loads((dataset_dir / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == 10
    assert sorted(p.name for p in (dataset_dir / "data/chunk-000").iterdir()) == [
        "file-000.parquet",
        "file-001.parquet",
    ]
    record = open_dataset(dataset_dir).record
    assert record.format == "lerobot-v3" and record.episodes == list(range(10))
    assert set(record.lengths.values()) == {64}
    assert (record.state_dim, record.action_dim, record.tactile_dim) == (4, 4, 6)
    assert record.cameras == {"top": [48, 64, 3], "wrist": [48, 64, 3]}
    assert record.action_names == ["arm.x", "arm.y", "hand.left", "hand.right"]


def test_both_layouts_hold_the_same_episodes(tmp_path: Path, dataset_dir: Path) -> None:
    act = synthesize(tmp_path / "act", fmt="act-hdf5", episodes=10, seed=0)
    lerobot, hdf5 = open_dataset(dataset_dir), open_dataset(act)
    assert hdf5.record.format == "act-hdf5" and hdf5.record.episodes == list(range(10))
    a, b = lerobot.load([7, 2], ["wrist"]), hdf5.load([7, 2], ["wrist"])
    assert [e.index for e in a] == [7, 2]
    for x, y in zip(a, b, strict=True):
        assert x.content_hash() == y.content_hash()
        np.testing.assert_array_equal(x.images["wrist"], y.images["wrist"])
    assert lerobot.record.content_hash != hdf5.record.content_hash
    assert a[0].content_hash() != a[1].content_hash()


def test_content_hash_is_stable_and_sees_changes(tmp_path: Path, dataset_dir: Path) -> None:
    copy = shutil.copytree(dataset_dir, tmp_path / "copy")
    assert open_dataset(copy).record.content_hash == open_dataset(dataset_dir).record.content_hash
    table = pq.read_table(copy / "data/chunk-000/file-001.parquet")
    pq.write_table(table.slice(0, table.num_rows - 1), copy / "data/chunk-000/file-001.parquet")
    record = open_dataset(copy).record
    assert record.content_hash != open_dataset(dataset_dir).record.content_hash
    assert record.lengths[9] == 63


def test_touch_appears_only_after_contact_and_grows_with_the_command() -> None:
    scene = _Scene(
        object_x=0.5,
        contact=0.4,
        target_force=3.0,
        weight=1.0,
        slope=0.0,
        start_x=0.5,
        t_reach=1,
        t_release=99,
    )

    def normal_after(closure: float, frames: int = 12, at_object: bool = True) -> float:
        physics = _Physics(q=np.array([0.5 if at_object else 0.1, 0.2, 0.0, 0.0]))
        for _ in range(frames):
            physics.step(np.array([physics.q[0], 0.2, closure, closure]), scene)
        return float(physics.touch[0])

    assert normal_after(0.35) == 0.0  # closing short of the object: no contact
    assert normal_after(0.8, at_object=False) == 0.0  # closing in the air: no contact
    light, firm = normal_after(0.5), normal_after(0.7)
    assert 0 < light < firm
    assert firm == pytest.approx(STIFFNESS * (0.7 - 0.4), rel=0.05)


def test_recorded_touch_is_zero_before_contact_and_large_after(dataset_dir: Path) -> None:
    for episode in open_dataset(dataset_dir).load([0, 5], []):
        normal = episode.tactile[:, [0, 3]].mean(1)
        closing = np.flatnonzero(episode.state[:, 2] > 0.02)[0]
        assert np.abs(normal[:closing]).max() < 0.1  # sensor noise only
        assert normal.max() > 1.5


def _drop_column(directory: Path, column: str) -> None:
    for path in directory.glob("data/chunk-*/file-*.parquet"):
        table = pq.read_table(path)
        pq.write_table(table.drop_columns([column]), path)


def test_missing_tactile_column_is_named(tmp_path: Path, dataset_dir: Path) -> None:
    copy = shutil.copytree(dataset_dir, tmp_path / "copy")
    _drop_column(copy, "observation.tactile")
    source = open_dataset(copy)
    assert source.record.tactile_dim == 0
    assert len(source.load([0], ["top"], tactile=False)[0]) == 64
    with pytest.raises(MissingColumnsError, match="lacks observation.tactile"):
        source.load([0], ["top"], tactile=True)
    with pytest.raises(MissingColumnsError, match="lacks observation.images.side"):
        source.load([0], ["side"], tactile=False)


def test_missing_action_column_is_named(tmp_path: Path, dataset_dir: Path) -> None:
    copy = shutil.copytree(dataset_dir, tmp_path / "copy")
    _drop_column(copy, "action")
    with pytest.raises(MissingColumnsError, match="lacks action"):
        open_dataset(copy)


def test_hdf5_episode_without_action_is_named(tmp_path: Path) -> None:
    act = synthesize(tmp_path / "act", fmt="act-hdf5", episodes=2, seed=1)
    with h5py.File(act / "episode_1.hdf5", "a") as handle:
        del handle["action"]
    with pytest.raises(MissingColumnsError, match="episode_1.hdf5 lacks action"):
        open_dataset(act)


def test_unknown_directories_are_refused(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(UnknownDatasetFormatError):
        open_dataset(tmp_path / "empty")


def test_corrupt_files_are_dataset_errors(tmp_path: Path, dataset_dir: Path) -> None:
    act = synthesize(tmp_path / "act", fmt="act-hdf5", episodes=2, seed=1)
    data = (act / "episode_1.hdf5").read_bytes()
    (act / "episode_1.hdf5").write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="episode_1.hdf5 cannot be read"):
        open_dataset(act)
    copy = shutil.copytree(dataset_dir, tmp_path / "copy")
    (copy / "data/chunk-000/file-001.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(DatasetError, match="cannot be read"):
        open_dataset(copy)
