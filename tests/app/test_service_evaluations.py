"""Checkpoint registry, datasets and offline evaluation jobs through the API and a real worker.

The checkpoint is a real (tiny) ViTacFormer trained here on a synthetic visuo-tactile dataset;
jobs run in real worker subprocesses exactly as ``vitaceval worker`` runs them.
"""

from __future__ import annotations

import io
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from app.jobs.worker import Worker
from app.models import Job
from app.services import jobs as job_service

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def trained(tmp_path_factory) -> dict[str, Path]:
    """A synthetic dataset and a tiny ViTacFormer checkpoint trained on part of it."""
    from app.offline.models import ModelConfig
    from app.offline.synth import synthesize
    from app.offline.train import TrainOptions, train_policy

    root = tmp_path_factory.mktemp("offline")
    data = synthesize(root / "data", episodes=6, seed=3, frames=40, height=24, width=32)
    tiny = ModelConfig(hidden_dim=32, n_heads=4, ff_dim=32, latent_dim=4,
                       backbone_channels=(4, 8, 8, 8))
    out = train_policy(data, root / "ckpt", TrainOptions(policy="vitacformer", steps=20, batch_size=8,
                                                         model=tiny, chunk_size=4))
    return {"root": root, "data": Path(data), "ckpt": out.out_dir}


@pytest.fixture
def storage_settings(settings, trained):
    """The test's settings, allowed to read the trained files by path."""
    settings.storage_roots = [trained["root"]]
    return settings


@pytest.fixture
def registry_client(storage_settings, client):
    return client


def _worker_run(settings) -> None:
    w = Worker(settings)
    while w.run_once():
        pass
    w.engine.dispose()


def _register(client, headers, trained) -> tuple[int, int]:
    r = client.post("/api/v1/checkpoints/register", headers=headers, json={
        "policy": "ViTacFormer", "path": str(trained["ckpt"]), "aliases": ["best"],
        "task": "peg_insertion"})
    assert r.status_code == 201, r.text
    ckpt = r.json()
    assert ckpt["inspection"] == "pending" and len(ckpt["sha256"]) == 64
    r = client.post("/api/v1/datasets", headers=headers, json={"path": str(trained["data"])})
    assert r.status_code == 201, r.text
    assert r.json()["format"] == "lerobot-v3" and r.json()["episodes"] == list(range(6))
    return ckpt["checkpoint_id"], r.json()["id"]


def test_register_inspect_evaluate_end_to_end(registry_client, rubric, researcher, viewer,
                                              storage_settings, trained):
    client = registry_client
    ckpt_id, dataset_id = _register(client, researcher, trained)
    _worker_run(storage_settings)  # runs the inspect job
    info = client.get(f"/api/v1/checkpoints/{ckpt_id}/files", headers=viewer).json()
    assert info["inspection"] == "ok", info["inspection_error"]
    assert info["source_format"] and info["io_spec"]["chunk_size"] == 4
    trained_on = info["provenance"]["training_episodes"]
    assert 0 < len(trained_on) < 6

    r = client.post("/api/v1/evaluations", headers=researcher,
                    json={"checkpoint_id": ckpt_id, "dataset_id": dataset_id})
    assert r.status_code == 202 and r.headers["location"] == f"/api/v1/evaluations/{r.json()['id']}"
    job_id = r.json()["id"]
    assert client.get(f"/api/v1/evaluations/{job_id}", headers=viewer).json()["status"] == "queued"
    _worker_run(storage_settings)
    job = client.get(f"/api/v1/evaluations/{job_id}", headers=viewer).json()
    assert job["status"] == "succeeded", job["error"]
    report = job["result"]
    assert report["metrics"]["tactile_l1"] > 0 and report["trivial"]["tactile_l1"] > 0
    assert report["latency_ms"]["p50"] > 0
    evaluated = set(report.get("episodes", []))
    assert evaluated and not evaluated & set(trained_on)  # held-out episodes only
    listed = client.get(f"/api/v1/evaluations?checkpoint_id={ckpt_id}", headers=viewer).json()
    assert [j["id"] for j in listed] == [job_id]


def test_training_episodes_are_refused_unless_allowed(registry_client, rubric, researcher,
                                                      storage_settings, trained):
    client = registry_client
    ckpt_id, dataset_id = _register(client, researcher, trained)
    _worker_run(storage_settings)
    trained_on = client.get(f"/api/v1/checkpoints/{ckpt_id}/files",
                            headers=researcher).json()["provenance"]["training_episodes"]
    r = client.post("/api/v1/evaluations", headers=researcher, json={
        "checkpoint_id": ckpt_id, "dataset_id": dataset_id, "episodes": trained_on[:1]})
    job_id = r.json()["id"]
    _worker_run(storage_settings)
    job = client.get(f"/api/v1/evaluations/{job_id}", headers=researcher).json()
    assert job["status"] == "failed" and "train" in job["error"].lower()


