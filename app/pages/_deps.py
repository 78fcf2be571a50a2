"""Who is asking, for pages: the session cookie only, and the CSRF token of every form post.

Pages never take bearer tokens. A form post must carry the session's token in the hidden
``csrf_token`` field (or ``X-CSRF-Token`` for a script); without it the post is refused.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from starlette.datastructures import FormData

from app import auth
from app.deps import SessionDep
from app.errors import Forbidden, Unauthenticated
from app.identity import cookie_identity
from app.models import Role, User

_FORM_TYPES = ("application/x-www-form-urlencoded", "multipart/form-data")


def _signed_in(request: Request, session: SessionDep) -> User | None:
    """The user of the session cookie (or None), looked up in a worker thread."""
    request.state.user = None
    request.state.csrf_token = ""
    found = cookie_identity(request, session)
    if found is None:
        return None
    request.state.session_csrf = found.csrf
    return found.user


SignedIn = Annotated[User | None, Depends(_signed_in)]


async def _sent_csrf(request: Request, user: SignedIn) -> str | None:
    """The CSRF token a signed-in user's unsafe request sent; the form is read only then."""
    if user is None or request.method not in auth.UNSAFE_METHODS:
        return None
    sent = request.headers.get(auth.CSRF_HEADER)
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if sent is None and ctype in _FORM_TYPES:
        sent = (await request.form()).get(auth.CSRF_FIELD)
    return str(sent) if sent is not None else None


def page_user(request: Request, user: SignedIn,
              sent: Annotated[str | None, Depends(_sent_csrf)]) -> User | None:
    """The signed-in user (or None); refuses an unsafe request without the CSRF token."""
    if user is None:
        return None
    csrf = request.state.session_csrf
    if request.method in auth.UNSAFE_METHODS and not auth.same_token(sent, csrf):
        raise Forbidden("This form's security token is missing or out of date, so it was "
                        "not accepted. Reload the page and send it again.",
                        code="csrf_failed")
    request.state.user = user
    request.state.csrf_token = csrf
    return user


async def page_form(request: Request) -> FormData:
    """The submitted form, parsed on the event loop (no database work) for a sync handler."""
    return await request.form()


PageUser = Annotated[User | None, Depends(page_user)]
PageForm = Annotated[FormData, Depends(page_form)]


def page_reader(request: Request, user: PageUser) -> User | None:
    """Anyone signed in, or anyone at all when the site is public to read."""
    if user is None and not request.app.state.settings.public_read:
        raise Unauthenticated("sign in to see this page")
    return user


def page_role(role: Role):
    """A dependency letting through signed-in users of ``role`` or above."""

    def dependency(user: PageUser) -> User:
        if user is None:
            raise Unauthenticated("sign in to see this page")
        if Role(user.role).rank < role.rank:
            raise Forbidden(f"This page needs the {role.value} role; you are signed in as "
                            f"{user.username} ({Role(user.role).value}). Ask an admin if "
                            "you need more access.")
        return user

    return dependency


PageReader = Annotated[User | None, Depends(page_reader)]
PageGrader = Annotated[User, Depends(page_role(Role.grader))]
PageResearcher = Annotated[User, Depends(page_role(Role.researcher))]
PageAdmin = Annotated[User, Depends(page_role(Role.admin))]
