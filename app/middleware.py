"""ASGI middleware: the queue of writing requests, and the request body size limit."""

from __future__ import annotations

import json

import anyio

from app.errors import PayloadTooLarge, error_payload

UNSAFE = frozenset({"POST", "PUT", "PATCH", "DELETE"})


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
    """Refuse request bodies over ``max_bytes`` with 413, before the app reads them.

    A declared Content-Length is checked up front; a chunked body is read (up to the limit)
    and replayed to the app.
    """

    def __init__(self, app, max_bytes: int, streamed: dict[str, int] | None = None) -> None:
        self.app = app
        self.max_bytes = max_bytes
        # Path prefixes whose endpoints stream the body and count it themselves (uploads).
        self.streamed = streamed or {}

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        declared = headers.get(b"content-length")
        path = scope.get("path", "")
        limit = next((v for k, v in self.streamed.items() if path.startswith(k)), None)
        if limit is not None:
            if declared is not None and (not declared.isdigit() or int(declared) > limit):
                await self._refuse(send, limit)
                return
            await self.app(scope, receive, send)
            return
        if declared is not None:
            if not declared.isdigit() or int(declared) > self.max_bytes:
                await self._refuse(send)
                return
            await self.app(scope, receive, send)
            return
        if b"transfer-encoding" not in headers:
            await self.app(scope, receive, send)
            return
        chunks, size, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] != "http.request":
                return
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            more = message.get("more_body", False)
            if size > self.max_bytes:
                await self._refuse(send)
                return
        body = b"".join(chunks)
        sent = False

        async def replay():
            nonlocal sent
            if sent:
                return await receive()
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}

        await self.app(scope, replay, send)

    async def _refuse(self, send, limit: int | None = None) -> None:
        if limit is None:
            exc = PayloadTooLarge(f"the request body is larger than the limit of {self.max_bytes} "
                                  "bytes (VITACEVAL_MAX_UPLOAD_BYTES); split the import into parts",
                                  details={"limit_bytes": self.max_bytes})
        else:
            exc = PayloadTooLarge(f"the upload is larger than the limit of {limit} bytes "
                                  "(VITACEVAL_MAX_CHECKPOINT_BYTES); register it by path instead",
                                  details={"limit_bytes": limit})
        body = json.dumps(error_payload(exc)).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})
