"""lerobot policies evaluated by lerobot itself: a tiny dataset recorded by the real lerobot,
tiny ACT and Diffusion Policy checkpoints trained by ``lerobot-train``, then recognised,
predicted and evaluated through ``vitaceval`` and the lerobot worker environment."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.offline.errors import IncompatibleDatasetError, UnsafeCheckpointError
from app.offline.lerobot_checkpoint import inspect_lerobot
from tests.envs.fixtures import tool

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("lerobot-env")]
ROOT = Path(__file__).resolve().parents[2]
FIXTURE_14 = ROOT / "tests/offline/fixtures/lerobot-0.6.1-images"  # 14-dim state, a 96x128 camera


def _cli(envs: Path, *args: str | Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), VITACEVAL_ENVS_DIR=str(envs))
    return subprocess.run([sys.executable, "-m", "app", *map(str, args)], capture_output=True,
                          text=True, cwd=ROOT, env=env, timeout=timeout)


@pytest.mark.parametrize("policy, chunk, history", [("act", 5, 1), ("diffusion", 4, 2)])
def test_a_lerobot_folder_is_recognised_without_lerobot(lerobot_made, policy, chunk, history):
    meta = inspect_lerobot(lerobot_made[policy])
    io = meta["io_spec"]
    assert (meta["policy"], meta["source_format"]) == (policy, "lerobot")
    assert io["input_features"] == {"observation.state": {"type": "STATE", "shape": [4]},
                                    "observation.images.top": {"type": "VISUAL", "shape": [3, 24, 32]}}
    assert io["cameras"] == [{"name": "observation.images.top", "channels": 3, "height": 24, "width": 32}]
    assert (io["chunk_size"], io["state_history"], io["action_dim"]) == (chunk, history, 4)
    assert set(io["normalization_stats"]) == {"action", "observation.state", "observation.images.top"}
    assert {"mean", "std"} <= set(io["normalization_stats"]["action"])
    assert meta["provenance"]["training_episodes"] == [0, 1] and meta["provenance"]["step"] == 3
    weights = lerobot_made[policy] / "model.safetensors"
    assert meta["sha256"] == hashlib.sha256(weights.read_bytes()).hexdigest()
    assert meta["parameters"] > 10_000


def test_a_lerobot_folder_with_a_pickle_is_refused(lerobot_made, tmp_path):
    from app.offline.run_job import run

    folder = shutil.copytree(lerobot_made["act"], tmp_path / "act")
    (folder / "optimizer.pt").write_bytes(b"\x80\x04K\x01.")
    with pytest.raises(UnsafeCheckpointError, match=r"optimizer\.pt would need unpickling"):
        run({"kind": "inspect", "checkpoint": str(folder)})


@pytest.mark.parametrize("policy", ["act", "diffusion"])
def test_predict_equals_lerobots_own_call_on_the_same_frame(lerobot_made, envs_dir, lerobot_python,
                                                            tmp_path, policy):
    out = tmp_path / "pred.json"
    done = _cli(envs_dir, "predict", "--checkpoint", lerobot_made[policy], "--dataset",
                lerobot_made["dataset"], "--episode", 2, "--frame", 5, "--seed", 3, "--json", out)
    assert done.returncode == 0, done.stderr
    predicted = json.loads(out.read_text())
    assert predicted["checkpoint"]["format"] == "lerobot"
    weights = lerobot_made[policy] / "model.safetensors"
    assert predicted["checkpoint"]["sha256"] == hashlib.sha256(weights.read_bytes()).hexdigest()
    assert predicted["backend"]["packages"]["lerobot"] == "0.6.1"
    # lerobot's own path: its dataset item (history by delta_timestamps), processors, the chunk.
    tool(lerobot_python, "reference", lerobot_made[policy], lerobot_made["dataset"], 2, 5, 3, tmp_path / "ref.json")
    reference = np.array(json.loads((tmp_path / "ref.json").read_text())["actions"])
    actions = np.array(predicted["actions"])
    assert actions.shape == reference.shape == ((5, 4) if policy == "act" else (4, 4))
    np.testing.assert_allclose(actions, reference, atol=1e-5, rtol=0)
    if policy == "diffusion":  # the seed is what makes them equal: another seed, other actions
        tool(lerobot_python, "reference", lerobot_made[policy], lerobot_made["dataset"], 2, 5, 4,
             tmp_path / "other.json")
        other = np.array(json.loads((tmp_path / "other.json").read_text())["actions"])
        assert np.abs(other - actions).max() > 1e-3


@pytest.mark.parametrize("policy, chunk", [("act", 5), ("diffusion", 4)])
def test_evaluate_reports_like_the_native_path(lerobot_made, envs_dir, tmp_path, policy, chunk):
    out = tmp_path / "report.json"
    done = _cli(envs_dir, "evaluate", "--checkpoint", lerobot_made[policy], "--dataset",
                lerobot_made["dataset"], "--json", out)
    assert done.returncode == 0, done.stderr
    assert "action L1" in done.stdout and "latency p50" in done.stdout
    report = json.loads(out.read_text())
    assert report["episodes"] == [2] and report["excluded_training_episodes"] == [0, 1]
    assert report["throughput"]["windows"] == 14  # every frame of the held-out episode
    by_step = report["metrics"]["action_l1_by_step"]
    assert len(by_step) == chunk and all(v > 0 for v in by_step)
    assert report["trivial"]["action_l1"] > 0 and report["metrics"]["action_l1_joint"] > 0
    latency = report["latency_ms"]
    assert latency["samples"] == 11 and 0 < latency["model"]["p50"] <= latency["p50"]
    assert 0 < latency["protocol"]["p50"] < latency["p50"]  # the round trip's own share
    assert report["backend"]["name"] == "lerobot" and report["checkpoint"]["source_format"] == "lerobot"
    assert report["features"] == {"observation.state": "state", "observation.images.top": "camera:top"}


def test_a_dataset_that_does_not_match_is_refused_before_any_compute(lerobot_made, tmp_path, monkeypatch):
    from app.offline.lerobot_eval import predict_lerobot

    # No environment at all: the refusal comes before a runner would be started.
    monkeypatch.setenv("VITACEVAL_ENVS_DIR", str(tmp_path / "no-envs"))
    with pytest.raises(IncompatibleDatasetError) as caught:
        predict_lerobot(lerobot_made["act"], FIXTURE_14, 0, 3)
    message = str(caught.value)
    assert "observation.state has 14 values per frame in the dataset, the policy expects 4" in message
    assert "observation.images.top is 96x128 in the dataset, the policy expects 24x32" in message
    assert "action has 14 values per frame" in message


def test_a_runner_killed_halfway_fails_the_job_with_no_result(lerobot_made, envs_dir, monkeypatch):
    from app.envs.manage import RUNNER_DIR
    from app.jobs.backends import LocalBackend

    spec = {"kind": "evaluate", "checkpoint": str(lerobot_made["diffusion"]),
            "dataset": str(lerobot_made["dataset"]), "episodes": None}
    killed: list[str] = []

    def kill_the_runner_once_under_way(progress: float | None) -> bool:
        if progress is not None and not killed:  # the policy is loaded and frames are flowing
            found = subprocess.run(["pgrep", "-f", str(RUNNER_DIR)], capture_output=True, text=True)
            killed.extend(found.stdout.split())
            subprocess.run(["kill", "-9", *killed], check=True)
        return True

    monkeypatch.setenv("VITACEVAL_ENVS_DIR", str(envs_dir))
    outcome = LocalBackend().run(spec, timeout_s=600, heartbeat=kill_the_runner_once_under_way)
    assert killed, "the evaluation ended before the test could kill its runner"
    assert outcome.result is None and not outcome.cancelled
    assert "the runner stopped during" in outcome.error and "exit -9" in outcome.error


def _act_hdf5(folder: Path, camera: str = "top") -> Path:
    """The tiny dataset's frames again, as ACT ``episode_N.hdf5`` files (the same uint8 pixels)."""
    import h5py

    from tests.envs.lerobot_tools import LENGTHS, frame

    folder.mkdir()
    for episode, length in enumerate(LENGTHS):
        frames = [frame(episode, t) for t in range(length)]
        with h5py.File(folder / f"episode_{episode}.hdf5", "w") as handle:
            handle.attrs["fps"] = 10
            handle["action"] = np.stack([f["action"] for f in frames])
            handle["observations/qpos"] = np.stack([f["observation.state"] for f in frames])
            handle[f"observations/images/{camera}"] = np.stack([f["observation.images.top"] for f in frames])
    return folder


