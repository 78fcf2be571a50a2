"""``vitaceval serve``: the web service (and its job worker), optionally on demo data."""

from __future__ import annotations

import secrets
from typing import Annotated

import typer

from app.cli._common import REFUSED, fail, open_session, upgrade_database
from app.core.settings import Settings, get_settings, proxy_warnings
from app.models import Role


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
    from app.core.in_use import DatabaseInUse, serving

    settings = get_settings()
    # The server's claim on its database for as long as it runs (app.core.in_use): a restore or
    # copy into it is refused meanwhile, and a server does not start during one.
    claim = serving(settings.database_uri)
    try:
        claim.__enter__()
    except DatabaseInUse as exc:
        raise fail(exc, code=REFUSED) from None
    try:
        _serve(settings, host, port, demo, worker, workers)
    finally:
        claim.__exit__(None, None, None)


def _serve(settings: Settings, host: str, port: int, demo: bool, worker: bool,
           workers: int) -> None:
    import signal

    import uvicorn

    from app.jobs.worker import spawn_worker_process
    from app.web.main import create_app

    upgrade_database(settings)
    if demo:
        _demo(settings, host, port)
    for line in proxy_warnings(settings.trusted_proxies):
        typer.echo(f"warning: {line}", err=True)
    # No trusted proxy (the default): forwarded headers are not read at all.
    options = dict(host=host, port=port, log_level="info",
                   proxy_headers=bool(settings.trusted_proxies),
                   forwarded_allow_ips=settings.trusted_proxies or None,
                   timeout_keep_alive=settings.keep_alive_s)
    if workers == 1:
        server = uvicorn.Server(uvicorn.Config(create_app(settings), **options))
        run, stop = server.run, server.handle_exit
    else:
        # Each process builds its own app from the environment (the settings above came from
        # it too) and accepts on its own socket (app.web.serving).
        from app.web.serving import ServerPool

        pool = ServerPool("app.web.main:create_app", workers, options)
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



def _demo(settings: Settings, host: str, port: int) -> None:
    from app.core.errors import NotFound
    from app.services import seed, users
    from app.services.arena_demo import seed_demo_arena

    with open_session(settings) as session:
        bench, report = seed.seed_paper(session, with_trials=True)
        password = secrets.token_urlsafe(12)
        try:
            users.get_user(session, username="admin")
            users.set_password(session, username="admin", password=password)
            state = "exists; its password was reset"
        except NotFound:
            users.create_user(session, username="admin", role=Role.admin, password=password)
            state = "created"
        arena = seed_demo_arena(session, actor=users.get_user(session, username="admin"))
    loaded = f", {report.trials} trials imported" if report else ""
    typer.echo(f"demo: benchmark '{bench.name}' ready{loaded}; data in {settings.data_dir}")
    typer.echo(f"demo: user 'admin' {state}.")
    typer.echo(f"demo: arena of simulated A/B pairs at /arenas/{arena.id} (labelled as demo data).")
    typer.echo(f"\n  Open http://{host}:{port}/ and sign in as  admin / {password}\n"
               "  API token:  vitaceval token create admin\n")



def register(cli: typer.Typer) -> None:
    """Add ``serve`` to the root command line."""
    cli.command("serve")(serve)
