"""``python -m app.offline.run_job SPEC.json RESULT.json``: one offline job in its own process.

SPEC: ``{"kind": "evaluate", "checkpoint": PATH, "dataset": PATH, "episodes": [int] | null,
"allow_training_episodes": bool, "device": "auto"|"cpu"|"cuda[:N]"|"mps"}``, or
``{"kind": "inspect", "checkpoint": PATH}`` (load the
checkpoint, check it against its own metadata, and report format, I/O spec and provenance).
While it runs, stdout carries one JSON object per line, ``{"progress": 0.4}``. RESULT
receives the report, or ``{"error": "...", "error_type": ...}``; it is written whole
(temporary file, then rename), so a reader never sees half of it.
Exit status: 0 done, 1 refused (bad spec, checkpoint or data), 2 crashed.

No web or database imports here: the web service runs this as a subprocess.
"""

from __future__ import annotations

import json
import os
import sys
import traceback
from pathlib import Path
from typing import Any

KINDS = ("evaluate", "inspect")


class SpecError(ValueError):
    """A job spec that cannot be run."""


def read_spec(path: str | Path) -> dict[str, Any]:
    """Parse and check a job spec."""
    try:
        spec = json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        raise SpecError(f"cannot read job spec {path}: {error}") from error
    if not isinstance(spec, dict):
        raise SpecError("job spec must be a JSON object")
    if spec.get("kind") not in KINDS:
        raise SpecError(f"unknown job kind {spec.get('kind')!r}; known: {', '.join(KINDS)}")
    for key in ("checkpoint", "dataset") if spec["kind"] == "evaluate" else ("checkpoint",):
        if not isinstance(spec.get(key), str):
            raise SpecError(f"job spec needs {key!r} (a path)")
    episodes = spec.get("episodes")
    if episodes is not None and not (
        isinstance(episodes, list) and all(isinstance(e, int) for e in episodes)
    ):
        raise SpecError("'episodes' must be a list of integers or null")
    if not isinstance(spec.setdefault("device", "auto"), str):
        raise SpecError("'device' must be a device name (auto, cpu, cuda, cuda:N, mps)")
    return spec


def environment_of(spec: dict[str, Any]) -> str | None:
    """The worker environment a job runs its policy in (``lerobot``), or None (vitaceval's torch)."""
    from app.offline.lerobot_checkpoint import is_lerobot_folder

    if spec.get("kind") == "evaluate" and is_lerobot_folder(spec.get("checkpoint") or ""):
        return "lerobot"
    return None


def write_result(path: str | Path, data: dict[str, Any]) -> None:
    """Write the result file whole."""
    target = Path(path)
    temporary = target.with_name(f".{target.name}.tmp")
    temporary.write_text(json.dumps(data, allow_nan=False, default=str))
    os.replace(temporary, target)


def _progress_printer() -> Any:
    """A callback printing ``{"progress": x}`` lines, at most one per percent."""
    last = {"value": -1.0}

    def progress(fraction: float) -> None:
        value = round(min(max(fraction, 0.0), 1.0), 2)
        if value > last["value"]:
            last["value"] = value
            print(json.dumps({"progress": value}), flush=True)

    return progress


def run(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one job spec; returns its result."""
    _check_files(spec)
    from app.offline.lerobot_checkpoint import inspect_lerobot

    if spec["kind"] == "inspect":
        from app.offline.checkpoints import load_checkpoint
        from app.offline.official.jobs import inspect_official

        return (inspect_lerobot(spec["checkpoint"]) or inspect_official(spec["checkpoint"])
                or load_checkpoint(spec["checkpoint"]).metadata())
    if environment_of(spec) == "lerobot":
        from app.offline.lerobot_eval import evaluate_lerobot  # runs lerobot in its environment

        return evaluate_lerobot(Path(spec["checkpoint"]), Path(spec["dataset"]), spec.get("episodes"),
                                bool(spec.get("allow_training_episodes", False)), _progress_printer(),
                                device=spec.get("device", "auto"))
    from app.offline.evaluate import run_evaluation
    from app.offline.official.evaluate import evaluate_official

    episodes = spec.get("episodes")
    device = spec.get("device", "auto")
    official = evaluate_official(Path(spec["checkpoint"]), Path(spec["dataset"]), episodes, spec.get("stride"), 8,
                                 device)
    if official is not None:
        return official

    return run_evaluation(
        spec["checkpoint"],
        spec["dataset"],
        episodes=spec.get("episodes"),
        allow_training_episodes=bool(spec.get("allow_training_episodes", False)),
        progress=_progress_printer(),
        device=device,
    )


def _check_files(spec: dict[str, Any]) -> None:
    """Every file the job opens lies under the spec's roots and matches its recorded sha256."""
    from app.core import storage

    if "roots" not in spec:
        return  # a spec written by hand for the CLI: the caller vouches for its paths
    roots = [Path(r) for r in spec["roots"]]
    try:
        storage.verify_recorded(Path(spec["checkpoint"]), roots, spec.get("files") or {})
        if spec.get("dataset"):
            storage.check_tree(Path(spec["dataset"]), roots)
    except storage.UntrustedFile as exc:
        raise SpecError(f"refused to open the job's files: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m app.offline.run_job SPEC.json RESULT.json", file=sys.stderr)
        return 2
    spec_path, result_path = args
    from app.offline.errors import OfflineError

    try:
        result = run(read_spec(spec_path))
    except (SpecError, OfflineError) as error:
        message = " ".join(str(error).split())
        write_result(result_path, {"error": message, "error_type": type(error).__name__})
        print(json.dumps({"status": "failed", "error": str(error)}), flush=True)
        return 1
    except Exception as error:  # a crash must still leave a result behind
        traceback.print_exc()
        message = f"internal error: {type(error).__name__}: {error}"
        write_result(result_path, {"error": message, "error_type": "InternalError"})
        return 2
    write_result(result_path, result)
    print(json.dumps({"status": "succeeded"}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