def test_a_device_the_worker_lacks_fails_the_job_saying_what_it_has(registry_client, rubric, researcher,
                                                                    storage_settings, trained):
    import socket

    client = registry_client
    ckpt_id, dataset_id = _register(client, researcher, trained)
    _worker_run(storage_settings)
    r = client.post("/api/v1/evaluations", headers=researcher, json={
        "checkpoint_id": ckpt_id, "dataset_id": dataset_id, "device": "gpu"})
    assert r.status_code == 422 and "device" in r.text  # not a device name: refused at the door
    r = client.post("/api/v1/evaluations", headers=researcher, json={
        "checkpoint_id": ckpt_id, "dataset_id": dataset_id, "device": "cuda:1"})
    assert r.status_code == 202, r.text
    assert r.json()["spec"]["device"] == "cuda:1"
    auto = client.post("/api/v1/evaluations", headers=researcher, json={
        "checkpoint_id": ckpt_id, "dataset_id": dataset_id}).json()
    _worker_run(storage_settings)
    job = client.get(f"/api/v1/evaluations/{r.json()['id']}", headers=researcher).json()
    assert job["status"] == "failed" and job["result"] is None
    assert job["error"].startswith(f"device 'cuda:1' was asked for, but {socket.gethostname()} has no "
                                   "CUDA device")  # this machine: no GPU
    job = client.get(f"/api/v1/evaluations/{auto['id']}", headers=researcher).json()
    assert job["status"] == "succeeded", job["error"]
    assert job["result"]["latency_ms"]["device"] == "cpu"  # auto, here


def test_upload_streams_hashes_and_dedupes(registry_client, rubric, researcher, trained,
                                           storage_settings):
    client = registry_client
    files = [("files", (p.name, p.read_bytes())) for p in sorted(trained["ckpt"].iterdir())]
    r = client.post("/api/v1/checkpoints/files", headers=researcher, files=files,
                    data={"policy": "ViTacFormer", "aliases": "paper"})
    assert r.status_code == 201, r.text
    first = r.json()
    stored = Path(first["path"])
    assert stored.is_dir() and stored.parent == storage_settings.checkpoint_store
    assert set(first["files"]) == {p.name for p in trained["ckpt"].iterdir()}
    again = client.post("/api/v1/checkpoints/files", headers=researcher, files=files,
                        data={"policy": "ACT"}).json()
    assert again["sha256"] == first["sha256"] and again["path"] == first["path"]
    # An alias names one checkpoint per policy.
    r = client.post("/api/v1/checkpoints/files", headers=researcher, files=files,
                    data={"policy": "ViTacFormer", "aliases": "paper"})
    assert r.status_code == 409 and "alias 'paper'" in r.json()["error"]["message"]


def test_upload_limits_names_and_roles(registry_client, rubric, researcher, grader, viewer,
                                       storage_settings):
    client = registry_client
    storage_settings.max_checkpoint_bytes = 4096
    big = [("files", ("model.pt", b"\0" * 10_000))]
    r = client.post("/api/v1/checkpoints/files", headers=researcher, files=big,
                    data={"policy": "ViTacFormer"})
    assert r.status_code == 413
    assert not any(p.is_file() for p in storage_settings.checkpoint_store.rglob("*"))
    r = client.put("/api/v1/checkpoints/files/model.pt?policy=ViTacFormer", headers=researcher,
                   content=b"\0" * 10_000)
    assert r.status_code == 413
    r = client.post("/api/v1/checkpoints/files", headers=researcher,
                    files=[("files", ("../../evil.pt", b"x"))], data={"policy": "ViTacFormer"})
    assert r.status_code == 422 and r.json()["error"]["code"] == "bad_filename"
    r = client.post("/api/v1/checkpoints/files", headers=researcher,
                    files=[("files", ("run.sh", b"x"))], data={"policy": "ViTacFormer"})
    assert r.status_code == 422
    for who, code in ((grader, 403), (viewer, 403), ({}, 401)):
        r = client.post("/api/v1/checkpoints/files", headers=who,
                        files=[("files", ("m.pt", b"x"))], data={"policy": "ViTacFormer"})
        assert r.status_code == code


def test_register_outside_storage_roots_is_refused(registry_client, rubric, researcher):
    r = registry_client.post("/api/v1/checkpoints/register", headers=researcher,
                             json={"policy": "ViTacFormer", "path": "/etc/passwd"})
    assert r.status_code == 403 and r.json()["error"]["code"] == "path_not_allowed"
    r = registry_client.post("/api/v1/datasets", headers=researcher, json={"path": "relative"})
    assert r.status_code == 422


