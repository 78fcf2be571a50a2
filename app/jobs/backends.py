"""Where a job's process runs: ``local`` (a subprocess here) or ``ray`` (a Ray task)."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# Called about once a second with the latest progress (or None); returns False to cancel.
Heartbeat = Callable[[float | None], bool]
_TAIL = 2000


@dataclass(frozen=True)
class Outcome:
    """How a job ended: a result, or an error a person can act on, or a cancellation."""

    result: dict[str, Any] | None = None
    error: str = ""
    cancelled: bool = False


OFFLINE_PACKAGES = ("torch", "safetensors", "h5py", "cv2", "pyarrow", "av", "PIL")


def missing_offline_packages() -> list[str]:
    """The offline-evaluation packages this Python lacks (looked up, never imported)."""
    return [name for name in OFFLINE_PACKAGES if importlib.util.find_spec(name) is None]


def offline_install_hint(missing: list[str]) -> str:
    """What to install so this machine can run offline evaluations."""
    return (f"this worker cannot run offline evaluations: {', '.join(missing)} "
            f"{'is' if len(missing) == 1 else 'are'} not installed; install the offline extra "
            "(pip install torch==2.13.0 && pip install 'vitaceval[offline]') and restart the worker")


class LocalBackend:
    """Each job in its own ``python -m app.offline.run_job`` subprocess on this machine."""

    name = "local"

    def run(self, spec: dict[str, Any], *, timeout_s: float, heartbeat: Heartbeat,
            wants_gpu: bool = False, env: dict[str, str] | None = None) -> Outcome:
        """Run one job spec to its end, enforcing the timeout and honouring cancellation
        (``env``: variables the job's process gets on top of this one's)."""
        missing = missing_offline_packages()
        if missing:
            return Outcome(error=offline_install_hint(missing))
        with tempfile.TemporaryDirectory(prefix="vitaceval-job-") as tmp:
            spec_path, result_path = Path(tmp) / "spec.json", Path(tmp) / "result.json"
            spec_path.write_text(json.dumps(spec))
            err_path = Path(tmp) / "stderr.txt"
            with open(err_path, "wb") as err:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "app.offline.run_job", str(spec_path), str(result_path)],
                    stdout=subprocess.PIPE, stderr=err, start_new_session=True,
                    cwd=_project_root(), env=_child_env(env))
                stopped = _supervise(proc, timeout_s, heartbeat)
            if stopped:
                return stopped
            return _outcome(proc.returncode, result_path, err_path)


def _supervise(proc: subprocess.Popen, timeout_s: float, heartbeat: Heartbeat) -> Outcome | None:
    """Relay progress lines to the heartbeat until the process ends; stop it if asked."""
    lines: queue.Queue[bytes] = queue.Queue()
    reader = threading.Thread(target=_pump, args=(proc.stdout, lines), daemon=True)
    reader.start()
    deadline = time.monotonic() + timeout_s
    progress: float | None = None
    while proc.poll() is None:
        try:
            progress = _progress(lines.get(timeout=1.0), progress)
            while not lines.empty():
                progress = _progress(lines.get_nowait(), progress)
        except queue.Empty:
            pass
        if time.monotonic() > deadline:
            _kill(proc)
            return Outcome(error=f"timed out after {timeout_s:.0f} s (the job's timeout_s); "
                                 "the evaluation process was stopped")
        if not heartbeat(progress):
            _kill(proc)
            return Outcome(cancelled=True, error="cancelled")
    reader.join(timeout=5)
    return None


def _pump(stream, out: queue.Queue) -> None:
    for line in iter(stream.readline, b""):
        out.put(line)
    stream.close()


def _progress(line: bytes, current: float | None) -> float | None:
    try:
        value = json.loads(line).get("progress")
    except (ValueError, AttributeError):
        return current
    return float(value) if isinstance(value, int | float) else current


def _kill(proc: subprocess.Popen) -> None:
    """Stop the job's whole process group (it may have started children)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


def _outcome(returncode: int, result_path: Path, err_path: Path) -> Outcome:
    result = None
    if result_path.is_file():
        try:
            result = json.loads(result_path.read_text())
        except ValueError:
            result = None
    if returncode == 0 and isinstance(result, dict) and "error" not in result:
        return Outcome(result=result)
    if isinstance(result, dict) and result.get("error"):
        return Outcome(error=str(result["error"]))
    tail = err_path.read_bytes()[-_TAIL:].decode(errors="replace").strip()
    how = (f"was killed by signal {-returncode}" if returncode < 0
           else f"exited with status {returncode}")
    return Outcome(error=f"the evaluation process {how} without a result"
                         + (f"; last output: {tail}" if tail else ""))


def _project_root() -> str:
    return str(Path(__file__).resolve().parents[2])


def _child_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = {**os.environ, **(extra or {})}
    root = _project_root()
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _forget_cached_token() -> None:
    """Make Ray read its token again (RAY_AUTH_TOKEN[_PATH]) at the next ``ray.init``.

    Ray's token loader reads the token once per process and keeps it, so a worker that first
    failed without a token, or connected to another cluster, would present the old one.
    """
    try:
        from ray._raylet import AuthenticationTokenLoader
    except ImportError:  # a Ray without token authentication
        return
    AuthenticationTokenLoader.instance().reset_cache()


