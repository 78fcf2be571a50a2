"""Worker environments without building one: states and repair commands, the Python search,
the runner protocol spoken by a real runner process, and what the runner may import."""

from __future__ import annotations

import ast
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.envs import manage
from app.envs.backends import backend
from app.envs.client import RunnerClient
from app.envs.runner import protocol
from app.offline.errors import DeviceError, RunnerError, WorkerEnvironmentError

ROOT = Path(__file__).resolve().parents[2]
RUNNER_STDLIB_OK = {"protocol", "devices", "lerobot_policy", "numpy", "torch", "lerobot"}


def _cli(*args: str, envs: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), VITACEVAL_ENVS_DIR=str(envs))
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=120)


def test_arrays_cross_the_protocol_bit_for_bit(tmp_path):
    values = {"state": np.random.default_rng(0).normal(size=(3, 7)).astype(np.float32),
              "image": np.arange(2 * 4 * 3, dtype=np.uint8).reshape(2, 4, 3)}
    path = tmp_path / "line"
    with open(path, "w") as out:
        protocol.write_message(out, {"id": 1, "op": "step", "observation": values, "task": "pick"})
    assert len(path.read_text().splitlines()) == 1
    with open(path) as inp:
        back = protocol.read_message(inp)
    assert back["task"] == "pick"
    for key, array in values.items():
        assert back["observation"][key].dtype == array.dtype
        np.testing.assert_array_equal(back["observation"][key], array)


def test_runner_answers_in_a_plain_python_and_reports_failures_without_dying():
    with RunnerClient(Path(sys.executable)) as runner:
        hello = runner.request("hello")
        assert hello["protocol"] == protocol.PROTOCOL == 2 and hello["runner"] == "vitaceval-runner"
        assert hello["web_app_modules"] == []  # -I: vitaceval's app is not even importable
        with pytest.raises(RunnerError, match="no policy loaded"):
            runner.request("step", observation={})
        with pytest.raises(RunnerError, match="unknown op 'train'"):
            runner.request("train")
        assert runner.request("hello")["protocol"] == 2  # still serving


def test_the_runner_says_which_devices_it_has_and_refuses_one_it_lacks_before_loading(tmp_path):
    # This machine's Python has a CPU build of torch and no GPU: the runner's own rule, in it.
    with RunnerClient(Path(sys.executable)) as runner:
        devices = runner.request("devices")
        assert (devices["auto"], devices["cuda"], devices["cpu"]) == ("cpu", [], True)
        assert devices["host"] == socket.gethostname() and devices["torch"]
        nothing = tmp_path / "not-even-a-folder"  # the device is refused before the checkpoint is read
        with pytest.raises(DeviceError) as caught:
            runner.request("load", checkpoint=str(nothing), device="cuda")
        assert str(caught.value).startswith(f"device 'cuda' was asked for, but {socket.gethostname()} "
                                            "has no CUDA device")
        assert "use cpu, or auto" in str(caught.value)
        with pytest.raises(DeviceError, match=r"device 'cuda:1' was asked for.*no CUDA device"):
            runner.request("load", checkpoint=str(nothing), device="cuda:1")
        with pytest.raises(DeviceError, match=r"device 'mps' was asked for, but .* has no MPS"):
            runner.request("load", checkpoint=str(nothing), device="mps")
        with pytest.raises(DeviceError, match="device 'gpu' is none of auto, cpu, cuda, cuda:N, mps"):
            runner.request("load", checkpoint=str(nothing), device="gpu")
        with pytest.raises(RunnerError, match="No module named 'lerobot'"):  # auto passed: on to lerobot
            runner.request("load", checkpoint=str(nothing), device="auto")


def test_a_runner_that_dies_is_an_error_with_its_last_words(tmp_path):
    script = tmp_path / "python"
    script.write_text(f"#!/bin/sh\necho 'out of memory' >&2\nexit 137\n# {sys.executable}\n")
    script.chmod(0o755)
    runner = RunnerClient(script)
    with pytest.raises(RunnerError, match=r"stopped during hello \(exit 137\).*out of memory"):
        runner.request("hello")
    runner.close()


