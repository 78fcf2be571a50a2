"""What page routers share: the app's signing secret and result cache."""

from __future__ import annotations

from fastapi import Request

from app.errors import NotFound
from app.models._types import MAX_ID
from app.services._cache import ResultCache


def secret(request: Request) -> str:
    """The app's signing key (read once per process)."""
    state = request.app.state
    value = getattr(state, "pages_secret", None)
    if value is None:
        value = state.settings.secret()
        state.pages_secret = value
    return value


def cache(request: Request) -> ResultCache | None:
    """The app's result cache."""
    return getattr(request.app.state, "cache", None)


def checked_id(value: int) -> int:
    """An id from a URL, or 404 when it cannot be one."""
    if not 1 <= value <= MAX_ID:
        raise NotFound(f"no such id {value}")
    return value
