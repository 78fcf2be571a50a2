"""Domain errors. Each carries its HTTP status and a code; one handler in ``app.web.main`` renders
them as ``{"error": {"code", "message", "details"}}`` (pages show them in the page). Services
raise these, never HTTPException; :func:`to_app_error` is the one mapping of any other
exception (validation, HTTP, scoring, database) to one of them.

    AppError                    400 bad_request
    ├── Unauthenticated         401 not_authenticated
    ├── Forbidden               403 forbidden
    ├── NotFound                404 not_found
    ├── Conflict                409 conflict
    │   └── StaleVersion        409 stale_version
    ├── PayloadTooLarge         413 payload_too_large
    ├── UnsupportedMediaType    415 unsupported_media_type
    ├── InvalidData             422 invalid
    ├── PreconditionRequired    428 precondition_required
    ├── TooManyRequests         429 too_many_requests (with Retry-After)
    └── Busy                    503 busy (with Retry-After)
"""

from __future__ import annotations

from typing import Any

from fastapi.exceptions import RequestValidationError
from sqlalchemy.exc import DBAPIError, IntegrityError, OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

import scoring

_HTTP_CODES = {400: "bad_request", 401: "not_authenticated", 403: "forbidden", 404: "not_found",
               405: "method_not_allowed", 406: "not_acceptable", 413: "payload_too_large",
               415: "unsupported_media_type", 422: "invalid"}


class AppError(Exception):
    """Base of every error a user can act on."""

    status_code = 400
    code = "bad_request"

    def __init__(self, message: str, *, details: Any = None, code: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.details = details if details is not None else {}
        if code is not None:
            self.code = code


class Unauthenticated(AppError):
    status_code = 401
    code = "not_authenticated"


class Forbidden(AppError):
    status_code = 403
    code = "forbidden"


class NotFound(AppError):
    status_code = 404
    code = "not_found"


class Conflict(AppError):
    status_code = 409
    code = "conflict"


class StaleVersion(Conflict):
    code = "stale_version"


class PayloadTooLarge(AppError):
    status_code = 413
    code = "payload_too_large"


class UnsupportedMediaType(AppError):
    status_code = 415
    code = "unsupported_media_type"


class InvalidData(AppError):
    status_code = 422
    code = "invalid"


class PreconditionRequired(AppError):
    status_code = 428
    code = "precondition_required"


class TooManyRequests(AppError):
    """Too many attempts; ``retry_after_s`` says when the next one is allowed."""

    status_code = 429
    code = "too_many_requests"

    def __init__(self, message: str, *, retry_after_s: int, **kwargs: Any) -> None:
        super().__init__(message, **kwargs)
        self.retry_after_s = max(1, int(retry_after_s))


class Busy(AppError):
    """The database stayed busy with other writers; retrying soon will work."""

    status_code = 503
    code = "busy"
    retry_after_s = 1


def error_payload(exc: AppError) -> dict[str, Any]:
    """The one JSON shape of every error response."""
    return {"error": {"code": exc.code, "message": exc.message, "details": exc.details}}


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
    if isinstance(exc, ClientDisconnect):  # e.g. a body cut off at its size limit
        return AppError("the client went away before its request was read", code="disconnected")
    if isinstance(exc, IntegrityError):
        return Conflict("this conflicts with something stored at the same time; retry",
                        code="conflict")
    if _disk_full(exc):
        error = AppError("the database's disk is full (or over its quota or file size limit): "
                         "nothing of this request was stored. Free space on the database's "
                         "disk, then retry", code="storage_full")
        error.status_code = 507
        return error
    if isinstance(exc, OperationalError) and "locked" in str(exc.orig).lower():
        error = AppError("the database is busy; retry in a moment", code="busy")
        error.status_code = 503
        return error
    if isinstance(exc, DBAPIError) and exc.connection_invalidated:
        error = AppError("the connection to the database was lost during this request (the "
                         "database server stopped or restarted; the server log has the details): "
                         "check the database server, then retry", code="database_unavailable")
        error.status_code = 503
        return error
    error = AppError("internal error; the server log has the details", code="internal")
    error.status_code = 500
    return error


def _disk_full(exc: Exception) -> bool:
    """A write the disk refused: SQLite's SQLITE_FULL (no space) or SQLITE_IOERR_WRITE (what a
    file size limit or quota gives), or PostgreSQL's disk_full; raw or wrapped by SQLAlchemy."""
    orig = exc.orig if isinstance(exc, OperationalError) else exc
    name = getattr(orig, "sqlite_errorname", "")
    return name in ("SQLITE_FULL", "SQLITE_IOERR_WRITE") or getattr(orig, "sqlstate", None) == "53100"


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