class RayBackend:
    """Each job as a Ray task on a cluster (``RAY_ADDRESS``); asks for a GPU when wanted.

    Checkpoint and dataset paths must be visible to the cluster's nodes (shared storage),
    and vitaceval must be installed there. A job that runs in a worker environment (a lerobot
    policy) finds it on the node at the worker's own path (``VITACEVAL_ENVS_DIR``, else
    ``DATA_DIR/envs``): the task checks it there before anything starts and fails the job,
    naming the node and the command that builds it, when it is not ready. Ray itself cannot
    run the task in that environment (``runtime_env.py_executable``): Ray would have to be
    installed in it, in the cluster's Python version. Progress arrives when the task ends.
    """

    name = "ray"

    def __init__(self, address: str | None, *, token_file: Path | None = None,
                 envs_dir: Path | None = None) -> None:
        ray = _import_ray()
        self._ray = ray
        self.envs_dir = envs_dir
        if token_file is not None:
            os.environ["RAY_AUTH_TOKEN_PATH"] = str(token_file)
        if not ray.is_initialized():
            _forget_cached_token()  # Ray keeps the first token it read for the life of the process
            try:
                ray.init(address=address or "auto", include_dashboard=False, log_to_driver=False,
                         ignore_reinit_error=True)
            except Exception as exc:
                raise RayConnectError(_ray_connect_message(address, exc)) from exc
        self._task = ray.remote(max_retries=0)(_run_in_ray)

    def run(self, spec: dict[str, Any], *, timeout_s: float, heartbeat: Heartbeat,
            wants_gpu: bool = False) -> Outcome:
        """Submit the job to Ray and wait for it, honouring timeout and cancellation."""
        ray = self._ray
        if wants_gpu and not ray.cluster_resources().get("GPU"):
            if spec.get("device", "auto") != "auto":
                return Outcome(error=f"the job asks for device {spec['device']!r} and the Ray cluster has "
                                     "no GPU (ray.cluster_resources()); queue it with device cpu or auto, "
                                     "or add a GPU node")
            wants_gpu = False  # auto: a GPU where there is one, and this cluster has none
        envs = str(self.envs_dir) if self.envs_dir is not None else None
        ref = self._task.options(num_cpus=1, num_gpus=1 if wants_gpu else 0).remote(spec, timeout_s,
                                                                                    envs)
        deadline = time.monotonic() + timeout_s + 30
        while True:
            ready, _ = ray.wait([ref], timeout=1.0)
            if ready:
                break
            if time.monotonic() > deadline:
                ray.cancel(ref, force=True)
                return Outcome(error=f"timed out after {timeout_s:.0f} s on the Ray cluster")
            if not heartbeat(None):
                ray.cancel(ref, force=True)
                return Outcome(cancelled=True, error="cancelled")
        try:
            returned = ray.get(ref)
        except Exception as exc:  # noqa: BLE001 - a dead Ray worker is a failed job, not a crash
            return Outcome(error=f"the Ray task failed: {type(exc).__name__}: {exc}"[:_TAIL])
        node = returned.pop("node", "?")
        if returned["error"] and not returned["cancelled"]:
            returned["error"] = f"on Ray node {node}: {returned['error']}"
        return Outcome(**returned)


def _run_in_ray(spec: dict[str, Any], timeout_s: float, envs_dir: str | None = None) -> dict[str, Any]:
    """Inside a Ray worker: check the job's worker environment on this node, then run the job
    like the local backend does; returns the outcome and the node's name."""
    node = socket.gethostname()
    refused = environment_refusal(spec, Path(envs_dir) if envs_dir else None)
    if refused:
        return {"result": None, "error": refused, "cancelled": False, "node": node}
    extra = {"VITACEVAL_ENVS_DIR": envs_dir} if envs_dir else None
    outcome = LocalBackend().run(spec, timeout_s=timeout_s, heartbeat=lambda _p: True, env=extra)
    return {"result": outcome.result, "error": outcome.error, "cancelled": outcome.cancelled,
            "node": node}


def environment_refusal(spec: dict[str, Any], envs_dir: Path | None) -> str:
    """Why this machine cannot run the job's worker environment (``""`` when it can, or the job
    needs none): its state there and the command that builds it on this machine."""
    from app.envs.manage import envs_root, status
    from app.offline.run_job import environment_of

    name = environment_of(spec)
    if name is None:
        return ""
    root = envs_dir or envs_root()
    found = status(name, root=root)
    if found.ready:
        return ""
    return (f"the {name} worker environment at {found.path} is {found.state} ({found.detail}) "
            f"on this node; build it there (`VITACEVAL_ENVS_DIR={root} {found.repair}`), or set the "
            "worker's VITACEVAL_ENVS_DIR to a folder every node shares")


class RayConnectError(RuntimeError):
    """The worker could not reach (or was refused by) the Ray cluster."""


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise RayConnectError("the Ray backend needs Ray on the worker: "
                              "pip install 'vitaceval[ray]'") from None
    return ray


def _ray_connect_message(address: str | None, exc: Exception) -> str:
    """Why the connection failed, and what to set, in the worker's words."""
    where = address or "auto (RAY_ADDRESS or a local head)"
    if type(exc).__name__ == "AuthenticationError" or "authentication" in str(exc).lower():
        return (f"the Ray cluster at {where} wants an authentication token: copy the head's token "
                "(`ray get-auth-token` on the head) into a file and set VITACEVAL_RAY_AUTH_TOKEN_FILE "
                "(or RAY_AUTH_TOKEN / RAY_AUTH_TOKEN_PATH) for the worker")
    return f"cannot connect to the Ray cluster at {where}: {type(exc).__name__}: {exc}"[:_TAIL]


def make_backend(name: str, *, ray_address: str | None = None, ray_token_file: Path | None = None,
                 envs_dir: Path | None = None) -> LocalBackend | RayBackend:
    """The backend called ``name`` (``envs_dir``: where Ray nodes find worker environments)."""
    if name == "local":
        return LocalBackend()
    if name == "ray":
        return RayBackend(ray_address, token_file=ray_token_file, envs_dir=envs_dir)
    raise ValueError(f"unknown job backend {name!r}; use 'local' or 'ray'")
