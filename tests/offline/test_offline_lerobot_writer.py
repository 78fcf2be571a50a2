"""What ``dataset synth --format lerobot`` writes is what the real ``lerobot`` reader needs.

The reference is the fixtures written by lerobot itself (see test_offline_lerobot_files.py):
every table lerobot reads (data, meta/episodes, meta/tasks) must have the same columns with
the same Arrow types, ``datasets`` feature metadata and statistics keys. lerobot 0.6.1's own
``LeRobotDataset`` was also run on this writer's output by hand
(``fixtures/check_with_lerobot.py``): it loads images and videos and reads every frame's task.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from app.offline.datasets import open_dataset
from app.offline.lerobot_writer import TASK
from app.offline.synth import synthesize

FIXTURES = Path(__file__).parent / "fixtures"
REFERENCE = {"image": FIXTURES / "lerobot-0.6.1-images", "video": FIXTURES / "lerobot-0.6.1-videos"}
DATA = "data/chunk-000/file-000.parquet"
EPISODES = "meta/episodes/chunk-000/file-000.parquet"


@pytest.fixture(scope="module", params=["image", "video"])
def written(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple:
    """Ten synthetic episodes (two data files) with cameras as images or videos, and the reference."""
    out = tmp_path_factory.mktemp(request.param) / "synth"
    synthesize(out, episodes=10, seed=2, frames=24, cameras=request.param)
    return out, REFERENCE[request.param], request.param


def _types(schema: pa.Schema) -> dict[str, str]:
    """Column -> type, list sizes left out (the fixtures' features have other sizes)."""
    return {f.name: str(f.type).split("]")[0].split("[")[0] for f in schema}


@pytest.mark.parametrize("table", [DATA, EPISODES, "meta/tasks.parquet"])
def test_tables_have_lerobots_columns_and_types(written: tuple, table: str) -> None:
    out, reference, _ = written
    ours, theirs = _types(pq.read_schema(out / table)), _types(pq.read_schema(reference / table))
    # Both have observation.state, action, observation.tactile and observation.images.top.
    assert {k: ours.get(k) for k in theirs} == theirs


def test_data_files_carry_the_features_datasets_reads(written: tuple) -> None:
    out, reference, _ = written
    ours = json.loads(pq.read_schema(out / DATA).metadata[b"huggingface"])["info"]["features"]
    theirs = json.loads(pq.read_schema(reference / DATA).metadata[b"huggingface"])["info"][
        "features"
    ]
    for key in ("observation.state", "timestamp", "episode_index", "task_index"):
        assert {k: v for k, v in ours[key].items() if k != "length"} == {
            k: v for k, v in theirs[key].items() if k != "length"
        }
    assert ("observation.images.top" in ours) == ("observation.images.top" in theirs)
    assert pq.ParquetFile(out / DATA).num_row_groups == 8  # one per episode, as lerobot writes


def test_tasks_are_looked_up_by_their_text(written: tuple) -> None:
    out, _, _ = written
    tasks = pd.read_parquet(out / "meta/tasks.parquet")
    assert int(tasks.loc[TASK].task_index) == 0  # lerobot's get_task_index
    assert tasks.iloc[0].name == TASK  # lerobot's __getitem__: the frame's task text


def test_info_declares_what_lerobot_declares(written: tuple) -> None:
    out, reference, storage = written
    ours = json.loads((out / "meta/info.json").read_text())
    theirs = json.loads((reference / "meta/info.json").read_text())
    assert set(theirs) <= set(ours)
    assert ours["total_frames"] == 240 and ours["total_episodes"] == 10
    camera, reference_camera = (
        ours["features"]["observation.images.top"],
        theirs["features"]["observation.images.top"],
    )
    assert camera["dtype"] == storage and camera["shape"] == [48, 64, 3]
    assert set(camera) == set(reference_camera)
    if storage == "video":
        lerobot_044_keys = json.loads(
            (FIXTURES / "lerobot-0.4.4-videos/meta/info.json").read_text()
        )
        keys = set(lerobot_044_keys["features"]["observation.images.top"]["info"])
        assert keys <= set(camera["info"]) and camera["info"]["video.codec"] == "av1"
        assert (ours["video_path"], ours["data_path"]) == (
            theirs["video_path"],
            theirs["data_path"],
        )


def test_stats_have_count_and_quantiles_of_the_data(written: tuple) -> None:
    out, reference, _ = written
    stats = json.loads((out / "meta/stats.json").read_text())
    theirs = json.loads((reference / "meta/stats.json").read_text())
    for key in ("observation.state", "observation.images.top", "timestamp", "index"):
        assert set(stats[key]) == set(theirs[key])
        assert np.shape(stats[key]["mean"])[1:] == np.shape(theirs[key]["mean"])[1:]
    state = np.concatenate([e.state for e in open_dataset(out).load(list(range(10)), [])])
    assert stats["observation.state"]["count"] == [240]
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats["observation.state"]["q50"], np.median(state, 0), rtol=1e-5)
    assert np.shape(stats["observation.images.top"]["q99"]) == (3, 1, 1)


def test_episodes_say_where_each_episode_and_its_video_lie(written: tuple) -> None:
    out, _, storage = written
    episodes = pq.read_table(out / EPISODES).to_pandas()
    assert episodes["data/file_index"].tolist() == [0] * 8 + [1] * 2
    assert episodes["dataset_from_index"].tolist() == list(range(0, 240, 24))
    if storage == "video":
        starts = episodes["videos/observation.images.wrist/from_timestamp"].tolist()
        assert starts == pytest.approx([i * 2.4 for i in range(8)] + [0.0, 2.4])
        assert (out / "videos/observation.images.wrist/chunk-000/file-001.mp4").is_file()


def test_video_cameras_read_back_close_to_the_pictures(tmp_path: Path) -> None:
    video, png = (
        synthesize(tmp_path / kind, episodes=10, seed=2, frames=24, cameras=kind)
        for kind in ("video", "image")
    )
    decoded, pictures = (open_dataset(d).load([9, 2], ["top", "wrist"]) for d in (video, png))
    for a, b in zip(decoded, pictures, strict=True):
        assert a.content_hash() == b.content_hash()
        for cam in ("top", "wrist"):
            error = np.abs(a.images[cam].astype(int) - b.images[cam].astype(int)).mean()
            assert error < 6, (cam, error)


@pytest.mark.parametrize("codec", ["libx264", "libsvtav1"])
def test_frames_in_the_middle_of_a_video_are_found_by_time(tmp_path: Path, codec: str) -> None:
    from app.offline.cameras import decode_video, encode_video, probe_video

    frames = np.zeros((90, 64, 96, 3), np.uint8)
    for t in range(90):  # a bar moving right, green rising: every frame differs
        frames[t, :, t : t + 6] = 255
        frames[t, :, :, 1] = 2 * t
    path = tmp_path / "camera.mp4"
    encode_video(path, iter(frames), 30, codec=codec)
    assert probe_video(path)["codec"] == {"libx264": "h264", "libsvtav1": "av1"}[codec]
    times = np.arange(37, 71) / 30  # an episode starting mid-file, between key frames
    out = np.empty((len(times), 64, 96, 3), np.uint8)
    decode_video(path, times, 30, out, "camera")
    own = np.abs(out.astype(int) - frames[37:71]).mean(axis=(1, 2, 3))
    before = np.abs(out[1:].astype(int) - frames[37:70]).mean(axis=(1, 2, 3))
    assert own.max() < 8 and np.all(own[1:] < before)
