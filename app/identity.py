"""Who a browser is: the one function that turns the session cookie into a signed-in user.

The API's dependencies and the pages' both call ``cookie_identity``; it decodes the signed
cookie and looks the session up on the server, so an ended session is refused everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

from fastapi import Request
from sqlmodel import Session

from app import auth
from app.models import User
from app.services import sessions


@dataclass(frozen=True)
class CookieIdentity:
    """A live browser session: its user, the session's id and CSRF token."""

    user: User
    session_id: int
    csrf: str


def cookie_identity(request: Request, session: Session) -> CookieIdentity | None:
    """The live session the request's cookie names, or None (missing, forged, ended, idle)."""
    key = request.app.state.signer.load(request.cookies.get(auth.SESSION_COOKIE))
    if key is None:
        return None
    found = sessions.session_for_key(
        session, key=key, idle_timeout_s=request.app.state.settings.session_idle_timeout_s)
    if found is None:
        return None
    user, row = found
    return CookieIdentity(user=user, session_id=row.id, csrf=row.csrf)


def cookie_is_secure(request: Request) -> bool:
    """Whether cookies get ``Secure``: the setting, or a request that arrived over HTTPS.

    Behind a proxy, uvicorn takes the scheme from ``X-Forwarded-Proto`` only when the proxy's
    address is trusted (``--forwarded-allow-ips``; ``vitaceval serve`` passes
    ``VITACEVAL_TRUSTED_PROXIES``).
    """
    return bool(request.app.state.settings.cookie_secure or request.url.scheme == "https")
