"""The application factory: ``create_app(settings)`` wires settings, database, routers, errors."""

from __future__ import annotations

import json
import logging
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from sqlalchemy.exc import IntegrityError, OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

import scoring
from app.api import api_router
from app.auth import SessionSigner
from app.db import create_db_engine
from app.errors import (
    AppError,
    Conflict,
    InvalidData,
    NotFound,
    error_payload,
)
from app.middleware import BodySizeLimit
from app.pages import pages_router
from app.resources import templates_dir
from app.services._cache import ResultCache
from app.settings import Settings, get_settings

TEMPLATES_DIR = templates_dir()
STATIC_DIR = Path(__file__).resolve().parent / "static"
log = logging.getLogger("vitaceval")

_HTTP_CODES = {400: "bad_request", 401: "not_authenticated", 403: "forbidden", 404: "not_found",
               405: "method_not_allowed", 406: "not_acceptable", 413: "payload_too_large",
               415: "unsupported_media_type", 422: "invalid"}


def create_app(settings: Settings | None = None) -> FastAPI:
    """A configured vitaceval application (``uvicorn --factory app.main:create_app``)."""
    settings = settings or get_settings()
    engine = create_db_engine(settings)

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        yield
        engine.dispose()

    app = FastAPI(
        title="vitaceval", version="0.1.0", lifespan=lifespan,
        description="Store and score real-robot evaluations of manipulation policies.",
    )
    app.state.settings = settings
    app.state.engine = engine
    app.state.cache = ResultCache(settings.cache_entries)
    app.state.signer = SessionSigner(settings.secret(), settings.session_max_age_s)
    app.state.templates = Jinja2Templates(directory=TEMPLATES_DIR)
    for exc_class in (AppError, RequestValidationError, StarletteHTTPException,
                      scoring.ScoringError, IntegrityError, OperationalError, Exception):
        app.add_exception_handler(exc_class, handle_error)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_upload_bytes,
                       streamed={"/api/v1/checkpoints/files": settings.max_checkpoint_bytes,
                                 # the page's form: the file plus a little form overhead
                                 "/checkpoints/upload": settings.max_checkpoint_bytes + 2**20})
    app.include_router(api_router, prefix="/api/v1")
    app.include_router(pages_router)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    return app


async def handle_error(request: Request, exc: Exception) -> Response:
    """The one error handler: every error becomes ``{"error": {code, message, details}}``."""
    error = to_app_error(exc)
    headers = {"WWW-Authenticate": "Bearer"} if error.status_code == 401 else None
    if error.status_code == 503:
        headers = {"Retry-After": "1"}
    if error.status_code >= 500:
        log.error("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    # ASCII-escaped, so that whatever a client sent (a lone surrogate, say) can be echoed.
    body = json.dumps(error_payload(error), ensure_ascii=True, default=str)
    return Response(body, status_code=error.status_code, headers=headers,
                    media_type="application/json")


def to_app_error(exc: Exception) -> AppError:
    """Map any exception to the domain error (with status and code) that describes it."""
    if isinstance(exc, AppError):
        return exc
    if isinstance(exc, RequestValidationError):
        return _validation_error(exc)
    if isinstance(exc, StarletteHTTPException):
        error = AppError(str(exc.detail), code=_HTTP_CODES.get(exc.status_code, "http_error"))
        error.status_code = exc.status_code
        return error
    if isinstance(exc, scoring.TrialDataError):
        shown = "; ".join(str(p) for p in exc.problems[:3])
        more = f" (and {exc.total - 3} more)" if exc.total > 3 else ""
        return InvalidData(f"{exc.total} problem(s) in {exc.source}: {shown}{more}",
                           code="invalid_trials", details={
            "problems": [{"line": p.line, "field": p.field, "message": p.message}
                         for p in exc.problems],
            "total": exc.total, "source": exc.source})
    if isinstance(exc, scoring.UnknownNameError):
        return NotFound(str(exc), code="unknown_name",
                        details={"kind": exc.kind, "name": exc.name, "known": exc.known})
    if isinstance(exc, scoring.BenchmarkError):
        return InvalidData(str(exc), code="invalid_rubric", details={"key": exc.key})
    if isinstance(exc, scoring.ScoringError):
        return InvalidData(str(exc), code="cannot_compute")
    if isinstance(exc, IntegrityError):
        return Conflict("this conflicts with something stored at the same time; retry",
                        code="conflict")
    if isinstance(exc, OperationalError) and "locked" in str(exc.orig).lower():
        error = AppError("the database is busy; retry in a moment", code="busy")
        error.status_code = 503
        return error
    error = AppError("internal error; the server log has the details", code="internal")
    error.status_code = 500
    return error


def _validation_error(exc: RequestValidationError) -> AppError:
    problems = []
    for e in exc.errors():
        loc = [str(x) for x in e.get("loc", ())]
        problems.append({"loc": loc, "message": e.get("msg", ""), "type": e.get("type", "")})
    first = problems[0] if problems else {"loc": [], "message": "invalid request"}
    where = ".".join(first["loc"]) or "request"
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    return InvalidData(f"{where}: {first['message']}{more}", code="invalid_request",
                       details={"problems": problems})


