"""A lerobot policy evaluated on a real (local, token-authenticated) Ray cluster through the job
system: registered by path and inspected, queued through the API, run by a Ray worker as a Ray
task that starts the lerobot runner on the node; and the failed records a user gets when the
node lacks the environment or the cluster lacks the GPU the job asks for."""

from __future__ import annotations

import json
import shutil
import socket

import pytest

from app.jobs.worker import Worker
from app.models import Job
from tests.envs.fixtures import envs_dir, lerobot_made, lerobot_python, register_made  # noqa: F401

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("lerobot-env")]


def _work(settings, backend: str) -> None:
    worker = Worker(settings, backend=backend)
    while worker.run_once():
        pass
    worker.engine.dispose()


def _evaluate(client, researcher, ckpt_id: int, dataset_id: int, **extra) -> int:
    r = client.post("/api/v1/evaluations", headers=researcher,
                    json={"checkpoint_id": ckpt_id, "dataset_id": dataset_id, "timeout_s": 600, **extra})
    assert r.status_code == 202, r.text
    assert r.json()["backend"] == "ray"
    return r.json()["id"]


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_a_lerobot_evaluation_runs_as_a_ray_task_and_fails_clearly_where_the_node_cannot(
    client, db, settings, rubric, researcher, lerobot_made, envs_dir, ray_head, monkeypatch, tmp_path  # noqa: F811
):
    address, token_file = ray_head
    # The node was started before this: it has no VITACEVAL_ENVS_DIR; the worker's path travels
    # with each task, and the environment is at that same path on the node (one machine here).
    monkeypatch.setenv("VITACEVAL_ENVS_DIR", str(envs_dir))
    settings.storage_roots = [lerobot_made["dataset"].parent, tmp_path]
    settings.job_backend, settings.ray_address, settings.ray_auth_token_file = "ray", address, token_file
    ckpt_id, dataset_id = register_made(client, researcher, lerobot_made)
    # The same policy as lerobot-train on a GPU saves it: its config says cuda, so its jobs ask for one.
    on_gpu = shutil.copytree(lerobot_made["act"], tmp_path / "gpu-act")
    config = json.loads((on_gpu / "config.json").read_text())
    (on_gpu / "config.json").write_text(json.dumps({**config, "device": "cuda"}))
    r = client.post("/api/v1/checkpoints/register", headers=researcher, json={"policy": "ACT", "path": str(on_gpu)})
    assert r.status_code == 201, r.text
    gpu_ckpt_id = r.json()["checkpoint_id"]
    _work(settings, "ray")  # the inspections (always local: they read JSON and headers only)

    done = _evaluate(client, researcher, ckpt_id, dataset_id)
    missing_env = _evaluate(client, researcher, ckpt_id, dataset_id)
    no_gpu = _evaluate(client, researcher, ckpt_id, dataset_id, device="cuda")
    auto_gpu = _evaluate(client, researcher, gpu_ckpt_id, dataset_id)
    worker = Worker(settings, backend="ray")
    assert worker.run_once()  # the first evaluation, on the cluster
    monkeypatch.setenv("VITACEVAL_ENVS_DIR", str(tmp_path / "no-envs"))
    Worker(settings, backend="ray").run_once()  # a worker whose nodes have no environment there
    monkeypatch.setenv("VITACEVAL_ENVS_DIR", str(envs_dir))
    while worker.run_once():
        pass
    worker.engine.dispose()

    job = client.get(f"/api/v1/evaluations/{done}", headers=researcher).json()
    assert job["status"] == "succeeded", job["error"]
    result = job["result"]
    assert result["episodes"] == [2] and result["throughput"]["windows"] == 14
    assert len(result["metrics"]["action_l1_by_step"]) == 5
    assert result["backend"]["packages"]["lerobot"] == "0.6.1"
    assert result["latency_ms"]["device"] == "cpu"  # auto, on a node without a GPU

    job = client.get(f"/api/v1/evaluations/{missing_env}", headers=researcher).json()
    assert job["status"] == "failed" and job["result"] is None
    where = tmp_path / "no-envs"
    assert job["error"] == (
        f"on Ray node {socket.gethostname()}: the lerobot worker environment at {where / 'lerobot'} is "
        f"missing (not built) on this node; build it there (`VITACEVAL_ENVS_DIR={where} vitaceval env "
        "create lerobot`), or set the worker's VITACEVAL_ENVS_DIR to a folder every node shares")

    job = client.get(f"/api/v1/evaluations/{no_gpu}", headers=researcher).json()
    assert job["status"] == "failed" and job["result"] is None
    assert job["spec"]["device"] == "cuda"
    assert "asks for device 'cuda' and the Ray cluster has no GPU" in job["error"]

    job = client.get(f"/api/v1/evaluations/{auto_gpu}", headers=researcher).json()
    assert db.get(Job, auto_gpu).wants_gpu  # it asked, and the backend saw the cluster has none
    assert job["status"] == "succeeded", job["error"]  # auto: no GPU on this cluster, so the CPU
    assert job["result"]["latency_ms"]["device"] == "cpu"
