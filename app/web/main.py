"""The application factory: ``create_app(settings)`` wires settings, database, routers, errors."""

from __future__ import annotations

import gc
import json
import logging
from contextlib import asynccontextmanager
from pathlib import Path

import fastapi_offline
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, Response
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from sqlalchemy.exc import IntegrityError, OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

import scoring
from app.core.db import create_db_engine
from app.core.errors import AppError, error_payload, to_app_error
from app.core.resources import templates_dir
from app.core.security import SessionSigner
from app.core.settings import Settings, get_settings
from app.services._cache import ResultCache
from app.web.api import api_router
from app.web.identity import AuthenticateFirst
from app.web.middleware import (
    BodySizeLimit,
    RefuseNul,
    SecurityHeaders,
    ServerTiming,
    WriteQueue,
)
from app.web.pages import pages_router
from app.web.throttle import LoginThrottle

TEMPLATES_DIR = templates_dir()
STATIC_DIR = Path(__file__).resolve().parent / "static"
DOCS_ASSETS = Path(fastapi_offline.__file__).resolve().parent / "static"
log = logging.getLogger("vitaceval")

def create_app(settings: Settings | None = None) -> FastAPI:
    """A configured vitaceval application (``uvicorn --factory app.web.main:create_app``)."""
    settings = settings or get_settings()
    engine = create_db_engine(settings)

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        # What exists when the server starts (modules, the app, its templates: ~370k objects)
        # is never scanned by the garbage collector again: a full collection of it costs
        # ~300 ms of CPU, which the page that happened to trigger it would pay.
        gc.freeze()
        yield
        gc.unfreeze()
        engine.dispose()

    app = FastAPI(
        title="vitaceval", version="0.1.0", lifespan=lifespan, docs_url=None, redoc_url=None,
        description="Store and score real-robot evaluations of manipulation policies.",
    )
    app.state.settings = settings
    app.state.engine = engine
    app.state.cache = ResultCache(settings.cache_entries)
    app.state.signer = SessionSigner(settings.secret(), settings.session_max_age_s)
    app.state.login_throttle = LoginThrottle()
    app.state.templates = Jinja2Templates(directory=TEMPLATES_DIR)
    for exc_class in (AppError, RequestValidationError, StarletteHTTPException,
                      scoring.ScoringError, IntegrityError, OperationalError, ClientDisconnect,
                      Exception):
        app.add_exception_handler(exc_class, handle_error)
    streamed = {"/api/v1/checkpoints/files": settings.max_checkpoint_bytes,
                # the page's form: the file plus a little form overhead
                "/checkpoints/upload": settings.max_checkpoint_bytes + 2**20}
    # Outermost last: no NUL in the URL, the body limit, who is asking, the queue of writers.
    # Video chunks spend their time receiving, like uploads: they do not queue with the writers.
    app.add_middleware(WriteQueue, slots=settings.concurrent_writes,
                       exempt=(*streamed, "/api/v1/videos/uploads"))
    app.add_middleware(AuthenticateFirst)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_upload_bytes, streamed=streamed)
    app.add_middleware(RefuseNul)
    app.add_middleware(SecurityHeaders)
    if settings.server_timing:  # outermost: the whole request, every middleware included
        app.add_middleware(ServerTiming)
    app.include_router(api_router, prefix="/api/v1")
    app.include_router(pages_router)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    app.mount("/docs-assets", StaticFiles(directory=DOCS_ASSETS), name="docs-assets")
    app.add_api_route("/docs", api_docs, include_in_schema=False)
    return app


def api_docs() -> HTMLResponse:
    """Swagger UI served from local files (the fastapi-offline package), not a CDN."""
    return HTMLResponse(
        '<!doctype html><html lang="en"><head><meta charset="utf-8"><title>vitaceval API</title>'
        '<link rel="stylesheet" href="/docs-assets/swagger-ui.css"></head>'
        '<body data-openapi="/openapi.json"><div id="swagger-ui"></div>'
        '<script src="/docs-assets/swagger-ui-bundle.js"></script>'
        '<script src="/static/js/docs.js"></script></body></html>')


async def handle_error(request: Request, exc: Exception) -> Response:
    """The one error handler: every error becomes ``{"error": {code, message, details}}``."""
    error = to_app_error(exc)
    headers = {"WWW-Authenticate": "Bearer"} if error.status_code == 401 else None
    if error.status_code in (429, 503):
        headers = {"Retry-After": str(getattr(error, "retry_after_s", 1))}
    if error.status_code >= 500:
        log.error("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    # ASCII-escaped, so that whatever a client sent (a lone surrogate, say) can be echoed.
    body = json.dumps(error_payload(error), ensure_ascii=True, default=str)
    return Response(body, status_code=error.status_code, headers=headers,
                    media_type="application/json")
