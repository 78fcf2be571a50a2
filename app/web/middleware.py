"""ASGI middleware: the queue of writing requests, the request body size limit, and URLs
with NUL characters refused."""

from __future__ import annotations

import json
import time
from urllib.parse import unquote_to_bytes

import anyio

from app.core.errors import InvalidData, PayloadTooLarge, error_payload

UNSAFE = frozenset({"POST", "PUT", "PATCH", "DELETE"})


# Plotly and Swagger UI set inline styles; scripts only ever come from this site.
CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
       "img-src 'self' data:; font-src 'self' data:; object-src 'none'; base-uri 'self'; "
       "form-action 'self'; frame-ancestors 'none'")
SECURITY_HEADERS = [(b"content-security-policy", CSP.encode()), (b"x-frame-options", b"DENY"),
                    (b"x-content-type-options", b"nosniff"),
                    (b"referrer-policy", b"same-origin"),
                    (b"cross-origin-opener-policy", b"same-origin")]


class SecurityHeaders:
    """Every response says: no framing, no MIME sniffing, scripts from this site only."""

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def with_headers(message: dict) -> None:
            if message["type"] == "http.response.start":
                present = {k.lower() for k, _ in message.get("headers", [])}
                extra = [(k, v) for k, v in SECURITY_HEADERS if k not in present]
                message = {**message, "headers": [*message.get("headers", []), *extra]}
            await send(message)

        await self.app(scope, receive, with_headers)


class ServerTiming:
    """``Server-Timing: app;dur=<wall ms>, cpu;dur=<CPU ms>`` on every answer (when enabled).

    Wall time runs from the request's arrival to its answer's headers (a page's body is
    rendered by then). CPU time is the process's (every thread's, ``time.process_time``) over
    the same span: the server's work alone when requests do not overlap, and unlike wall time
    it does not grow when other processes compete for the cores. When requests overlap, each
    one's CPU figure includes the others' work.
    """

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        wall0, cpu0 = time.perf_counter(), time.process_time()

        async def timed(message: dict) -> None:
            if message["type"] == "http.response.start":
                wall = (time.perf_counter() - wall0) * 1000
                cpu = (time.process_time() - cpu0) * 1000
                value = f"app;dur={wall:.1f};desc=\"wall\", cpu;dur={cpu:.1f};desc=\"process CPU\""
                message = {**message, "headers": [*message.get("headers", []),
                                                  (b"server-timing", value.encode())]}
            await send(message)

        await self.app(scope, receive, timed)


def server_timing(response_headers) -> dict[str, float]:
    """The durations of a ``Server-Timing`` header by name, in ms: ``{"app": 12.3, "cpu": 9.8}``."""
    found = {}
    for metric in (response_headers.get("server-timing") or "").split(","):
        name, *params = (p.strip() for p in metric.split(";"))
        for param in params:
            if param.startswith("dur="):
                found[name] = float(param[4:])
    return found


class RefuseNul:
    """A URL holding a NUL character (``%00``) is answered 422 before routing, whatever the
    parameter: no slug, name or filter holds one, and PostgreSQL cannot even compare text
    with one (a query looking such a name up failed: a 500)."""

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] == "http" and ("\x00" in scope.get("path", "") or (
                b"%00" in scope.get("query_string", b"")
                and b"\x00" in unquote_to_bytes(scope["query_string"]))):
            error = InvalidData("URLs must not contain control characters such as NUL (%00); "
                                "remove it", code="invalid_url")
            await send_json(send, 422, error_payload(error))
            return
        await self.app(scope, receive, send)


class WriteQueue:
    """At most ``slots`` writing requests run at once; the others wait here, on the event loop.

    A writer waiting for the database (SQLite's one write lock, a PostgreSQL row lock) would
    otherwise hold a worker thread while it waits, and sixteen stations writing at once would
    leave no thread for readers and ``/api/v1/health``. Streamed uploads (``exempt``) do not
    queue: they spend minutes receiving the file and write to the database only at the end.
    """

    def __init__(self, app, slots: int, exempt: tuple[str, ...] = ()) -> None:
        self.app = app
        self.slots = anyio.Semaphore(slots)
        self.exempt = exempt

    async def __call__(self, scope, receive, send) -> None:
        if (scope["type"] != "http" or scope.get("method") not in UNSAFE
                or scope.get("path", "").startswith(self.exempt)):
            await self.app(scope, receive, send)
            return
        async with self.slots:
            await self.app(scope, receive, send)


class BodySizeLimit:
    """Refuse request bodies over their limit with 413, however they are sent.

    A declared Content-Length over the limit is refused before anything is read; a chunked body
    (or one longer than it declared) is counted as the app reads it, and at the limit the
    refusal is sent, the app is told the client went away and whatever it answers is dropped.
    ``streamed`` gives upload paths their own (larger) limit.
    """

    def __init__(self, app, max_bytes: int, streamed: dict[str, int] | None = None) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.streamed = streamed or {}

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")
        limit = next((v for k, v in self.streamed.items() if path.startswith(k)), self.max_bytes)
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > limit):
            await self._refuse(send, limit, upload=limit != self.max_bytes)
            return
        state = {"received": 0, "over": False, "started": False}

        async def counted() -> dict:
            if state["over"]:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                state["received"] += len(message.get("body", b""))
                if state["received"] > limit:
                    state["over"] = True
                    if not state["started"]:
                        await self._refuse(send, limit, upload=limit != self.max_bytes)
                    return {"type": "http.disconnect"}
            return message

        async def guarded(message: dict) -> None:
            if state["over"]:
                return  # the refusal has been sent; the app's own answer is dropped
            state["started"] = True
            await send(message)

        await self.app(scope, counted, guarded)

    async def _refuse(self, send, limit: int, *, upload: bool) -> None:
        if upload:
            exc = PayloadTooLarge(f"the upload is larger than the limit of {limit} bytes "
                                  "(VITACEVAL_MAX_CHECKPOINT_BYTES); register it by path instead",
                                  details={"limit_bytes": limit})
        else:
            exc = PayloadTooLarge(f"the request body is larger than the limit of {limit} "
                                  "bytes (VITACEVAL_MAX_UPLOAD_BYTES); split the import into parts",
                                  details={"limit_bytes": limit})
        await send_json(send, 413, error_payload(exc))


async def send_json(send, status: int, payload: dict, headers: list | None = None) -> None:
    """Answer with a small JSON body and close the connection (the body may be unread)."""
    body = json.dumps(payload).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close"), *(headers or [])]})
    await send({"type": "http.response.body", "body": body})
