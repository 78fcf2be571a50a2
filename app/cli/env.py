"""``vitaceval env``: worker environments for evaluation backends that live beside vitaceval.

``env create lerobot`` builds ``ENVS/lerobot`` (a venv with lerobot and its torch, pinned by the
constraints file shipped in ``app/envs/constraints/``); ``env list`` and ``env check`` say
whether each is ready and, when not, which command repairs it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from app.cli._common import REFUSED, fail, write_json

app = typer.Typer(help="Worker environments for evaluation backends (lerobot).", no_args_is_help=True)
Root = Annotated[Path | None, typer.Option("--root", help="Where environments live (default: "
                                           "VITACEVAL_ENVS_DIR, else DATA_DIR/envs).")]


def _root(root: Path | None) -> Path:
    from app.envs.manage import envs_root

    return root.resolve() if root else envs_root()


@app.command("create")
def create(
    name: Annotated[str, typer.Argument(help="The backend: lerobot.")],
    python: Annotated[Path | None, typer.Option(help="The Python to build it with (default: found).")] = None,
    force: Annotated[bool, typer.Option("--force", help="Rebuild even if it is ready.")] = False,
    extra: Annotated[list[str] | None, typer.Option(
        "--extra", help="Add an opt-in extra (lerobot: pi for π0/π0.5/π0-FAST, smolvla), pinned; "
                        "into a ready environment without rebuilding it. Repeatable.")] = None,
    root: Root = None,
) -> None:
    """Build a backend's environment (pinned; minutes, several GB for lerobot's torch)."""
    from app.envs.manage import create as build
    from app.offline.errors import WorkerEnvironmentError

    try:
        found = build(name, root=_root(root), python=python, force=force, extras=tuple(extra or ()),
                      log=typer.echo)
    except (WorkerEnvironmentError, ValueError) as error:
        raise fail(error, code=REFUSED) from None
    extras = f", extras: {', '.join(found.extras)}" if found.extras else ""
    typer.echo(f"{found.name}: {found.state} ({found.manifest.get('build_seconds', 0):.0f} s to build, "
               f"{found.manifest.get('size_bytes', 0) / 1e9:.1f} GB{extras})")


@app.command("list")
def list_(root: Root = None,
          as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False) -> None:
    """Every backend's environment: ready, missing, incomplete, stale or broken."""
    from app.envs.manage import list_envs

    found = list_envs(_root(root))
    if as_json:
        write_json("-", [f.to_dict() for f in found])
        return
    for env in found:
        packages = ", ".join(f"{k} {v}" for k, v in (env.manifest.get("packages") or {}).items() if v)
        line = f"{env.name}\t{env.state}\t{env.path}"
        extras = f"\textras: {', '.join(env.extras)}" if env.extras else ""
        line += f"\t{packages}{extras}" if env.ready else f"\t{env.detail}; repair: {env.repair}"
        typer.echo(line)


@app.command("check")
def check(name: Annotated[str, typer.Argument(help="The backend: lerobot.")], root: Root = None) -> None:
    """Check one environment deeply (its backend imports); exit 1 with the repair command if not ready."""
    from app.envs.client import RunnerClient
    from app.envs.manage import env_python, status
    from app.offline.errors import OfflineError

    try:
        found = status(name, root=_root(root), deep=True)
    except ValueError as error:
        raise fail(error, code=REFUSED) from None
    if not found.ready:
        raise fail(f"{name} at {found.path} is {found.state} ({found.detail}); repair it with "
                   f"`{found.repair}`", code=REFUSED)
    try:
        with RunnerClient(env_python(Path(found.path))) as runner:
            hello = runner.request("hello")
    except OfflineError as error:
        raise fail(f"{name}: the runner does not answer: {error}; repair it with "
                   f"`vitaceval env create {name} --force`", code=REFUSED) from None
    packages = ", ".join(f"{k} {v}" for k, v in hello["packages"].items() if v)
    extras = f", extras: {', '.join(found.extras)}" if found.extras else ""
    typer.echo(f"{name}: ready at {found.path} (Python {hello['python']}, {packages}, "
               f"protocol {hello['protocol']}{extras})")


def register(root: typer.Typer) -> None:
    """Add the ``env`` group."""
    root.add_typer(app, name="env")
