"""FastAPI dependencies as ``Annotated`` aliases: the session, settings, cache and who is asking.

One identity stack for the API and the pages: ``Authorization: Bearer <token>`` or the
session cookie (read in :func:`current_session_user` only), and one set of role guards
(``Reader``, ``CurrentUser``, ``GraderUser``, ``ResearcherUser``, ``AdminUser``). No or bad
credentials give 401 (pages redirect to sign in), a role that is too low 403. A
cookie-authenticated request that changes something must carry the session's CSRF token in
``X-CSRF-Token`` or, for a form, in the hidden ``csrf_token`` field.

Nothing here touches the database on the event loop: the lookups are sync dependencies
(FastAPI runs them in its threadpool); only the form's CSRF field is awaited, without a query.
The guards that only look at what those lookups found are ``async def``: each sync dependency
costs a hop to a worker thread and back, and under load the hops cost more than the checks.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Header, Request
from sqlmodel import Session
from starlette.datastructures import FormData

from app.core import security
from app.core.errors import AppError, Forbidden, Unauthenticated, UnsupportedMediaType
from app.core.settings import Settings
from app.models import Role, User
from app.services import stations, users
from app.services._cache import ResultCache
from app.web.identity import cookie_identity

_FORM_TYPES = ("application/x-www-form-urlencoded", "multipart/form-data")


async def get_settings(request: Request) -> Settings:
    """The settings the app was created with."""
    return request.app.state.settings


def get_session(request: Request) -> Iterator[Session]:
    """A database session for one request; closing it rolls back anything uncommitted."""
    with Session(request.app.state.engine, expire_on_commit=False) as session:
        yield session


def get_secret(request: Request) -> str:
    """The app's signing key (read once per process): it keys the blind codes."""
    state = request.app.state
    value = getattr(state, "secret", None)
    if value is None:
        value = state.secret = state.settings.secret()
    return value


async def get_cache(request: Request) -> ResultCache:
    """The app's result cache."""
    return request.app.state.cache


SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
CacheDep = Annotated[ResultCache, Depends(get_cache)]
SecretDep = Annotated[str, Depends(get_secret)]


def bearer_user(request: Request, session: Session) -> User | None:
    """The owner of the request's bearer token; None without an Authorization header."""
    token = security.bearer_token(request.headers.get("authorization"))
    if token is None:
        return None
    checked = getattr(request.state, "bearer_checked", None)
    if checked is not None and checked[0] == token:
        # AuthenticateFirst looked this token up moments ago for this request (a write).
        return session.merge(checked[1], load=False)
    user = users.user_for_token(session, token=token)
    if user is None:
        raise Unauthenticated("this API token is unknown, revoked or expired")
    return user


def current_session_user(request: Request, session: Session) -> tuple[User, str] | None:
    """The user of the session cookie and the session's CSRF token; None when the cookie is
    missing, forged, or its server-side session ended or went idle (``identity.cookie_identity``,
    the one place that reads the cookie)."""
    found = cookie_identity(request, session)
    return None if found is None else (found.user, found.csrf)


def _credentials(request: Request, session: SessionDep) -> tuple[User, str | None] | None:
    """The bearer token's user (no CSRF token) or the cookie's user with its CSRF token."""
    user = bearer_user(request, session)
    if user is not None:
        return user, None
    return current_session_user(request, session)


Credentials = Annotated[tuple[User, str | None] | None, Depends(_credentials)]


async def _sent_csrf(request: Request, found: Credentials) -> str | None:
    """The CSRF token an unsafe cookie request carries: the X-CSRF-Token header, or a form's
    hidden field (the form is parsed only then; no database work happens here)."""
    if found is None or found[1] is None or request.method not in security.UNSAFE_METHODS:
        return None
    sent = request.headers.get(security.CSRF_HEADER)
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if sent is None and ctype in _FORM_TYPES:
        field = (await request.form()).get(security.CSRF_FIELD)
        sent = field if isinstance(field, str) else None
    return sent


