"""``vitaceval user add`` and ``vitaceval token create``: accounts and API tokens."""

from __future__ import annotations

import sys
from typing import Annotated

import typer
from pydantic import ValidationError

from app.cli._common import domain_errors, fail, group, open_session
from app.core.settings import get_settings
from app.models import MemberCreate, Role, ShareCreate, UserCreate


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
        raise fail("; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}"
                              for e in exc.errors())) from None
    settings = get_settings()
    with open_session(settings) as session, domain_errors():
        user = users.create_user(session, data=data)
    typer.echo(f"created user '{user.username}' ({user.role})")


def token_create(
    user: Annotated[str, typer.Argument(help="Whose token.")],
    name: Annotated[str, typer.Option(help="A label for the token.")] = "cli",
    station: Annotated[str | None, typer.Option(
        help="A station token for this robot station (it fetches its slots' checkpoints).")] = None,
) -> None:
    """Create an API token and print it (it is shown only this once)."""
    from app.services import users

    with open_session(get_settings()) as session, domain_errors():
        owner = users.get_user(session, username=user)
        created = users.create_token(session, user=owner, name=name, station=station)
    typer.echo(created.token)
    typer.echo("store it now: it is not shown again. Use it as "
               "'Authorization: Bearer <token>'", err=True)


def site_add(
    site: Annotated[str, typer.Argument(help="The site (lowercase letters, digits, . _ -).")],
    user: Annotated[str | None, typer.Option(help="A user who joins the site.")] = None,
    station: Annotated[str | None, typer.Option(help="A robot station (its station tokens) that joins it.")] = None,
) -> None:
    """Put a user or a station in a site (it leaves the site it was in); its pairs then carry the site."""
    from app.services import sites

    try:
        data = MemberCreate(site=site, username=user, station=station)
    except ValidationError as exc:
        raise fail("; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())) from None
    with open_session(get_settings()) as session, domain_errors():
        sites.add_member(session, data=data, actor=None)
    typer.echo(f"{'user ' + user if user else 'station ' + str(station)} is now in site '{site}'")


def site_share(
    site: Annotated[str, typer.Argument(help="Whose raw arena pairs are shared.")],
    with_site: Annotated[str, typer.Option("--with", help="The site that may read them.")],
    arena: Annotated[int | None, typer.Option(help="One arena (every arena when left out).")] = None,
    reason: Annotated[str, typer.Option(help="Why; kept in the history.")] = "",
) -> None:
    """Show one site's raw arena pairs to another site."""
    from app.services import sites

    try:
        data = ShareCreate(site=site, with_site=with_site, arena_id=arena, reason=reason)
    except ValidationError as exc:
        raise fail("; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())) from None
    with open_session(get_settings()) as session, domain_errors():
        row = sites.share(session, data=data, actor=None)
    typer.echo(f"share {row.id}: site '{site}' pairs readable by '{with_site}' "
               f"{'in arena ' + str(arena) if arena else 'in every arena'}")


def site_list() -> None:
    """Every site: its users, stations, pairs and shares (JSON)."""
    from app.cli._common import write_json
    from app.services import sites

    with open_session(get_settings()) as session, domain_errors():
        write_json("-", sites.sites(session))


def register(cli: typer.Typer) -> None:
    """Add the ``user``, ``token`` and ``site`` groups to the root command line."""
    group(cli, "user", "Accounts.").command("add")(user_add)
    group(cli, "token", "API tokens.").command("create")(token_create)
    sites_cli = group(cli, "site", "Sites: who belongs to which lab, and whose raw arena pairs are shared.")
    sites_cli.command("add")(site_add)
    sites_cli.command("share")(site_share)
    sites_cli.command("list")(site_list)
