"""ASGI guards in front of the routes, for what no single route can see.

- :class:`RequestId`: every answer carries ``X-Request-ID`` (the caller's, when it sent a sane one, else a
  new one), and the id is on every log line of the request (``ccong.api.http.guard.request_id``).
- :class:`RouteGuard`:
  - a method a path does not have answers 405 with the path's real ``Allow`` (and ``OPTIONS`` answers
    204 with it); without this the dashboard's mount at ``/`` answered ``Allow: GET, HEAD`` for every path;
  - NUL characters in the path or the query (PostgreSQL cannot compare text holding them) and query
    parameters the endpoint does not have answer 422 naming the parameter, as unknown body fields do;
  - a JSON body is parsed strictly once (:mod:`ccong.api.http.jsonbody`) before any route reads it, off the
    API's interpreter when it is large, so that syntax errors are 400 and unusable numbers 422 on every endpoint.
"""

from __future__ import annotations

import contextvars
import logging
import re
import time
import uuid
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qsl

from fastapi import APIRouter
from fastapi.routing import APIRoute
from starlette.responses import Response
from starlette.routing import compile_path
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ccong.api.http import offload
from ccong.api.http.asgi import replay_body
from ccong.api.http.errors import error_response
from ccong.api.http.jsonbody import JsonProblem, check_strict, loads_strict

request_id: contextvars.ContextVar[str] = contextvars.ContextVar("request_id", default="-")
access_log = logging.getLogger("ccong.api.access")
_SANE_ID = re.compile(r"^[A-Za-z0-9._:-]{1,128}$")
#: bodies above this are parsed in the upload process (ccong.api.http.offload), so one large upload does not stall
#: other requests
_THREAD_PARSE_BYTES = 64 * 1024
BODY_METHODS = ("POST", "PUT", "PATCH")


def install_log_record_ids() -> None:
    """Every log record gets ``request_id`` (``-`` outside a request), and a line logged while a request is
    handled ends with ``[request_id=...]``."""
    previous = logging.getLogRecordFactory()
    if getattr(previous, "_ccong_request_id", False):
        return

    def factory(*args: Any, **kwargs: Any) -> logging.LogRecord:
        record = previous(*args, **kwargs)
        rid = request_id.get()
        record.request_id = rid
        # inside a request every line names it, whatever the handler's format (the access line has it already)
        if rid != "-" and isinstance(record.msg, str) and record.name != access_log.name:
            record.msg = f"{record.msg} [request_id={rid}]"
        return record

    factory._ccong_request_id = True  # type: ignore[attr-defined]
    logging.setLogRecordFactory(factory)


class RequestId:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        sent = dict(scope.get("headers") or []).get(b"x-request-id", b"").decode("latin-1")
        rid = sent if _SANE_ID.match(sent) else uuid.uuid4().hex
        token = request_id.set(rid)
        started = time.perf_counter()
        status = 0

        async def send_with_id(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
                message.setdefault("headers", [])
                # Server-Timing (W3C): the time the service spent until the response started, so a client
                # tells the server's latency from its own (bench/bench_load.py prints both)
                spent = f"app;dur={(time.perf_counter() - started) * 1000:.1f}".encode()
                message["headers"] = [*message["headers"], (b"x-request-id", rid.encode()), (b"server-timing", spent)]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            access_log.info("%s %s %s %.1f ms request_id=%s", scope["method"], scope["path"], status,
                            (time.perf_counter() - started) * 1000, rid)
            request_id.reset(token)


@dataclass(frozen=True)
class RouteInfo:
    path: str
    regex: re.Pattern[str]
    methods: frozenset[str]
    query: frozenset[str]


def route_table(routers: list[tuple[str, APIRouter]]) -> list[RouteInfo]:
    """The API's routes with their methods and query parameters (``app.state.routes`` for the guard)."""
    table = []
    for prefix, router in routers:
        for route in router.routes:
            if not isinstance(route, APIRoute):
                continue
            names: set[str] = set()
            pending = [route.dependant]
            while pending:  # the route's own query parameters and its dependencies'
                dep = pending.pop()
                names |= {p.alias for p in dep.query_params}
                pending.extend(dep.dependencies)
            regex, _, _ = compile_path(prefix + route.path)
            table.append(RouteInfo(prefix + route.path, regex, frozenset(route.methods or ()), frozenset(names)))
    return table


class RouteGuard:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        refusal, receive = await self._check(scope, receive)
        if refusal is not None:
            await refusal(scope, receive, send)
            return
        await self.app(scope, receive, send)

    async def _check(self, scope: Scope, receive: Receive) -> tuple[Response | None, Receive]:
        path: str = scope["path"]
        if "\x00" in path:
            return error_response(422, "the path contains a NUL character (%00); ids are letters and digits", "path"), \
                receive
        method: str = scope["method"]
        matched: RouteInfo | None = None
        allowed: set[str] = set()
        for route in getattr(scope["app"].state, "routes", []):
            if route.regex.match(path):
                allowed |= route.methods
                if method in route.methods:
                    matched = route
        if allowed and matched is None:
            allow = ", ".join(sorted(allowed | {"OPTIONS"}))
            if method == "OPTIONS":
                return Response(status_code=204, headers={"Allow": allow}), receive
            return error_response(405, f"method not allowed here: {method} {path} takes {allow}", "method",
                                  {"Allow": allow}), receive
        try:
            query = parse_qsl(scope.get("query_string", b"").decode("utf-8"), keep_blank_values=True)
        except UnicodeDecodeError:
            return error_response(422, "the query string is not UTF-8", "query"), receive
        for name, value in query:
            if "\x00" in name or "\x00" in value:
                return error_response(422, f"query parameter '{name}' contains a NUL character (%00); remove it",
                                      name.replace("\x00", "") or "query"), receive
        if matched is not None:
            known = matched.query
            unknown = sorted({n for n, _ in query} - known)
            if unknown:
                takes = ", ".join(sorted(known)) or "no query parameters"
                return error_response(422, f"unknown query parameter '{unknown[0]}'; {method} {matched.path} takes "
                                      f"{takes}: remove it", unknown[0] or "query"), receive
        if method in BODY_METHODS and _is_json(scope):
            return await self._check_json(receive)
        return None, receive

    async def _check_json(self, receive: Receive) -> tuple[Response | None, Receive]:
        chunks: list[bytes] = []
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return Response(status_code=400), receive
            chunks.append(message.get("body", b""))
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        if body.strip():
            try:
                if len(body) > _THREAD_PARSE_BYTES:
                    # a large body's strict parse in the upload process: a 3 MB scenario's parse and number
                    # check held the API's interpreter 0.2 s, every read that arrived meanwhile waiting
                    await offload.run(check_strict, body, size=len(body))
                else:
                    loads_strict(body)
            except JsonProblem as e:
                return error_response(e.status, e.message, e.field), receive
        replay = replay_body(body, receive)

        return None, replay


def _is_json(scope: Scope) -> bool:
    ctype = dict(scope.get("headers") or []).get(b"content-type", b"").decode("latin-1").lower()
    return ctype.startswith("application/json") or ctype.endswith("+json")
