"""The service's commands: ``serve``, ``db upgrade``, ``seed paper``, ``user add``,
``token create``, ``import trials``, ``export trials`` and ``snapshot create/list/export``.
Settings come from ``VITACEVAL_*``."""

from __future__ import annotations

import contextlib
import secrets
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer
from pydantic import ValidationError
from sqlmodel import Session

from app.models import Role, UserCreate
from app.settings import Settings, get_settings


def register(cli: typer.Typer) -> None:
    """Add the service's commands to the root command line."""
    cli.command("serve")(serve)
    db = _group(cli, "db", "The database: create and migrate.")
    db.command("upgrade")(db_upgrade)
    db.command("check-counts")(db_check_counts)
    _group(cli, "seed", "Ready-made data.").command("paper")(seed_paper)
    _group(cli, "user", "Accounts.").command("add")(user_add)
    _group(cli, "token", "API tokens.").command("create")(token_create)
    _group(cli, "import", "Bring data in.").command("trials")(import_trials)
    _group(cli, "export", "Take data out.").command("trials")(export_trials)
    snap = _group(cli, "snapshot", "Freeze campaigns for a paper; export what was frozen.")
    snap.command("create")(snapshot_create)
    snap.command("list")(snapshot_list)
    snap.command("export")(snapshot_export)


def _group(cli: typer.Typer, name: str, help: str) -> typer.Typer:
    """The sub-command group ``name``, shared with any other area that registered it."""
    for info in cli.registered_groups:
        if info.name == name and info.typer_instance is not None:
            return info.typer_instance
    group = typer.Typer(help=help, no_args_is_help=True)
    cli.add_typer(group, name=name)
    return group


