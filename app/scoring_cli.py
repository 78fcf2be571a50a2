"""``vitaceval table`` and ``vitaceval audit``: the scoring library from the command line."""

from __future__ import annotations

import typer


def register(cli: typer.Typer) -> None:
    """Add the scoring commands to the root command line."""
