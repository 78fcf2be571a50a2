"""The job entry point the web service runs: progress lines, result file, exit status."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
WEB_PACKAGES = {"fastapi", "starlette", "sqlmodel", "sqlalchemy", "uvicorn", "jinja2", "alembic"}


class _OpensFile:
    """Unpickling this opens (creates) a file."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):  # noqa: ANN204 - pickle protocol
        return (open, (self.path, "w"))


def _run_job(tmp_path: Path, spec: dict) -> tuple[subprocess.CompletedProcess, dict]:
    """Run ``python -m app.offline.run_job`` as the job runner would; return it and the result."""
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    result = tmp_path / "result.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-m", "app.offline.run_job", str(tmp_path / "spec.json"), str(result)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=tmp_path,
    )
    return done, json.loads(result.read_text())


def test_job_reports_progress_and_writes_the_report(
    tmp_path: Path, quick_checkpoint: Path, dataset_dir: Path
) -> None:
    spec = {
        "kind": "evaluate",
        "checkpoint": str(quick_checkpoint),
        "dataset": str(dataset_dir),
        "episodes": None,
        "allow_training_episodes": False,
    }
    done, result = _run_job(tmp_path, spec)
    assert done.returncode == 0, done.stderr
    lines = [json.loads(line) for line in done.stdout.splitlines()]
    progress = [line["progress"] for line in lines if "progress" in line]
    assert progress == sorted(progress) and progress[-1] == 1.0 and len(progress) >= 3
    assert lines[-1] == {"status": "succeeded"}
    assert {"metrics", "trivial", "latency_ms"} <= set(result)
    assert isinstance(result["metrics"]["action_l1"], float)


def test_job_with_a_payload_checkpoint_fails_cleanly(tmp_path: Path, dataset_dir: Path) -> None:
    marker = tmp_path / "payload-ran.txt"
    payload = pickle.dumps(_OpensFile(marker))  # names only io.open, not this module
    assert pickle.loads(payload) is not None and marker.exists()  # the payload is live
    marker.unlink()
    (tmp_path / "policy.ckpt").write_bytes(payload)
    spec = {
        "kind": "evaluate",
        "checkpoint": str(tmp_path / "policy.ckpt"),
        "dataset": str(dataset_dir),
    }
    done, result = _run_job(tmp_path, spec)
    assert done.returncode == 1
    assert result["error_type"] == "UnsafeCheckpointError" and "pickled code" in result["error"]
    assert not marker.exists()


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"kind": "train", "checkpoint": "a", "dataset": "b"}, "unknown job kind"),
        ({"kind": "evaluate", "dataset": "b"}, "needs 'checkpoint'"),
        ({"kind": "evaluate", "checkpoint": "/nowhere", "dataset": "/nowhere"}, "no checkpoint at"),
    ],
)
def test_job_with_a_bad_spec_fails_with_a_message(tmp_path: Path, spec: dict, message: str) -> None:
    done, result = _run_job(tmp_path, spec)
    assert done.returncode == 1 and message in result["error"]


def test_job_entry_point_imports_no_web_code(tmp_path: Path) -> None:
    code = (
        "import sys\n"
        "from app.offline import run_job, evaluate, train, checkpoints, datasets\n"
        f"run_job.main([{str(tmp_path / 'none.json')!r}, {str(tmp_path / 'r.json')!r}])\n"
        "print(sorted({m.split('.')[0] for m in sys.modules}))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=True,
    )
    loaded = set(json.loads(done.stdout.strip().splitlines()[-1].replace("'", '"')))
    assert "torch" in loaded and not loaded & WEB_PACKAGES
