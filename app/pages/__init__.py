"""HTML pages: sign-in, sign-out and a minimal home page (the dashboard builds on these)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Form, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from app import auth
from app.deps import SessionDep
from app.models import User
from app.services import tasks as task_service
from app.services import users

pages_router = APIRouter(include_in_schema=False)


def page_user(request: Request, session) -> tuple[User | None, str | None]:
    """The user signed in by cookie and the session's CSRF token (for forms), or (None, None)."""
    data = request.app.state.signer.load(request.cookies.get(auth.SESSION_COOKIE))
    if data is None:
        return None, None
    user = users.user_by_id(session, user_id=data.user_id)
    if user is None or auth.password_fingerprint(user.password_hash) != data.fingerprint:
        return None, None
    return user, data.csrf


def render(request: Request, name: str, context: dict, status_code: int = 200) -> HTMLResponse:
    """A template rendered with the shared context."""
    return request.app.state.templates.TemplateResponse(
        request=request, name=name, context=context, status_code=status_code)


@pages_router.get("/", response_class=HTMLResponse)
def home(request: Request, session: SessionDep):
    """Who you are and where to go next."""
    user, csrf = page_user(request, session)
    if user is None and not request.app.state.settings.public_read:
        return RedirectResponse("/login?next=/", status_code=303)
    task_list, _ = task_service.list_tasks(session, limit=200)
    return render(request, "home.html", {"user": user, "csrf_token": csrf, "tasks": task_list})


@pages_router.get("/login", response_class=HTMLResponse)
def login_form(request: Request, session: SessionDep, next: str = "/"):
    """The sign-in form."""
    user, _ = page_user(request, session)
    if user is not None:
        return RedirectResponse(_safe_next(next), status_code=303)
    return _login_page(request, next=_safe_next(next))


@pages_router.post("/login", response_class=HTMLResponse)
def login(
    request: Request, session: SessionDep,
    username: Annotated[str, Form(max_length=64)] = "",
    password: Annotated[str, Form(max_length=200)] = "",
    csrf_token: Annotated[str, Form(max_length=200)] = "",
    next: Annotated[str, Form(max_length=2000)] = "/",
):
    """Check the form's CSRF token and the password; set the session cookie."""
    signer: auth.SessionSigner = request.app.state.signer
    expected = signer.load_login_csrf(request.cookies.get(auth.LOGIN_CSRF_COOKIE))
    if not auth.same_token(expected, csrf_token):
        return _login_page(request, next=_safe_next(next), status_code=403,
                           error="The form expired or was not sent by this site; try again.")
    user = users.authenticate_password(session, username=username.strip(), password=password)
    if user is None:
        return _login_page(request, next=_safe_next(next), status_code=401,
                           error="Wrong user name or password.", username=username)
    data = auth.SessionData(user.id, auth.password_fingerprint(user.password_hash),
                            auth.new_csrf_token())
    response = RedirectResponse(_safe_next(next), status_code=303)
    settings = request.app.state.settings
    response.set_cookie(auth.SESSION_COOKIE, signer.dump(data), max_age=settings.session_max_age_s,
                        httponly=True, samesite="lax", secure=settings.cookie_secure, path="/")
    response.delete_cookie(auth.LOGIN_CSRF_COOKIE, path="/")
    return response


@pages_router.post("/logout")
def logout(request: Request, session: SessionDep,
           csrf_token: Annotated[str, Form(max_length=200)] = ""):
    """End the session (the form must carry the session's CSRF token)."""
    user, csrf = page_user(request, session)
    if user is not None and not auth.same_token(csrf, csrf_token):
        return Response("CSRF token missing or wrong", status_code=403)
    response = RedirectResponse("/login", status_code=303)
    response.delete_cookie(auth.SESSION_COOKIE, path="/")
    return response


def _login_page(request: Request, *, next: str, status_code: int = 200, error: str | None = None,
                username: str = "") -> HTMLResponse:
    token = auth.new_csrf_token()
    response = render(request, "auth/login.html", {
        "csrf_token": token, "next": next, "error": error, "username": username, "user": None,
    }, status_code=status_code)
    settings = request.app.state.settings
    response.set_cookie(auth.LOGIN_CSRF_COOKIE, request.app.state.signer.dump_login_csrf(token),
                        max_age=24 * 3600, httponly=True, samesite="strict",
                        secure=settings.cookie_secure, path="/")
    return response


def _safe_next(value: str) -> str:
    """Only redirect to a path on this site."""
    if not value.startswith("/") or value.startswith("//") or "\\" in value:
        return "/"
    return value
