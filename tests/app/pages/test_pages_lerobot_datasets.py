"""A dataset recorded with the real lerobot (0.6.1, camera as AV1 video) through the service.

Registered from the page, described on its own page and by the API, then a tiny ViTacFormer
trained on it is evaluated on its held-out episode by a real worker. The fixture is
``tests/offline/fixtures/lerobot-0.6.1-videos`` (how it was made: ``make_lerobot_fixtures.py``).
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from app.jobs.worker import Worker

FIXTURE = Path(__file__).resolve().parents[2] / "offline/fixtures/lerobot-0.6.1-videos"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The lerobot dataset under a storage root, and a checkpoint trained on episodes 0-2."""
    from app.offline.models import ModelConfig
    from app.offline.train import TrainOptions, train_policy

    root = tmp_path_factory.mktemp("lab")
    data = shutil.copytree(FIXTURE, root / "recorded")
    tiny = ModelConfig(
        hidden_dim=32, n_heads=4, ff_dim=32, latent_dim=4, backbone_channels=(4, 8, 8, 8)
    )
    options = TrainOptions(
        policy="vitacformer", steps=3, batch_size=8, model=tiny, chunk_size=4, episodes=[0, 1, 2]
    )
    out = train_policy(data, root / "ckpt", options)
    return {"root": root, "data": data, "ckpt": out.out_dir}


def _work(settings) -> None:
    worker = Worker(settings)
    while worker.run_once():
        pass
    worker.engine.dispose()


def test_register_from_the_page_and_see_what_it_holds(client, sign_in, settings, recorded, viewer):
    settings.storage_roots = [recorded["root"]]
    csrf = sign_in("rhea")
    r = client.post(
        "/datasets",
        data={"csrf_token": csrf, "path": str(recorded["data"]), "name": "lab-videos"},
        follow_redirects=False,
    )
    assert r.status_code == 303, r.text
    listing = client.get("/datasets").text
    row = re.search(r'<tr data-dataset="(\d+)">.*?</tr>', listing, re.S)
    assert "lab-videos" in row.group(0) and "cameras as video" in row.group(0)
    page = client.get(f"/datasets/{row.group(1)}").text
    assert (
        "lerobot-v3 (v3.0)" in page
        and "30 fps" in page
        and "173 frames (30–60 per episode)" in page
    )
    camera = re.search(r'<tr data-feature="observation.images.top">.*?</tr>', page, re.S).group(0)
    assert "96×128×3" in camera and "video" in camera and "av1" in camera
    assert "PyAV" in re.search(r'id="dataset-decoders">(.*?)</dd>', page).group(1)
    assert "q99" in page and "insert the peg; twist the cap" in page
    api = client.get(f"/api/v1/datasets/{row.group(1)}", headers=viewer).json()
    storage = {f["name"]: f["storage"] for f in api["details"]["inspection"]["features"]}
    assert storage["observation.images.top"] == "video" and storage["action"] == "column"
    assert client.get("/datasets/999999").status_code == 404


@pytest.mark.slow
def test_a_checkpoint_is_evaluated_on_the_recorded_videos(
    client, rubric, settings, recorded, researcher, viewer
):
    settings.storage_roots = [recorded["root"]]
    r = client.post(
        "/api/v1/checkpoints/register",
        headers=researcher,
        json={"policy": "ViTacFormer", "path": str(recorded["ckpt"])},
    )
    assert r.status_code == 201, r.text
    ckpt_id = r.json()["checkpoint_id"]
    dataset = client.post(
        "/api/v1/datasets", headers=researcher, json={"path": str(recorded["data"])}
    )
    assert dataset.status_code == 201, dataset.text
    _work(settings)  # the inspection job
    r = client.post(
        "/api/v1/evaluations",
        headers=researcher,
        json={"checkpoint_id": ckpt_id, "dataset_id": dataset.json()["id"]},
    )
    assert r.status_code == 202, r.text
    _work(settings)
    job = client.get(f"/api/v1/evaluations/{r.json()['id']}", headers=viewer).json()
    assert job["status"] == "succeeded", job["error"]
    assert job["result"]["episodes"] == [3]  # the episode the checkpoint did not train on
    assert job["result"]["metrics"]["action_l1"] > 0
