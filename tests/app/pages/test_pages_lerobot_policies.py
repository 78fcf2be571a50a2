"""A lerobot ACT checkpoint, trained by the real lerobot, through the API and the pages:
registered by path, inspected by a real worker, evaluated in the lerobot worker environment,
and shown on the checkpoint page with what it expects of a dataset."""

from __future__ import annotations

import pytest

from app.jobs.worker import Worker
from tests.envs.fixtures import envs_dir, lerobot_made, lerobot_python, register_made  # noqa: F401

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("lerobot-env")]


def _work(settings) -> None:
    worker = Worker(settings)
    while worker.run_once():
        pass
    worker.engine.dispose()


def test_a_lerobot_checkpoint_registers_inspects_evaluates_and_shows(
    client, sign_in, settings, rubric, researcher, lerobot_made, envs_dir, monkeypatch  # noqa: F811
):
    monkeypatch.setenv("VITACEVAL_ENVS_DIR", str(envs_dir))  # the worker's jobs inherit it
    settings.storage_roots = [lerobot_made["dataset"].parent]
    ckpt_id, dataset_id = register_made(client, researcher, lerobot_made)
    _work(settings)
    info = client.get(f"/api/v1/checkpoints/{ckpt_id}/files", headers=researcher).json()
    assert info["inspection"] == "ok", info["inspection_error"]
    assert info["source_format"] == "lerobot" and info["io_spec"]["policy_type"] == "act"
    assert info["provenance"]["training_episodes"] == [0, 1]

    r = client.post("/api/v1/evaluations", headers=researcher,
                    json={"checkpoint_id": ckpt_id, "dataset_id": dataset_id})
    assert r.status_code == 202, r.text
    _work(settings)
    job = client.get(f"/api/v1/evaluations/{r.json()['id']}", headers=researcher).json()
    assert job["status"] == "succeeded", job["error"]
    assert job["result"]["episodes"] == [2] and len(job["result"]["metrics"]["action_l1_by_step"]) == 5
    assert job["result"]["backend"]["packages"]["lerobot"] == "0.6.1"

    sign_in("vic")
    page = client.get(f"/checkpoints/{ckpt_id}")
    assert page.status_code == 200
    assert 'data-lerobot-policy="act"' in page.text
    assert "<code>observation.images.top</code> 32×24" in page.text
    assert "<code>observation.state</code> state 4" in page.text and "chunk 5" in page.text
