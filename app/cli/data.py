"""Data in and out: ``seed paper``, ``import trials``, ``export trials`` and ``snapshot create/list/export``."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from pydantic import ValidationError

from app.cli._common import domain_errors, fail, group, open_session, upgrade_database
from app.core.settings import get_settings


def seed_paper(
    with_trials: Annotated[bool, typer.Option(
        "--with-trials", help="Also load the reconstructed paper trials.")] = False,
) -> None:
    """Load the seed paper's benchmark (ViTacFormer) and optionally its trials."""
    from app.services import seed

    settings = get_settings()
    upgrade_database(settings)
    with open_session(settings) as session:
        bench, report = seed.seed_paper(session, with_trials=with_trials)
    typer.echo(f"benchmark '{bench.name}' is loaded")
    if report is not None:
        typer.echo(f"imported {report.trials} trials ({report.stage_scores} stage scores)")
    elif with_trials:
        typer.echo("trials: already loaded, or no paper trial file in this version")



def import_trials(
    file: Annotated[Path, typer.Argument(exists=True, dir_okay=False, readable=True,
                                         help="Tidy trial CSV.")],
    create_policies: Annotated[bool, typer.Option(
        "--create-policies", help="Create policies the file names but the benchmark lacks.")
    ] = False,
    benchmark: Annotated[str | None, typer.Option(help="Benchmark (default: from the tasks).")
                         ] = None,
    off_schedule_reason: Annotated[str, typer.Option(
        "--off-schedule-reason", help="Why the trials are recorded outside the schedule that "
                                      "drives their campaign (needed then).")] = "",
) -> None:
    """Import trials from a CSV file, all or nothing."""
    from app.services import imports

    text = file.read_text(encoding="utf-8-sig")
    with open_session(get_settings()) as session, domain_errors():
        report = imports.import_trials(session, csv_text=text, source=file.name[:200],
                                       benchmark=benchmark, create_policies=create_policies,
                                       actor=None, off_schedule_reason=off_schedule_reason)
    typer.echo(f"imported {report.trials} trials ({report.stage_scores} stage scores) into "
               f"{len(report.campaigns)} campaign(s) of '{report.benchmark}'"
               + (f"; created policies: {', '.join(report.created_policies)}"
                  if report.created_policies else ""))


def export_trials(
    output: Annotated[Path | None, typer.Option("-o", "--output", help="File (default stdout).")
                      ] = None,
    benchmark: Annotated[str | None, typer.Option(help="Benchmark name.")] = None,
    task: Annotated[str | None, typer.Option(help="Only this task.")] = None,
    policy: Annotated[str | None, typer.Option(help="Only this policy.")] = None,
) -> None:
    """Export stored trials as the tidy CSV."""
    from app.services import campaigns, exports

    with open_session(get_settings()) as session, domain_errors():
        text = exports.export_trials_csv(session, benchmark=benchmark, task=task, policy=policy,
                                         viewer=campaigns.OPERATOR)
    if output is None:
        sys.stdout.write(text)
    else:
        output.write_text(text, encoding="utf-8")
        typer.echo(f"wrote {output}", err=True)


def snapshot_create(
    name: Annotated[str, typer.Argument(help="The snapshot's name, e.g. 'RSS camera-ready'.")],
    campaign: Annotated[list[int], typer.Option("--campaign", "-c",
                                                help="A campaign to freeze (repeat).")],
    notes: Annotated[str, typer.Option(help="Notes kept with the snapshot.")] = "",
) -> None:
    """Freeze campaigns as a snapshot (their trials are then refused changes)."""
    from app.models import SnapshotCreate
    from app.services import snapshots

    try:
        data = SnapshotCreate(name=name, notes=notes, campaign_ids=campaign)
    except ValidationError as exc:
        raise fail(exc.errors()[0]["msg"]) from None
    with open_session(get_settings()) as session, domain_errors():
        snap = snapshots.create_snapshot(session, data=data, actor=None)
    typer.echo(f"snapshot {snap.id} '{snap.name}': {snap.n_trials} trials frozen, "
               f"data sha256:{snap.data_hash}")


def snapshot_list() -> None:
    """Snapshots, newest first: id, name, trials, data hash."""
    from app.services import campaigns, snapshots

    with open_session(get_settings()) as session, domain_errors():
        items, _ = snapshots.list_snapshots(session, viewer=campaigns.OPERATOR, limit=10_000)
    for s in items:
        typer.echo(f"{s.id}\t{s.name}\t{s.n_trials} trials\tsha256:{s.data_hash}")


def snapshot_export(
    snapshot_id: Annotated[int, typer.Argument(help="The snapshot's id.")],
    table: Annotated[str | None, typer.Option(help="A table (default: the trial CSV).")] = None,
    fmt: Annotated[str, typer.Option("--format", help="csv, latex, md or json.")] = "csv",
    task: Annotated[str | None, typer.Option(help="The task of a one-task table.")] = None,
    reference: Annotated[str | None, typer.Option(help="The ablation's reference.")] = None,
    output: Annotated[Path | None, typer.Option("-o", "--output", help="File (default stdout).")
                      ] = None,
) -> None:
    """A snapshot's trial CSV or one of its tables, built from the frozen data only."""
    from app.services import campaigns, snapshots

    with open_session(get_settings()) as session, domain_errors():
        if table is None:
            body = snapshots.trials_csv_of(session, snapshot_id=snapshot_id,
                                           viewer=campaigns.OPERATOR)
        else:
            body = snapshots.table(session, snapshot_id=snapshot_id, name=table, fmt=fmt,
                                   viewer=campaigns.OPERATOR, task=task,
                                   reference=reference).body
    if output is None:
        sys.stdout.buffer.write(body)
    else:
        output.write_bytes(body)
        typer.echo(f"wrote {output}", err=True)



def register(cli: typer.Typer) -> None:
    """Add the ``seed``, ``import``, ``export`` and ``snapshot`` groups to the root command line."""
    group(cli, "seed", "Ready-made data.").command("paper")(seed_paper)
    group(cli, "import", "Bring data in.").command("trials")(import_trials)
    group(cli, "export", "Take data out.").command("trials")(export_trials)
    snap = group(cli, "snapshot", "Freeze campaigns for a paper; export what was frozen.")
    snap.command("create")(snapshot_create)
    snap.command("list")(snapshot_list)
    snap.command("export")(snapshot_export)