@pytest.mark.parametrize("policy", ["act", "diffusion"])
def test_an_act_hdf5_dataset_feeds_a_lerobot_policy_as_lerobot_feeds_it(lerobot_made, envs_dir, lerobot_python,
                                                                         tmp_path, policy):
    hdf5 = _act_hdf5(tmp_path / "act-hdf5")
    out = tmp_path / "pred.json"
    done = _cli(envs_dir, "predict", "--checkpoint", lerobot_made[policy], "--dataset", hdf5,
                "--episode", 2, "--frame", 5, "--seed", 3, "--json", out)
    assert done.returncode == 0, done.stderr
    # lerobot's own call on the LeRobot v3 copy of the same frames: qpos is observation.state,
    # /observations/images/top is observation.images.top.
    tool(lerobot_python, "reference", lerobot_made[policy], lerobot_made["dataset"], 2, 5, 3, tmp_path / "ref.json")
    reference = np.array(json.loads((tmp_path / "ref.json").read_text())["actions"])
    np.testing.assert_allclose(np.array(json.loads(out.read_text())["actions"]), reference, atol=1e-5, rtol=0)

    report_path = tmp_path / "report.json"
    done = _cli(envs_dir, "evaluate", "--checkpoint", lerobot_made[policy], "--dataset", hdf5, "--json",
                report_path, "--device", "auto")
    assert done.returncode == 0, done.stderr
    report = json.loads(report_path.read_text())
    assert report["dataset"]["format"] == "act-hdf5"
    assert report["episodes"] == [2] and report["excluded_training_episodes"] == [0, 1]
    assert report["throughput"]["windows"] == 14
    assert report["features"] == {"observation.state": "state", "observation.images.top": "camera:top"}
    assert report["latency_ms"]["device"] == "cpu"  # auto, on this machine


