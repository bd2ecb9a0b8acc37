"""``Idempotency-Key`` on POSTs: a retried submission returns the first answer instead of a duplicate.

A POST under /api/v1 with the header claims the key for the caller's agency (a row in
``idempotency_keys``, unique per agency and key) before the route runs:

- the key is new: the request runs; a 2xx answer is stored with the key and the request's fingerprint
  (method, path, query parameters, and the body as parsed: a JSON body's keys in any order and its
  whitespace, a multipart body's boundary, are not part of it); any other answer releases the key, so that
  a retry runs again;
- the key was used with the same request: the stored answer is replayed (same status, body and
  ``Location``, with ``Idempotent-Replayed: true``), nothing is created twice;
- the key was used with another request: 422 naming ``Idempotency-Key``;
- the first request with the key is still running: 409 with ``Retry-After: 1``.

Keys are kept for ``KEEP_S`` (24 h); an older key is claimed afresh.
"""

from __future__ import annotations

import hashlib
import json
import re
from typing import Any
from urllib.parse import parse_qsl, urlencode

from starlette.concurrency import run_in_threadpool
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ccong.api.http.asgi import replay_body
from ccong.api.http.errors import error_response
from ccong.db.models import IdempotencyRecord
from ccong.db.repo import Agencies, Repo

HEADER = "Idempotency-Key"
KEEP_S = 24 * 3600
_SANE = re.compile(r"^[\x21-\x7e]{1,200}$")
DESCRIPTION = ("a key of your choice (1-200 visible ASCII characters, e.g. a UUID) that makes this POST safe to "
               "retry: a retry with the same key and body returns the first answer (Idempotent-Replayed: true) "
               "instead of creating a duplicate; the same key with another body answers 422; kept 24 h")


class Idempotency:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        headers = dict(scope.get("headers") or []) if scope["type"] == "http" else {}
        raw_key = headers.get(b"idempotency-key")
        if scope["type"] != "http" or scope["method"] != "POST" or raw_key is None \
                or not scope["path"].startswith("/api/"):
            await self.app(scope, receive, send)
            return
        key = raw_key.decode("latin-1")
        if not _SANE.match(key):
            await error_response(422, f"{HEADER} must be 1-200 visible ASCII characters (e.g. a UUID)",
                                 HEADER)(scope, receive, send)
            return
        body, receive = await _read_body(receive)
        state = scope["app"].state
        agency_id = await run_in_threadpool(_agency, state, headers.get(b"authorization"))
        if agency_id is None:  # no valid key: the route answers 401
            await self.app(scope, receive, send)
            return
        ctype = headers.get(b"content-type", b"").decode("latin-1")
        if len(body) > CANONICAL_IN_THREAD_BYTES:
            fingerprint = await run_in_threadpool(request_fingerprint, scope, ctype, body)
        else:
            fingerprint = request_fingerprint(scope, ctype, body)
        found = await run_in_threadpool(_claim, state, agency_id, key, fingerprint)
        if found is not None:
            await _answer_existing(found, fingerprint)(scope, receive, send)
            return
        captured: dict[str, Any] = {"status": 0, "location": None, "body": []}

        async def capture(message: Message) -> None:
            if message["type"] == "http.response.start":
                captured["status"] = message["status"]
                for name, value in message.get("headers", []):
                    if name.lower() == b"location":
                        captured["location"] = value.decode("latin-1")
            elif message["type"] == "http.response.body":
                captured["body"].append(message.get("body", b""))
            await send(message)

        try:
            await self.app(scope, receive, capture)
        finally:
            status = captured["status"]
            if 200 <= status < 300:
                await run_in_threadpool(_store, state, agency_id, key, status, captured["location"],
                                        b"".join(captured["body"]))
            else:
                await run_in_threadpool(_release, state, agency_id, key)


#: bodies above this are made canonical in a worker thread (a JSON parse), off the event loop
CANONICAL_IN_THREAD_BYTES = 64 * 1024
_BOUNDARY = re.compile(r'boundary="?([^";]+)"?', re.IGNORECASE)


def canonical_body(content_type: str, body: bytes) -> bytes:
    """The body as its meaning, not its bytes: JSON parsed and written again with sorted keys and no spaces
    (the same object with its keys in another order, or other whitespace, is the same request); a multipart
    body with its boundary replaced by a fixed one (a client draws a new boundary for each send, so a
    retried upload's bytes differ). Anything else, or JSON that does not parse, is its bytes."""
    ctype = content_type.lower()
    if ctype.startswith("application/json") or ctype.split(";")[0].endswith("+json"):
        try:
            parsed = json.loads(body)
        except (ValueError, RecursionError):
            return body
        try:
            return json.dumps(parsed, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                              allow_nan=True).encode("utf-8", "surrogatepass")
        except (ValueError, RecursionError):
            return body
    found = _BOUNDARY.search(content_type)
    if ctype.startswith("multipart/") and found is not None:
        return body.replace(b"--" + found.group(1).encode("latin-1"), b"--ccong-boundary")
    return body


def request_fingerprint(scope: Scope, content_type: str, body: bytes) -> str:
    """What makes two requests the same one: the method, the path, the query parameters (in any order) and
    the canonical body (:func:`canonical_body`)."""
    query = parse_qsl(scope.get("query_string", b"").decode("latin-1"), keep_blank_values=True)
    parts = [scope["method"].encode(), scope["path"].encode(), urlencode(sorted(query)).encode(),
             canonical_body(content_type, body)]
    return hashlib.sha256(b"\n".join(parts)).hexdigest()


async def _read_body(receive: Receive) -> tuple[bytes, Receive]:
    chunks: list[bytes] = []
    while True:
        message = await receive()
        if message["type"] != "http.request":
            break
        chunks.append(message.get("body", b""))
        if not message.get("more_body", False):
            break
    body = b"".join(chunks)
    replay = replay_body(body, receive)

    return body, replay


def _agency(state: Any, authorization: bytes | None) -> str | None:
    if authorization:
        scheme, _, token = authorization.decode("latin-1").partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            return None
        with state.sessionmaker() as s:
            agency = Agencies(s).by_key(token.strip())
            return agency.id if agency is not None else None
    return None if state.settings.require_keys else state.local_agency_id  # type: ignore[no-any-return]


def _claim(state: Any, agency_id: str, key: str, fingerprint: str) -> IdempotencyRecord | None:
    """None: this request holds the key now. Else the record of an earlier request with it."""
    with state.sessionmaker() as s:
        return Repo(s, agency_id).claim_idempotency_key(key, fingerprint, KEEP_S)


def _answer_existing(found: IdempotencyRecord, fingerprint: str) -> Any:
    from starlette.responses import Response

    if found.fingerprint != fingerprint:
        return error_response(422, f"this {HEADER} was used with another request (method, path or body); use a new "
                              "key for a new request", HEADER)
    if found.status is None:
        return error_response(409, f"a request with this {HEADER} is still being handled; retry in a second",
                              HEADER, {"Retry-After": "1"})
    headers = {"Idempotent-Replayed": "true"}
    if found.location:
        headers["Location"] = found.location
    return Response(found.body or b"", status_code=found.status, headers=headers, media_type="application/json")


def _store(state: Any, agency_id: str, key: str, status: int, location: str | None, body: bytes) -> None:
    with state.sessionmaker() as s:
        Repo(s, agency_id).store_idempotent_answer(key, status, location, body)


def _release(state: Any, agency_id: str, key: str) -> None:
    with state.sessionmaker() as s:
        Repo(s, agency_id).release_idempotency_key(key)
