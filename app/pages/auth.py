"""Signing in and out with a form; the session cookie is the one the API also accepts."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Form, Request
from fastapi.responses import Response

from app import auth
from app.deps import OptionalUser, SessionDep
from app.pages._render import redirect, render
from app.pages._route import PageRoute
from app.services import users

router = APIRouter(route_class=PageRoute, tags=["pages"])


def safe_next(target: str | None) -> str:
    """Where to go after signing in: a path on this site, never another site."""
    if not target or not target.startswith("/") or target.startswith("//") or "\\" in target:
        return "/"
    return target


def _login_form(request: Request, *, next_url: str, error: str | None = None,
                username: str = "", status_code: int = 200) -> Response:
    token = auth.new_csrf_token()
    response = render(request, "auth/login.html", {
        "login_csrf": token, "next": next_url, "error": error, "username": username,
    }, status_code=status_code)
    settings = request.app.state.settings
    response.set_cookie(auth.LOGIN_CSRF_COOKIE, request.app.state.signer.dump_login_csrf(token),
                        httponly=True, samesite="lax", secure=settings.cookie_secure,
                        max_age=24 * 3600, path="/login")
    return response


@router.get("/login", include_in_schema=False)
def login_page(request: Request, user: OptionalUser, next: str | None = None):
    """The sign-in form (already signed in: straight on)."""
    if user is not None:
        return redirect(request, safe_next(next))
    return _login_form(request, next_url=safe_next(next))


@router.post("/login", include_in_schema=False)
def login(
    request: Request, session: SessionDep,
    username: Annotated[str, Form(max_length=64)] = "",
    password: Annotated[str, Form(max_length=200)] = "",
    csrf_token: Annotated[str, Form(max_length=200)] = "",
    next: Annotated[str, Form(max_length=2000)] = "/",
):
    """Check the password and start a session."""
    signer: auth.SessionSigner = request.app.state.signer
    expected = signer.load_login_csrf(request.cookies.get(auth.LOGIN_CSRF_COOKIE))
    if not auth.same_token(csrf_token, expected):
        return _login_form(request, next_url=safe_next(next), username=username, status_code=403,
                           error="This sign-in form had expired. Please sign in again.")
    user = users.authenticate_password(session, username=username.strip().lower(),
                                       password=password)
    if user is None:
        return _login_form(request, next_url=safe_next(next), username=username, status_code=401,
                           error="Wrong user name or password.")
    settings = request.app.state.settings
    cookie = signer.dump(auth.SessionData(user.id, auth.password_fingerprint(user.password_hash),
                                          auth.new_csrf_token()))
    response = redirect(request, safe_next(next))
    response.set_cookie(auth.SESSION_COOKIE, cookie, httponly=True, samesite="lax",
                        secure=settings.cookie_secure, max_age=settings.session_max_age_s,
                        path="/")
    response.delete_cookie(auth.LOGIN_CSRF_COOKIE, path="/login")
    return response


@router.post("/logout", include_in_schema=False)
def logout(request: Request, user: OptionalUser):
    """End the session (the form carries the CSRF token like every other)."""
    response = redirect(request, "/login", flash="You are signed out." if user else None,
                        kind="info")
    response.delete_cookie(auth.SESSION_COOKIE, path="/")
    return response