def test_an_act_hdf5_dataset_without_the_policys_camera_is_refused_naming_it(lerobot_made, tmp_path,
                                                                            monkeypatch):
    from app.offline.errors import MissingColumnsError
    from app.offline.lerobot_eval import predict_lerobot

    hdf5 = _act_hdf5(tmp_path / "act-hdf5", camera="front")
    monkeypatch.setenv("VITACEVAL_ENVS_DIR", str(tmp_path / "no-envs"))  # refused before a runner starts
    with pytest.raises(MissingColumnsError) as caught:
        predict_lerobot(lerobot_made["act"], hdf5, 0, 3)
    message = str(caught.value)
    assert "lacks what the policy reads: observation.images.top" in message
    assert "/observations/images/front" in message and "/observations/qpos" in message


def test_a_device_the_machine_lacks_is_refused_naming_it_and_nothing_is_written(lerobot_made, envs_dir,
                                                                               tmp_path):
    out = tmp_path / "pred.json"
    done = _cli(envs_dir, "predict", "--checkpoint", lerobot_made["act"], "--dataset", lerobot_made["dataset"],
                "--episode", 2, "--frame", 5, "--device", "cuda", "--json", out)
    assert done.returncode == 1 and not out.exists()
    assert f"error: device 'cuda' was asked for, but {socket.gethostname()} has no CUDA device" in done.stderr
    done = _cli(envs_dir, "evaluate", "--checkpoint", lerobot_made["act"], "--dataset", lerobot_made["dataset"],
                "--device", "tpu", "--json", out)
    assert done.returncode == 1 and not out.exists()
    assert "device 'tpu' is none of auto, cpu, cuda, cuda:N, mps" in done.stderr


