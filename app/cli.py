"""The ``vitaceval`` command line. Each area registers its commands from its own module."""

from __future__ import annotations

import typer

cli = typer.Typer(
    name="vitaceval",
    help="Evaluate robot manipulation policies: rubrics, HNS, statistics, paper tables.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _register() -> None:
    from app.offline import cli as offline_cli
    from app.scoring_cli import register as register_scoring

    register_scoring(cli)
    offline_cli.register(cli)
    __import__("app.service_cli", fromlist=["register"]).register(cli)
    __import__("app.jobs.cli", fromlist=["register"]).register(cli)


def main() -> None:
    """Entry point of the console script."""
    _register()
    cli()
