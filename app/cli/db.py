"""``vitaceval db``: create, migrate and check the database; back it up, restore it, copy it to
another engine."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer

from app.cli._common import REFUSED, fail, group, open_session, safe_url, upgrade_database
from app.core.settings import Settings, get_settings


def db_upgrade() -> None:
    """Create the database if needed and apply every migration."""
    settings = get_settings()
    revision = upgrade_database(settings)
    typer.echo(f"database {safe_url(settings)} is at revision {revision}")


def db_check_counts(
    repair: Annotated[bool, typer.Option(
        "--repair", help="Rewrite the counts and tallies from the trials.")] = False,
) -> None:
    """Recount outcomes from the trials and recompute the campaign tallies from the counts;
    compare both with what is stored (exit 1 on a difference)."""
    from app.services import outcomes, tallies

    settings = get_settings()
    with open_session(settings) as session:
        diffs = outcomes.differences(session)
        for d in diffs[:50]:
            typer.echo(f"campaign {d['campaign_id']} outcome {d['outcome']}: stored {d['stored']}, "
                       f"trials {d['trials']}")
        tally_diffs = [] if diffs else tallies.differences(session)
        for d in tally_diffs[:50]:
            typer.echo(f"campaign {d['campaign_id']} tally ({d['reason']}): stored n "
                       f"{d['stored_n']}, trials {d['trials']}")
        found = len(diffs) + len(tally_diffs)
        if found and repair:
            outcomes.repair(session)
            typer.echo(f"rebuilt the outcome counts and tallies ({found} difference(s) repaired)")
            return
        typer.echo(f"{len(diffs)} difference(s) between the outcome counts and the trials, "
                   f"{len(tally_diffs)} between the campaign tallies and the counts")
    if found:
        raise typer.Exit(code=1)



def db_backup(
    file: Annotated[Path, typer.Argument(help="The archive to write (replaced if it exists).")],
    payload: Annotated[str, typer.Option(
        "--format", help="auto (SQLite: the database file; PostgreSQL: pg_dump when it is "
                         "installed, else rows), sqlite, pg_dump or rows (either engine).")
    ] = "auto",
) -> None:
    """Write a consistent backup of the database while the service keeps serving."""
    from app.services.backup import backup

    with _move_errors():
        manifest = backup(get_settings(), file, payload=payload)
    typer.echo(f"wrote {file}: {manifest.trials} trials, {sum(manifest.tables.values())} rows "
               f"in {len(manifest.tables)} tables, revision {manifest.revision}, "
               f"{manifest.payload} payload sha256:{manifest.sha256}")


def db_restore(
    file: Annotated[Path, typer.Argument(help="An archive written by `vitaceval db backup`.")],
) -> None:
    """Restore a backup into the configured database, which must be empty."""
    from app.services.backup import restore

    settings = get_settings()
    with _move_errors():
        manifest = restore(settings, file)
    typer.echo(f"restored {manifest.trials} trials ({sum(manifest.tables.values())} rows, "
               f"revision {manifest.revision}, taken {manifest.created_at}) into "
               f"{safe_url(settings)}; it is now at this version's schema")


def db_copy(
    to: Annotated[str, typer.Option("--to", help="The target database URL (empty; created "
                                                 "and migrated if needed).")],
    source: Annotated[str | None, typer.Option(
        "--from", help="The source database URL (default: the configured database).")] = None,
) -> None:
    """Copy the whole database to another one (SQLite ⇄ PostgreSQL), verified table by table."""
    from app.services.backup import copy

    src = get_settings() if source is None else Settings(database_url=source)
    dst = Settings(database_url=to, data_dir=src.data_dir)
    with _move_errors():
        report = copy(src, dst)
    typer.echo(f"copied {report.trials} trials ({sum(report.rows.values())} rows in "
               f"{len(report.rows)} tables) from {safe_url(src)} to {safe_url(dst)} in "
               f"{report.seconds:.1f} s; every table's ordered digest matches the source")


@contextlib.contextmanager
def _move_errors() -> Iterator[None]:
    """A backup, restore or copy that cannot go on: its message, exit 1."""
    from app.core.in_use import DatabaseInUse
    from app.services.db_copy import DatabaseMoveError

    try:
        yield
    except (DatabaseMoveError, DatabaseInUse) as exc:
        raise fail(exc, code=REFUSED) from None


def register(cli: typer.Typer) -> None:
    """Add the ``db`` group to the root command line."""
    db = group(cli, "db", "The database: create, migrate, check, back up, restore, copy.")
    db.command("upgrade")(db_upgrade)
    db.command("check-counts")(db_check_counts)
    db.command("backup")(db_backup)
    db.command("restore")(db_restore)
    db.command("copy")(db_copy)