async def get_optional_user(request: Request, found: Credentials,
                      sent: Annotated[str | None, Depends(_sent_csrf)]) -> User | None:
    """Who is asking, for the API and the pages alike: a bearer token, or the session cookie
    (then an unsafe request must carry the session's CSRF token); None when anonymous."""
    request.state.user, request.state.csrf_token = None, ""
    if found is None:
        return None
    user, csrf = found
    if csrf is not None:
        if request.method in security.UNSAFE_METHODS and not security.same_token(sent, csrf):
            raise Forbidden("This form's security token is missing or out of date, so it was "
                            "not accepted. Reload the page and send it again (a script sends "
                            "the session's token in X-CSRF-Token).", code="csrf_failed")
        request.state.csrf_token = csrf
    request.state.user = user
    return user


OptionalUser = Annotated[User | None, Depends(get_optional_user)]


async def get_current_user(user: OptionalUser) -> User:
    """The signed-in user; 401 when there is none."""
    if user is None:
        raise Unauthenticated("sign in first (browser) or send 'Authorization: Bearer <token>'")
    return user


CurrentUser = Annotated[User, Depends(get_current_user)]


async def get_reader(user: OptionalUser, settings: SettingsDep) -> User | None:
    """Who may read: any signed-in user, or anyone when ``public_read`` is on."""
    if user is None and not settings.public_read:
        raise Unauthenticated("sign in first (browser) or send 'Authorization: Bearer <token>'")
    return user


Reader = Annotated[User | None, Depends(get_reader)]


def require_role(role: Role):
    """A guard that lets through signed-in users of ``role`` or above (403 otherwise)."""

    async def dependency(user: CurrentUser) -> User:
        if not Role(user.role).at_least(role):
            raise Forbidden(f"this needs the {role.value} role or above; you are signed in as "
                            f"{user.username} ({Role(user.role).value}). Ask an admin if you "
                            "need more access.")
        return user

    return dependency


GraderUser = Annotated[User, Depends(require_role(Role.grader))]
ResearcherUser = Annotated[User, Depends(require_role(Role.researcher))]
AdminUser = Annotated[User, Depends(require_role(Role.admin))]


@dataclass(frozen=True)
class Station:
    """A request made with a station token: the account it acts as and the station's name."""

    user: User
    name: str


def get_station(request: Request, session: SessionDep, user: CurrentUser) -> Station:
    """The station a station token speaks for; 403 for any other credentials (a browser
    session or an ordinary token never fetches a checkpoint by code)."""
    token = security.bearer_token(request.headers.get("authorization"))
    name = stations.station_of_token(session, token=token) if token else None
    if name is None:
        raise Forbidden("this needs a station token (an admin creates one: `vitaceval token "
                        "create USER --station NAME`)", code="station_token_required")
    return Station(user=user, name=name)


StationCaller = Annotated[Station, Depends(get_station)]


def get_station_name(request: Request, session: SessionDep, user: OptionalUser) -> str | None:
    """The station a request's bearer token speaks for, if it is a station token (its site
    decides which raw arena pairs it reads: ``app.services.site_sight``)."""
    token = security.bearer_token(request.headers.get("authorization"))
    return stations.station_of_token(session, token=token) if token and user is not None else None


StationName = Annotated[str | None, Depends(get_station_name)]


async def if_match_version(if_match: Annotated[str | None, Header()] = None) -> int | None:
    """The version in an ``If-Match`` header (``"3"``, ``W/"3"`` or ``3``), if any."""
    if if_match is None:
        return None
    value = if_match.strip().removeprefix("W/").strip('"')
    if not value.isdigit() or len(value) > 9:
        raise AppError('If-Match must be the version you edited, e.g. If-Match: "3"',
                       code="bad_if_match")
    return int(value)


IfMatch = Annotated[int | None, Depends(if_match_version)]


async def require_json(request: Request) -> None:
    """Bodies of JSON endpoints must say ``Content-Type: application/json``."""
    if request.method not in security.UNSAFE_METHODS:
        return
    has_body = request.headers.get("content-length", "0") != "0" or (
        "transfer-encoding" in request.headers)
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if has_body and ctype != "application/json":
        raise UnsupportedMediaType(
            f"send JSON with 'Content-Type: application/json' (got '{ctype or 'none'}')")


async def _form(request: Request) -> FormData:
    """The submitted form, parsed on the event loop (no database work) for a sync page handler."""
    return await request.form()


PageForm = Annotated[FormData, Depends(_form)]
