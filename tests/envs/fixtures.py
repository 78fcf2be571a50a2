"""The lerobot worker environment and tiny lerobot checkpoints, built once and cached.

The environment lives in ``VITACEVAL_TEST_ENVS_DIR`` (default ``~/.cache/vitaceval/envs``):
built by ``app.envs.manage.create`` the first time (minutes: lerobot's torch is a CUDA build
of several GB on x86_64), reused while the shipped constraints file is unchanged. If it
cannot be built, every test that needs it fails, naming the command that repairs it.

The tiny dataset and the ACT and Diffusion Policy checkpoints are made by the real lerobot
(``lerobot_tools.py``, inside the environment) and cached beside it, keyed by the hash of
that script and of the constraints, so a change to either makes them again.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from app.envs.backends import backend
from app.envs.manage import create, env_python, status
from app.offline.errors import WorkerEnvironmentError

ENVS = Path(os.environ.get("VITACEVAL_TEST_ENVS_DIR", Path.home() / ".cache/vitaceval/envs")).resolve()
TOOLS = Path(__file__).with_name("lerobot_tools.py")
POLICIES = ("act", "diffusion")


@contextlib.contextmanager
def _locked(path: Path):
    """One pytest worker builds at a time; the others wait and then reuse."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        yield


@pytest.fixture(scope="session")
def lerobot_python() -> Path:
    """The interpreter of a ready lerobot environment (built here when needed)."""
    with _locked(ENVS / ".build.lock"):
        if not status("lerobot", root=ENVS).ready:
            try:
                create("lerobot", root=ENVS, log=print)
            except WorkerEnvironmentError as error:
                pytest.fail(f"the lerobot worker environment cannot be built here: {error}; "
                            f"repair: VITACEVAL_ENVS_DIR={ENVS} vitaceval env create lerobot --force",
                            pytrace=False)
    return env_python(ENVS / "lerobot")


@pytest.fixture(scope="session")
def envs_dir(lerobot_python: Path) -> Path:
    """The folder that holds the ready environment (for ``VITACEVAL_ENVS_DIR``)."""
    return ENVS


def tool(python: Path, *args: str | Path) -> None:
    """Run ``lerobot_tools.py`` in the environment (offline: no hub)."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}
    env.pop("PYTHONPATH", None)
    subprocess.run([str(python), str(TOOLS), *map(str, args)], check=True, env=env,
                   stdout=subprocess.DEVNULL)


@pytest.fixture(scope="session")
def lerobot_made(lerobot_python: Path) -> dict[str, Path]:
    """{"dataset": DIR, "act": DIR, "diffusion": DIR}: made by lerobot, cached by content."""
    key = hashlib.sha256(TOOLS.read_bytes() + backend("lerobot").constraints.read_bytes()).hexdigest()
    folder = ENVS / f"fixtures-{key[:16]}"
    with _locked(ENVS / ".fixtures.lock"):
        if not (folder / "done").exists():
            shutil.rmtree(folder, ignore_errors=True)
            tool(lerobot_python, "dataset", folder / "tiny")
            for policy in POLICIES:
                tool(lerobot_python, "train", policy, folder / "tiny", folder / f"train-{policy}")
            (folder / "done").write_text("ok\n")
    found = {"dataset": folder / "tiny"}
    for policy in POLICIES:
        found[policy] = folder / f"train-{policy}/checkpoints/last/pretrained_model"
    return found


def register_made(client, headers: dict, made: dict[str, Path]) -> tuple[int, int]:
    """(checkpoint id, dataset id): lerobot's tiny ACT checkpoint, as policy ACT, and its dataset,
    registered over the API."""
    r = client.post("/api/v1/checkpoints/register", headers=headers,
                    json={"policy": "ACT", "path": str(made["act"])})
    assert r.status_code == 201, r.text
    checkpoint_id = r.json()["checkpoint_id"]
    r = client.post("/api/v1/datasets", headers=headers, json={"path": str(made["dataset"])})
    assert r.status_code == 201, r.text
    return checkpoint_id, r.json()["id"]
