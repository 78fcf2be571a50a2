"""Worker environments on disk: find a Python, build, check and list them.

An environment is a venv at ``ENVS/<backend>/`` (``VITACEVAL_ENVS_DIR``, else
``data_dir/envs``) installed with ``pip install -c <shipped constraints> <requirements>``.
Its manifest, ``vitaceval-env.json``, is written last: a folder without one is a build
that did not finish. The manifest records the constraints file's sha256, so an
environment built from other pins reads as stale.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from app.core.storage import sha256_file
from app.envs.backends import Backend, backend
from app.offline.errors import WorkerEnvironmentError

MANIFEST = "vitaceval-env.json"
RUNNER_DIR = Path(__file__).resolve().parent / "runner"
Log = Callable[[str], None]


def envs_root(data_dir: Path | None = None) -> Path:
    """Where worker environments live: ``VITACEVAL_ENVS_DIR``, else ``data_dir/envs``."""
    if os.environ.get("VITACEVAL_ENVS_DIR"):
        return Path(os.environ["VITACEVAL_ENVS_DIR"]).expanduser().resolve()
    if data_dir is None:
        from app.core.settings import get_settings

        data_dir = get_settings().data_dir
    return (Path(data_dir) / "envs").resolve()


def env_python(folder: Path) -> Path:
    """The environment's interpreter."""
    return folder / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def create_command(name: str, force: bool = False, extra: str | None = None) -> str:
    """The command that (re)builds an environment (or adds an extra), as a message shows it."""
    return f"vitaceval env create {name}" + (" --force" if force else "") + (f" --extra {extra}" if extra else "")


@dataclass
class EnvStatus:
    """What ``env check`` and ``env list`` report about one environment."""

    name: str
    path: str
    state: str  # ready | missing | incomplete | stale | broken
    detail: str = ""
    repair: str = ""
    manifest: dict[str, Any] = field(default_factory=dict)
    extras: list[str] = field(default_factory=list)  # installed from the shipped extras pins

    @property
    def ready(self) -> bool:
        """Whether jobs can run in it."""
        return self.state == "ready"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)


# --- finding a Python ------------------------------------------------------------------------


def python_candidates(minimum: tuple[int, int]) -> list[Path]:
    """Interpreters that may be new enough: on PATH, pyenv's, uv's (newest names first)."""
    names = [f"python{minimum[0]}.{minor}" for minor in range(minimum[1] + 3, minimum[1] - 1, -1)]
    found = [Path(p) for n in names if (p := shutil.which(n))]
    pyenv = Path(os.environ.get("PYENV_ROOT", Path.home() / ".pyenv")) / "versions"
    uv = Path(os.environ.get("UV_PYTHON_INSTALL_DIR", Path.home() / ".local/share/uv/python"))
    for pattern, base in (("*/bin/python3", pyenv), ("cpython-*/bin/python3", uv)):
        if base.is_dir():
            found += sorted(base.glob(pattern))
    return found