class _Payload:
    """A pickle that would create a marker file if it were ever unpickled."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_payload_pickle_never_runs_and_fails_the_inspection(registry_client, rubric, researcher,
                                                           storage_settings, tmp_path):
    marker = tmp_path / "pwned"
    blob = io.BytesIO()
    pickle.dump({"model": _Payload(marker)}, blob)
    r = registry_client.put("/api/v1/checkpoints/files/workspace.ckpt?policy=DP",
                            headers=researcher, content=blob.getvalue())
    assert r.status_code == 201, r.text
    ckpt_id = r.json()["checkpoint_id"]
    _worker_run(storage_settings)
    info = registry_client.get(f"/api/v1/checkpoints/{ckpt_id}/files", headers=researcher).json()
    assert info["inspection"] == "failed" and info["inspection_error"]
    assert not marker.exists()
    r = registry_client.post("/api/v1/evaluations", headers=researcher,
                             json={"checkpoint_id": ckpt_id, "dataset_id": 1})
    assert r.status_code in (404, 422)


def test_timeout_crash_and_cancel_fail_the_job_not_the_worker(db, storage_settings, trained):
    crash = Job(kind="evaluate", spec={"kind": "evaluate", "checkpoint": "/nonexistent",
                                       "dataset": "/nonexistent"})
    slow = Job(kind="evaluate", timeout_s=5, spec={"kind": "evaluate",
                                                  "checkpoint": str(trained["ckpt"]),
                                                  "dataset": str(trained["data"]),
                                                  "allow_training_episodes": True})
    db.add(crash)
    db.add(slow)
    db.commit()
    slow.timeout_s = 1  # stopped long before an evaluation can finish
    db.add(slow)
    db.commit()
    _worker_run(storage_settings)
    db.expire_all()
    assert db.get(Job, crash.id).status == "failed" and db.get(Job, crash.id).error
    timed_out = db.get(Job, slow.id)
    assert timed_out.status == "failed" and "timed out" in timed_out.error
    queued = Job(kind="evaluate", spec={})
    db.add(queued)
    db.commit()
    assert job_service.cancel_job(db, job_id=queued.id).status == "cancelled"


def test_jobs_left_running_by_a_dead_worker_are_requeued(db, storage_settings):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    import socket

    job = Job(kind="inspect", spec={"kind": "inspect", "checkpoint": "/x"}, status="running",
              worker=f"{socket.gethostname()}:{dead.pid}:local", attempts=1)
    db.add(job)
    db.commit()
    w = Worker(storage_settings)
    assert w.recover() == 1
    db.expire_all()
    assert db.get(Job, job.id).status == "queued"
    w.engine.dispose()


def test_web_process_never_imports_torch():
    code = ("import sys, app.web.main, app.web.api.evaluations, app.services.registry, app.jobs.worker; "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)), check=True)
    assert out.stdout.strip() == "False"


def _ray_has_token_auth() -> bool:
    import importlib.util

    return importlib.util.find_spec("ray._private.authentication") is not None


@pytest.mark.slow
@pytest.mark.xdist_group("lerobot-env")  # the other Ray tests' worker: `ray stop --force` stops every cluster
@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_ray_backend_runs_an_inspection_on_a_token_cluster(db, storage_settings, trained, ray_head):
    from app.jobs.backends import RayBackend, RayConnectError

    address, token_file = ray_head
    if _ray_has_token_auth():  # without the token the worker says what to set
        with pytest.raises(RayConnectError, match="VITACEVAL_RAY_AUTH_TOKEN_FILE"):
            RayBackend(address)
    storage_settings.job_backend = "ray"
    storage_settings.ray_address = address
    storage_settings.ray_auth_token_file = token_file
    job = Job(kind="evaluate", backend="ray", timeout_s=300, spec={
        "kind": "inspect", "checkpoint": str(trained["ckpt"])})
    db.add(job)
    db.commit()
    w = Worker(storage_settings, backend="ray")
    assert w.run_once()
    db.expire_all()
    done = db.get(Job, job.id)
    assert done.status == "succeeded", done.error
    assert done.result["io_spec"]["chunk_size"] == 4


def test_a_checkpoint_trained_on_cuda_asks_ray_for_a_gpu():
    assert job_service.wants_gpu({}, {}, "cuda") and not job_service.wants_gpu({}, {"device": "cuda"}, "cpu")
    assert job_service.wants_gpu({}, {"device": "cuda:0"})
    assert not job_service.wants_gpu({}, {"device": "cpu"}) and not job_service.wants_gpu({}, {})
    assert not job_service.wants_gpu({"wants_gpu": False}, {"device": "cuda"})
