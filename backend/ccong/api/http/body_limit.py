"""The ASGI middleware that answers 413 for a request body above CCONG_MAX_UPLOAD_BYTES before the app reads it."""

from __future__ import annotations

from starlette.types import ASGIApp, Receive, Scope, Send

from ccong.api.http.asgi import replay_body
from ccong.api.http.errors import error_response
from ccong.api.http.uploads import too_large
from ccong.settings import Settings


class BodyLimit:
    """ASGI middleware: a request body above ``max_bytes`` answers 413 before the app reads it, whether
    it declares its length (Content-Length) or streams it (chunked)."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app, self.settings = app, settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS", "DELETE"):
            await self.app(scope, receive, send)
            return
        limit = self.settings.max_upload_bytes
        headers = dict(scope.get("headers") or [])
        length = headers.get(b"content-length")
        if length is not None and length.isdigit() and int(length) > limit:
            await self._refuse(scope, receive, send, int(length))
            return
        # read the body (at most limit + 1 bytes) and replay it to the app
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > limit:
                await self._refuse(scope, receive, send, None)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        replay = replay_body(body, receive)

        await self.app(scope, replay, send)

    async def _refuse(self, scope: Scope, receive: Receive, send: Send, size: int | None) -> None:
        err = too_large(self.settings.max_upload_bytes, size)
        await error_response(413, err.message, err.field, {"Connection": "close"})(scope, receive, send)