def serve(
    host: Annotated[str, typer.Option(help="Interface to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(min=1, max=65535, help="Port.")] = 8000,
    demo: Annotated[bool, typer.Option(
        "--demo", help="Create the database, load the paper's benchmark and trials, and create "
                       "the user admin with a fresh password.")] = False,
    worker: Annotated[bool, typer.Option(
        "--worker/--no-worker", help="Also run a job worker for offline evaluations "
                                     "(a separate process; see `vitaceval worker`).")] = True,
    workers: Annotated[int, typer.Option(
        "--workers", min=1, max=64,
        help="Web server processes on one port, each accepting its own share of the "
             "connections (Linux). Two or more use more than one core; writers in all of them "
             "queue on one write lock (SQLite) or on row locks (PostgreSQL). Settings come "
             "from the environment, as for one process.")] = 1,
) -> None:
    """Run the web service (migrating the database first)."""
    import signal

    import uvicorn

    from app.jobs.worker import spawn_worker_process
    from app.main import create_app

    settings = get_settings()
    _upgrade(settings)
    if demo:
        _demo(settings, host, port)
    options = dict(host=host, port=port, log_level="info", proxy_headers=True,
                   forwarded_allow_ips=settings.trusted_proxies,
                   timeout_keep_alive=settings.keep_alive_s)
    if workers == 1:
        server = uvicorn.Server(uvicorn.Config(create_app(settings), **options))
        run, stop = server.run, server.handle_exit
    else:
        # Each process builds its own app from the environment (the settings above came from
        # it too) and accepts on its own socket (app.serving).
        from app.serving import ServerPool

        pool = ServerPool("app.main:create_app", workers, options)
        run, stop = pool.run, pool.stop
    # From here on a stop signal asks the server to stop, even before uvicorn has installed
    # its own handlers. Python's default SIGINT handler raises KeyboardInterrupt wherever the
    # main thread is, and one raised inside a garbage-collection callback is swallowed: the
    # signal was lost and serve ran on with its worker.
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    process = spawn_worker_process(settings) if worker else None
    try:
        run()
    finally:
        if process is not None:
            process.terminate()
            process.wait(timeout=30)
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def db_upgrade() -> None:
    """Create the database if needed and apply every migration."""
    settings = get_settings()
    revision = _upgrade(settings)
    typer.echo(f"database {_safe_url(settings)} is at revision {revision}")


def db_check_counts(
    repair: Annotated[bool, typer.Option(
        "--repair", help="Rewrite the counts and tallies from the trials.")] = False,
) -> None:
    """Recount outcomes from the trials and recompute the campaign tallies from the counts;
    compare both with what is stored (exit 1 on a difference)."""
    from app.services import outcomes, tallies

    settings = get_settings()
    with _session(settings) as session:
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


def seed_paper(
    with_trials: Annotated[bool, typer.Option(
        "--with-trials", help="Also load the reconstructed paper trials.")] = False,
) -> None:
    """Load the seed paper's benchmark (ViTacFormer) and optionally its trials."""
    from app.services import seed

    settings = get_settings()
    _upgrade(settings)
    with _session(settings) as session:
        bench, report = seed.seed_paper(session, with_trials=with_trials)
    typer.echo(f"benchmark '{bench.name}' is loaded")
    if report is not None:
        typer.echo(f"imported {report.trials} trials ({report.stage_scores} stage scores)")
    elif with_trials:
        typer.echo("trials: already loaded, or no paper trial file in this version")


def user_add(
    name: Annotated[str, typer.Argument(help="User name (lowercase letters, digits, . _ -).")],
    role: Annotated[Role, typer.Option(help="admin, researcher, grader or viewer.")] = Role.viewer,
    password_stdin: Annotated[bool, typer.Option(
        "--password-stdin", help="Read the password from the first line of stdin.")] = False,
) -> None:
    """Create an account (the password is asked for, or read from stdin)."""
    from app.services import users

    if password_stdin:
        password = sys.stdin.readline().rstrip("\r\n")
    else:
        password = typer.prompt("Password", hide_input=True, confirmation_prompt=True)
    try:
        data = UserCreate(username=name, role=role, password=password)
    except ValidationError as exc:
        raise _fail("; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}"
                              for e in exc.errors())) from None
    settings = get_settings()
    with _session(settings) as session, _errors():
        user = users.create_user(session, data=data)
    typer.echo(f"created user '{user.username}' ({user.role})")


def token_create(
    user: Annotated[str, typer.Argument(help="Whose token.")],
    name: Annotated[str, typer.Option(help="A label for the token.")] = "cli",
) -> None:
    """Create an API token and print it (it is shown only this once)."""
    from app.services import users

    with _session(get_settings()) as session, _errors():
        owner = users.get_user(session, username=user)
        created = users.create_token(session, user=owner, name=name)
    typer.echo(created.token)
    typer.echo("store it now: it is not shown again. Use it as "
               "'Authorization: Bearer <token>'", err=True)


def import_trials(
    file: Annotated[Path, typer.Argument(exists=True, dir_okay=False, readable=True,
                                         help="Tidy trial CSV.")],
    create_policies: Annotated[bool, typer.Option(
        "--create-policies", help="Create policies the file names but the benchmark lacks.")
    ] = False,
    benchmark: Annotated[str | None, typer.Option(help="Benchmark (default: from the tasks).")
                         ] = None,
) -> None:
    """Import trials from a CSV file, all or nothing."""
    from app.services import imports

    text = file.read_text(encoding="utf-8-sig")
    with _session(get_settings()) as session, _errors():
        report = imports.import_trials(session, csv_text=text, source=file.name[:200],
                                       benchmark=benchmark, create_policies=create_policies,
                                       actor=None)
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
    from app.services import campaigns, imports

    with _session(get_settings()) as session, _errors():
        text = imports.export_trials_csv(session, benchmark=benchmark, task=task, policy=policy,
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
        raise _fail(exc.errors()[0]["msg"]) from None
    with _session(get_settings()) as session, _errors():
        snap = snapshots.create_snapshot(session, data=data, actor=None)
    typer.echo(f"snapshot {snap.id} '{snap.name}': {snap.n_trials} trials frozen, "
               f"data sha256:{snap.data_hash}")


def snapshot_list() -> None:
    """Snapshots, newest first: id, name, trials, data hash."""
    from app.services import campaigns, snapshots

    with _session(get_settings()) as session, _errors():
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

    with _session(get_settings()) as session, _errors():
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


# --- helpers ---------------------------------------------------------------------------------


def _upgrade(settings: Settings) -> str:
    from app.db import create_db_engine
    from app.migrate import current_revision, upgrade

    upgrade(settings)
    engine = create_db_engine(settings)
    try:
        return current_revision(engine) or "(none)"
    finally:
        engine.dispose()


def _demo(settings: Settings, host: str, port: int) -> None:
    from app.errors import NotFound
    from app.services import seed, users

    with _session(settings) as session:
        bench, report = seed.seed_paper(session, with_trials=True)
        password = secrets.token_urlsafe(12)
        try:
            users.get_user(session, username="admin")
            users.set_password(session, username="admin", password=password)
            state = "exists; its password was reset"
        except NotFound:
            users.create_user(session, username="admin", role=Role.admin, password=password)
            state = "created"
    loaded = f", {report.trials} trials imported" if report else ""
    typer.echo(f"demo: benchmark '{bench.name}' ready{loaded}; data in {settings.data_dir}")
    typer.echo(f"demo: user 'admin' {state}.")
    typer.echo(f"\n  Open http://{host}:{port}/ and sign in as  admin / {password}\n"
               "  API token:  vitaceval token create admin\n")


@contextlib.contextmanager
def _session(settings: Settings) -> Iterator[Session]:
    from app.db import create_db_engine

    engine = create_db_engine(settings)
    try:
        with Session(engine, expire_on_commit=False) as session:
            yield session
    finally:
        engine.dispose()


@contextlib.contextmanager
def _errors() -> Iterator[None]:
    """Print a domain or scoring error the way the API would word it, and exit 1."""
    import scoring
    from app.errors import AppError, to_app_error

    try:
        yield
    except (AppError, scoring.ScoringError) as exc:
        error = to_app_error(exc)
        problems = error.details.get("problems") if isinstance(error.details, dict) else None
        lines = [f"error: {error.message}"]
        for p in (problems or [])[:20]:
            if "message" in p:
                where = f"line {p['line']}, " if p.get("line") is not None else ""
                lines.append(f"  {where}{p.get('field', '')}: {p['message']}")
        typer.echo("\n".join(lines), err=True)
        raise typer.Exit(code=1) from None


def _fail(message: str) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code=2)


def _safe_url(settings: Settings) -> str:
    from sqlalchemy.engine import make_url

    return make_url(settings.database_uri).render_as_string(hide_password=True)