def _config_only(lerobot_python: Path, policy: str, folder: Path) -> Path:
    """A π0 or SmolVLA folder: config.json saved by lerobot's own config class; their weights cannot
    be had here, so a small safetensors file stands where the weights go (recognition reads headers)."""
    from safetensors.numpy import save_file

    tool(lerobot_python, "config", policy, folder)
    save_file({"placeholder": np.zeros(3, np.float32)}, str(folder / "model.safetensors"))
    return folder


@pytest.mark.parametrize("policy, extra", [("pi0", "pi"), ("smolvla", "smolvla")])
def test_pi0_and_smolvla_folders_are_recognised_and_refused_naming_the_extra_they_need(
        lerobot_made, lerobot_python, envs_dir, tmp_path, policy, extra):
    folder = _config_only(lerobot_python, policy, tmp_path / policy)
    meta = inspect_lerobot(folder)
    io = meta["io_spec"]
    assert (meta["policy"], io["policy_type"], io["chunk_size"], io["action_dim"]) == (policy, policy, 50, 4)
    assert io["input_features"] == {"observation.state": {"type": "STATE", "shape": [4]},
                                    "observation.images.top": {"type": "VISUAL", "shape": [3, 24, 32]}}
    out = tmp_path / "pred.json"
    done = _cli(envs_dir, "predict", "--checkpoint", folder, "--dataset", lerobot_made["dataset"],
                "--episode", 2, "--frame", 5, "--json", out)
    assert done.returncode == 1 and not out.exists()
    assert f"{policy} policies need the {extra} extra (lerobot[{extra}])" in done.stderr
    assert f"add it with `vitaceval env create lerobot --extra {extra}`" in done.stderr


def test_an_extra_goes_into_a_ready_environment_without_rebuilding_it(lerobot_made, lerobot_python, envs_dir,
                                                                      tmp_path):
    from app.envs.manage import MANIFEST, require_ready

    copy = tmp_path / "envs"
    copy.mkdir()
    # Hard links: a copy in seconds, and the shared environment is never written (pip adds files,
    # the manifest is replaced, not rewritten in place).
    subprocess.run(["cp", "-al", str(envs_dir / "lerobot"), str(copy / "lerobot")], check=True)
    shared = (envs_dir / "lerobot" / MANIFEST).read_text()
    assert _cli(copy, "env", "create", "lerobot", "--extra", "pie").returncode == 1  # no such extra
    done = _cli(copy, "env", "create", "lerobot", "--extra", "pi", timeout=1800)  # ~60 MB from PyPI
    assert done.returncode == 0, done.stderr
    assert "adding pi (lerobot[pi])" in done.stdout and "creating a venv" not in done.stdout
    manifest = json.loads((copy / "lerobot" / MANIFEST).read_text())
    assert manifest["extras"] == ["pi"] and manifest["packages"]["transformers"] == "5.5.4"
    assert manifest["build_seconds"] == json.loads(shared)["build_seconds"]  # not rebuilt
    assert (envs_dir / "lerobot" / MANIFEST).read_text() == shared
    listed = _cli(copy, "env", "list")
    assert listed.returncode == 0 and "extras: pi" in listed.stdout
    checked = _cli(copy, "env", "check", "lerobot")  # imports lerobot's π0 modelling code too
    assert checked.returncode == 0, checked.stderr
    # π0 folders now pass; SmolVLA still needs its own extra.
    assert require_ready("lerobot", root=copy, policy_type="pi0") == copy / "lerobot/bin/python"
    from app.offline.errors import WorkerEnvironmentError

    with pytest.raises(WorkerEnvironmentError, match="--extra smolvla"):
        require_ready("lerobot", root=copy, policy_type="smolvla")
