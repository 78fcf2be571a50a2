"""Commands of the offline-evaluation area: ``train``, ``evaluate``, ``dataset``, ``worker``.

Imports of torch happen inside the command functions, so ``vitaceval --help`` stays light.
"""

from __future__ import annotations

import typer


def register(cli: typer.Typer) -> None:
    """Add this area's commands to the root command line."""
