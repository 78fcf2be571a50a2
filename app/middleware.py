"""ASGI middleware: the request body size limit."""

from __future__ import annotations

import json

from app.errors import PayloadTooLarge, error_payload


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
