"""Domain errors. Each carries its HTTP status and a code; one handler in ``app.main`` renders
them as ``{"error": {"code", "message", "details"}}``. Services raise these, never HTTPException.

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
