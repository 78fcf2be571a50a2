"""The built wheel is a whole product: templates and migrations inside, no torch in the base install.

The wheel is installed into a fresh virtual environment (no editable checkout on its path), whose
third-party packages are this environment's minus the ``offline`` extra, so what it runs is what a
lab server that only grades and shows tables would run.
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import sysconfig
import time
import tomllib
import zipfile
from email.parser import Parser
from importlib import metadata
from pathlib import Path

import httpx
import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[2]
# PyAV is not among them: the web process remuxes rollout videos with it.
OFFLINE = ("torch", "safetensors", "h5py", "opencv-python-headless", "pyarrow", "pillow")
MODULES = OFFLINE + ("pil", "cv2", "opencv_python_headless")  # import and wheel names


# One worker builds the wheel for both tests: two `pip wheel` runs in one source tree at once
# race on setuptools' build folder (seen once in CI).
pytestmark = pytest.mark.xdist_group("wheel")


def _build_requirements_installed() -> bool:
    """Whether every ``[build-system] requires`` of pyproject.toml is installed here."""
    wanted = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    for line in wanted:
        req = Requirement(line)
        try:
            if not req.specifier.contains(metadata.version(req.name), prereleases=True):
                return False
        except metadata.PackageNotFoundError:
            return False
    return True


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    # Where this environment meets pyproject's build requirements, it builds the wheel (the same
    # files as an isolated build, without installing a build environment first: 4x faster).
    here = ["--no-build-isolation"] if _build_requirements_installed() else []
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", *here, "-q",
                            "-w", str(out), str(ROOT)], capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, f"pip wheel failed:\n{built.stdout}\n{built.stderr}"
    (found,) = out.glob("vitaceval-*.whl")
    return found


@pytest.fixture(scope="module")
def light_venv(tmp_path_factory, wheel) -> Path:
    """A fresh venv with the wheel, and every package here except the offline extra's."""
    base = tmp_path_factory.mktemp("light")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(base / "venv")], check=True)
    farm = base / "packages"
    farm.mkdir()
    here = Path(sysconfig.get_paths()["purelib"])
    for entry in here.iterdir():
        name = entry.name.lower()
        if name.startswith(("__editable__", "vitaceval", "_virtualenv")) or name.endswith(".pth"):
            continue
        if any(re.match(rf"{pkg}([-_.].*)?$", name) for pkg in MODULES):
            continue
        (farm / entry.name).symlink_to(entry)
    py = base / "venv" / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    (site / "outer.pth").write_text(str(farm) + "\n")
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
                   check=True, capture_output=True, timeout=300)
    return base / "venv"


def test_the_wheel_carries_templates_and_migrations_and_torch_is_an_extra(wheel):
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        meta = Parser().parsestr(zf.read(next(n for n in names if n.endswith("METADATA"))).decode())
    assert "app/_bundled/templates/base.html" in names
    assert "app/_bundled/migrations/env.py" in names
    assert any(n.startswith("app/_bundled/migrations/versions/0001_") for n in names)
    # A worker environment is built from the pins the package ships, by the runner it ships.
    assert {"app/envs/constraints/lerobot.txt", "app/envs/runner/__main__.py"} <= names
    requires = meta.get_all("Requires-Dist")
    base = [r for r in requires if "extra ==" not in r]
    assert not [r for r in base if r.split(">")[0].split("=")[0].split("[")[0].strip() in OFFLINE]
    offline = [r for r in requires if 'extra == "offline"' in r]
    assert {r.split(">")[0].strip() for r in offline} == set(OFFLINE)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.slow
def test_the_installed_wheel_migrates_serves_pages_and_its_worker_names_the_extra(light_venv, tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("VITACEVAL_", "PYTHON"))}
    env.update(VITACEVAL_DATA_DIR=str(tmp_path / "var"), VITACEVAL_SECRET_KEY="k" * 32)
    bin_ = light_venv / "bin"
    where = subprocess.run([str(bin_ / "python"), "-c", "import app, importlib.util as u; "
                            "print(app.__file__); print(u.find_spec('torch'))"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, check=True).stdout
    assert str(light_venv) in where.splitlines()[0] and where.splitlines()[1] == "None"

    up = subprocess.run([str(bin_ / "vitaceval"), "db", "upgrade"], cwd=tmp_path, env=env,
                        capture_output=True, text=True, timeout=120)
    assert up.returncode == 0, up.stderr
    assert "is at revision" in up.stdout

    port = _free_port()
    proc = subprocess.Popen([str(bin_ / "vitaceval"), "serve", "--no-worker", "--port", str(port)],
                            cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        page = _get_when_up(f"http://127.0.0.1:{port}/login", proc)
        assert page.status_code == 200 and 'name="csrf_token"' in page.text
    finally:
        proc.terminate()
        proc.wait(15)

    worker = subprocess.run([str(bin_ / "vitaceval"), "worker", "--once"], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=120)
    assert worker.returncode == 0, worker.stderr
    assert "torch" in worker.stderr and "vitaceval[offline]" in worker.stderr


def _get_when_up(url: str, proc: subprocess.Popen, timeout: float = 60) -> httpx.Response:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"vitaceval serve exited: {proc.stderr.read().decode()[-2000:]}")
        try:
            return httpx.get(url, timeout=2)
        except httpx.HTTPError:
            time.sleep(0.2)
    pytest.fail(f"no answer from {url} within {timeout:.0f} s")