def test_the_runner_imports_only_the_standard_library_numpy_torch_and_lerobot():
    stdlib = set(sys.stdlib_module_names)
    for path in sorted(manage.RUNNER_DIR.glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                top = name.split(".")[0]
                assert top in stdlib or top in RUNNER_STDLIB_OK or top == "__future__", (path.name, name)


def test_env_list_and_check_name_the_command_that_repairs_each_state(tmp_path):
    spec = backend("lerobot")
    out = _cli("env", "list", "--json", envs=tmp_path)
    assert out.returncode == 0, out.stderr
    (missing,) = json.loads(out.stdout)
    assert (missing["state"], missing["repair"]) == ("missing", "vitaceval env create lerobot")

    folder = tmp_path / "lerobot"
    (folder / "bin").mkdir(parents=True)
    out = _cli("env", "check", "lerobot", envs=tmp_path)
    assert out.returncode == 1
    assert "incomplete" in out.stderr and "vitaceval env create lerobot --force" in out.stderr

    manifest = {"backend": "lerobot", "constraints_sha256": "0" * 64}
    (folder / manage.MANIFEST).write_text(json.dumps(manifest))
    assert manage.status("lerobot", root=tmp_path).state == "stale"

    manifest["constraints_sha256"] = spec.constraints_sha256()
    (folder / manage.MANIFEST).write_text(json.dumps(manifest))
    (folder / "bin" / "python").symlink_to(tmp_path / "gone")
    found = manage.status("lerobot", root=tmp_path)
    assert (found.state, found.detail) == ("broken", "its Python does not run")
    with pytest.raises(WorkerEnvironmentError, match="repair it with `vitaceval env create lerobot --force`"):
        manage.require_ready("lerobot", root=tmp_path)


def test_a_missing_environment_is_reported_by_predict_with_its_repair(tmp_path):
    folder = tmp_path / "policy"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"type": "act", "input_features": {},
                                                    "output_features": {"action": {"type": "ACTION", "shape": [14]}}}))
    from safetensors.numpy import save_file

    save_file({"w": np.zeros(2, np.float32)}, str(folder / "model.safetensors"))
    dataset = ROOT / "tests/offline/fixtures/lerobot-0.6.1-images"
    out = _cli("predict", "--checkpoint", str(folder), "--dataset", str(dataset), "--episode", "0",
               "--frame", "3", "--json", str(tmp_path / "p.json"), envs=tmp_path / "envs")
    assert out.returncode == 1
    assert "the lerobot worker environment" in out.stderr and "is missing" in out.stderr
    assert "`vitaceval env create lerobot`" in out.stderr
    assert not (tmp_path / "p.json").exists()


def test_no_python_new_enough_is_a_message_naming_how_to_get_one(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.setenv("PYENV_ROOT", str(tmp_path / "pyenv"))
    monkeypatch.setenv("UV_PYTHON_INSTALL_DIR", str(tmp_path / "uv"))
    with pytest.raises(WorkerEnvironmentError) as caught:
        manage.find_python(backend("lerobot"))
    message = str(caught.value)
    assert "needs Python 3.12 or newer and none was found" in message
    assert "pyenv install 3.12" in message and "--python PATH" in message
    with pytest.raises(WorkerEnvironmentError, match="is not a Python 3.12 or newer"):
        manage.find_python(backend("lerobot"), Path(sys.executable))  # this suite's 3.11


def test_the_search_takes_the_python_the_pins_were_made_with(tmp_path, monkeypatch):
    found = manage.find_python(backend("lerobot"))
    assert manage.python_version(found) == (3, 12)


def test_the_web_process_never_imports_torch_or_lerobot():
    code = ("import sys, app.web.main, app.web.api.evaluations, app.services.registry, app.jobs.worker, "
            "app.envs.manage, app.envs.client, app.offline.lerobot_checkpoint; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'lerobot')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)), check=True)
    assert out.stdout.strip() == "[]"