def python_version(executable: Path) -> tuple[int, int] | None:
    """(major, minor) of an interpreter that can make venvs with pip, else None."""
    probe = "import sys, venv, ensurepip; print(*sys.version_info[:2])"
    try:
        out = subprocess.run([str(executable), "-I", "-c", probe], capture_output=True, text=True,
                             timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0:
        return None
    major, minor = out.stdout.split()
    return int(major), int(minor)


def find_python(spec: Backend, explicit: Path | None = None) -> Path:
    """An interpreter for ``spec`` (the minor version its pins were made with first), or an
    error naming how to get one."""
    if explicit is not None:
        version = python_version(explicit)
        if version is None or version < spec.python:
            raise WorkerEnvironmentError(
                f"{explicit} is not a Python {spec.python_label} or newer with venv and ensurepip "
                f"(found {'.'.join(map(str, version)) if version else 'none that runs'})")
        return explicit
    usable = [(version, candidate) for candidate in python_candidates(spec.python)
              if (version := python_version(candidate)) is not None and version >= spec.python]
    if usable:
        return min(usable, key=lambda pair: pair[0])[1]
    raise WorkerEnvironmentError(
        f"the {spec.name} environment needs Python {spec.python_label} or newer and none was found "
        f"(looked for python{spec.python_label} and newer on PATH, in pyenv's and uv's versions); "
        f"install one (`pyenv install {spec.python_label}`, `uv python install {spec.python_label}`, "
        f"or the system's python{spec.python_label} with its venv package), then run "
        f"`{create_command(spec.name)}` again, or name it with `--python PATH`")


# --- building ----------------------------------------------------------------------------------


def create(name: str, *, root: Path, python: Path | None = None, force: bool = False,
           extras: tuple[str, ...] = (), log: Log = print) -> EnvStatus:
    """Build the environment ``name`` under ``root`` (again, with ``force``) and add ``extras``
    to it; returns its status. Extras go into a ready environment without rebuilding it."""
    spec = backend(name)
    wanted = [spec.extra(e).name for e in extras]  # an unknown extra is refused before anything
    folder = root / name
    current = status(name, root=root)
    if current.ready and not force:
        missing = [e for e in wanted if e not in current.extras]
        if not missing:
            log(f"{name}: ready at {folder}" + (f" with {', '.join(current.extras)}" if current.extras else "")
                + " (use --force to rebuild)")
            return current
        return _add_extras(spec, folder, current.manifest, missing, log)
    interpreter = find_python(spec, python)
    started = time.perf_counter()
    if folder.exists():
        shutil.rmtree(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    log(f"{name}: creating a venv with {interpreter}")
    _run([str(interpreter), "-m", "venv", str(folder)], f"python -m venv {folder}")
    log(f"{name}: installing {' '.join(spec.requirements)} pinned by {spec.constraints.name}")
    pip = [str(env_python(folder)), "-m", "pip", "install", "--disable-pip-version-check",
           "-c", str(spec.constraints), *spec.requirements]
    _run(pip, "pip install", stream=log)
    _run([str(env_python(folder)), "-I", "-c", f"import {spec.probe}"], f"import {spec.probe}")
    manifest = {
        "backend": name,
        "python": ".".join(map(str, python_version(env_python(folder)) or ())),
        "base_python": str(interpreter),
        "constraints": spec.constraints.name,
        "constraints_sha256": spec.constraints_sha256(),
        "requirements": list(spec.requirements),
        "packages": _versions(folder, ("lerobot", "torch", "torchvision")),
        "extras": [],
        "build_seconds": round(time.perf_counter() - started, 1),
        "size_bytes": _size(folder),
        "created_at": datetime.now(UTC).isoformat(),
    }
    _write_manifest(folder, manifest)
    log(f"{name}: ready at {folder} in {manifest['build_seconds']:.0f} s")
    if wanted:
        return _add_extras(spec, folder, manifest, wanted, log)
    return status(name, root=root)


def _add_extras(spec: Backend, folder: Path, manifest: dict[str, Any], extras: list[str],
                log: Log) -> EnvStatus:
    """Install extras into a ready environment, pinned by both constraints files; the manifest
    names them only once they import (a failed install leaves the environment as it was ready)."""
    started = time.perf_counter()
    chosen = [spec.extra(e) for e in extras]
    requirements = [r for extra in chosen for r in extra.requirements]
    log(f"{spec.name}: adding {', '.join(extras)} ({' '.join(requirements)}) pinned by "
        f"{spec.constraints.name} and {spec.extras_constraints.name}")
    _run([str(env_python(folder)), "-m", "pip", "install", "--disable-pip-version-check",
          "-c", str(spec.constraints), "-c", str(spec.extras_constraints), *requirements],
         "pip install", stream=log)
    for extra in chosen:
        _run([str(env_python(folder)), "-I", "-c", f"import {extra.probe}"], f"import {extra.probe}")
    recorded = manifest.get("extras") if manifest.get("extras_sha256") == sha256_file(spec.extras_constraints) else []
    manifest = {**manifest,
                "extras": sorted(set(recorded or []) | set(extras)),
                "extras_constraints": spec.extras_constraints.name,
                "extras_sha256": sha256_file(spec.extras_constraints),
                "packages": _versions(folder, ("lerobot", "torch", "torchvision", "transformers")),
                "extras_seconds": round(time.perf_counter() - started, 1)}
    _write_manifest(folder, manifest)
    log(f"{spec.name}: {', '.join(extras)} added in {manifest['extras_seconds']:.0f} s")
    return status(spec.name, root=folder.parent)


def _write_manifest(folder: Path, manifest: dict[str, Any]) -> None:
    """The manifest, whole or not at all (a temporary file renamed over it)."""
    temporary = folder / f".{MANIFEST}.tmp"
    temporary.write_text(json.dumps(manifest, indent=2) + "\n")
    os.replace(temporary, folder / MANIFEST)


def _run(command: list[str], what: str, stream: Log | None = None) -> None:
    """Run a build step; its failure is an error quoting the step's last output lines."""
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    tail: list[str] = []
    assert proc.stdout is not None
    for line in proc.stdout:
        tail = (tail + [line.rstrip()])[-12:]
        if stream is not None and not line.startswith(("Requirement already", "  ")):
            stream(line.rstrip())
    if proc.wait() != 0:
        raise WorkerEnvironmentError(f"{what} failed (exit {proc.returncode}): " + " | ".join(tail))


def _versions(folder: Path, names: tuple[str, ...]) -> dict[str, str | None]:
    """Installed versions, read from the environment's metadata."""
    code = ("import importlib.metadata as m, json, sys\n"
            "def v(n):\n try: return m.version(n)\n except m.PackageNotFoundError: return None\n"
            "print(json.dumps({n: v(n) for n in sys.argv[1:]}))")
    out = subprocess.run([str(env_python(folder)), "-I", "-c", code, *names], capture_output=True,
                         text=True, timeout=60)
    return json.loads(out.stdout) if out.returncode == 0 else dict.fromkeys(names)


def _size(folder: Path) -> int:
    """Bytes on disk below ``folder``."""
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file() and not p.is_symlink())


# --- checking ----------------------------------------------------------------------------------


def status(name: str, *, root: Path, deep: bool = False) -> EnvStatus:
    """Whether the environment is ready; ``deep`` also imports its backend in the runner."""
    spec = backend(name)
    folder = root / name
    found = EnvStatus(name=name, path=str(folder), state="ready")
    manifest_path = folder / MANIFEST
    if not folder.exists():
        return _bad(found, "missing", "not built", create_command(name))
    if not manifest_path.is_file():
        return _bad(found, "incomplete", "its build did not finish", create_command(name, True))
    try:
        found.manifest = json.loads(manifest_path.read_text())
    except ValueError:
        return _bad(found, "broken", f"{MANIFEST} is not JSON", create_command(name, True))
    if found.manifest.get("constraints_sha256") != spec.constraints_sha256():
        return _bad(found, "stale", f"built from other pins than this vitaceval's {spec.constraints.name}",
                    create_command(name, True))
    if not env_python(folder).exists() or python_version(env_python(folder)) is None:
        return _bad(found, "broken", "its Python does not run", create_command(name, True))
    if spec.extras and found.manifest.get("extras_sha256") == sha256_file(spec.extras_constraints):
        found.extras = [e for e in found.manifest.get("extras") or [] if e in {x.name for x in spec.extras}]
    if deep:
        for module in (spec.probe, *(spec.extra(e).probe for e in found.extras)):
            probe = subprocess.run([str(env_python(folder)), "-I", "-c", f"import {module}"],
                                   capture_output=True, text=True, timeout=300)
            if probe.returncode != 0:
                last = (probe.stderr.strip().splitlines() or ["no output"])[-1]
                return _bad(found, "broken", f"import {module} fails: {last}", create_command(name, True))
    return found


def _bad(found: EnvStatus, state: str, detail: str, repair: str) -> EnvStatus:
    found.state, found.detail, found.repair = state, detail, repair
    return found


def require_ready(name: str, *, root: Path | None = None, policy_type: str | None = None) -> Path:
    """The interpreter of a ready environment that holds the extra ``policy_type`` needs, or an
    error naming the command that repairs it (or adds the extra)."""
    found = status(name, root=root or envs_root())
    if not found.ready:
        raise WorkerEnvironmentError(
            f"the {name} worker environment at {found.path} is {found.state} ({found.detail}); "
            f"repair it with `{found.repair}`")
    extra = backend(name).extra_for(policy_type) if policy_type else None
    if extra is not None and extra.name not in found.extras:
        raise WorkerEnvironmentError(
            f"{policy_type} policies need the {extra.name} extra ({', '.join(extra.requirements)}), "
            f"which the {name} worker environment at {found.path} lacks; add it with "
            f"`{create_command(name, extra=extra.name)}` (pinned, minutes; the environment stays as it is)")
    return env_python(Path(found.path))


def list_envs(root: Path) -> list[EnvStatus]:
    """Every known backend's environment, built or not."""
    from app.envs.backends import BACKENDS

    return [status(name, root=root) for name in BACKENDS]


def runner_command(python: Path) -> list[str]:
    """How to start the runner in an environment: isolated, only the runner folder importable."""
    return [str(python), "-I", str(RUNNER_DIR)]


if __name__ == "__main__":  # pragma: no cover - a convenience for CI scripts
    create(sys.argv[1], root=envs_root())
