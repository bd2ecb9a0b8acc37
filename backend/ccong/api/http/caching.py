"""ETag and Cache-Control for what cannot change: an analysis that has ended, and its figures.

An ended analysis (succeeded, failed, cancelled) never changes again, so its answer carries a strong ETag
(from its id, status and end time, and for a figure the figure's name and units) and
``Cache-Control: private, max-age=86400, immutable``; ``If-None-Match`` with that tag answers 304 without
reading the result or building the figure. Answers depend on the caller's key, hence ``private`` and
``Vary: Authorization``. An analysis still queued or running is ``no-cache`` (it changes as it runs).
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Annotated

from fastapi import Header
from starlette.responses import Response

from ccong.db.models import TERMINAL, Analysis

IMMUTABLE = "private, max-age=86400, immutable"
IfNoneMatch = Annotated[str | None, Header(alias="If-None-Match", max_length=1000,
                                           description="an ETag of an earlier answer: 304 when it still holds")]


def etag(a: Analysis, *parts: str) -> str | None:
    """The ETag of an ended analysis (and of one of its figures: ``parts``); None while it can change."""
    if a.status not in TERMINAL:
        return None
    ended = a.finished_at.isoformat() if a.finished_at else ""
    digest = hashlib.sha256("|".join([a.id, str(a.status), ended, *parts]).encode()).hexdigest()[:32]
    return f'"{digest}"'


def headers(tag: str | None) -> dict[str, str]:
    if tag is None:
        return {"Cache-Control": "no-cache", "Vary": "Authorization"}
    return {"ETag": tag, "Cache-Control": IMMUTABLE, "Vary": "Authorization"}


def revalidated_headers(tag: str) -> dict[str, str]:
    """For what changes now and then (the decision chart): the tag, and every use revalidated with it."""
    return {"ETag": tag, "Cache-Control": "private, no-cache", "Vary": "Authorization"}


def not_modified(tag: str | None, if_none_match: str | None) -> Response | None:
    """The 304 when the caller already holds this version."""
    if tag is None or not matches(tag, if_none_match):
        return None
    return Response(status_code=304, headers=headers(tag))


def matches(tag: str, if_none_match: str | None) -> bool:
    """Whether ``If-None-Match`` names this tag (weak or strong) or any (``*``)."""
    if not if_none_match:
        return False
    sent = {t.strip().removeprefix("W/") for t in if_none_match.split(",")}
    return tag in sent or "*" in sent


class BytesCache:
    """A thread-safe LRU of answer texts: ``get_or_build(key, build)`` returns the cached bytes or builds,
    keeps and returns them (the least recently used beyond ``size`` are dropped).

    One build per key at a time: readers who ask for a key while it is being built wait for that build
    instead of starting their own. Under load every reader of the dashboard's home page asks for the new
    decision chart in the same second after an analysis ends; N concurrent builds cost N times the CPU the
    API shares with every other read. Should the build fail, one waiter builds in its place."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: OrderedDict[Hashable, bytes] = OrderedDict()
        self._building: dict[Hashable, threading.Event] = {}
        self._lock = threading.Lock()

    def __contains__(self, key: Hashable) -> bool:
        with self._lock:
            return key in self._items

    def get_or_build(self, key: Hashable, build: Callable[[], bytes]) -> bytes:
        while True:
            with self._lock:
                if key in self._items:
                    self._items.move_to_end(key)
                    return self._items[key]
                running = self._building.get(key)
                if running is None:
                    running = self._building[key] = threading.Event()
                    break
            running.wait()  # another reader builds it; look again once it is done (or has failed)
        try:
            body = build()  # outside the lock: a build may take a while (a figure)
            with self._lock:
                self._items[key] = body
                while len(self._items) > self.size:
                    self._items.popitem(last=False)
            return body
        finally:
            with self._lock:
                del self._building[key]
            running.set()


_ENDED = BytesCache(1024)


def ended_answer(tag: str, build: Callable[[], bytes]) -> bytes:
    """The JSON text of an ended analysis's answer, built once per ETag: the tag names a version that never
    changes, so every later reader (the dashboard polls, integrators re-read) gets the same bytes without
    validating and encoding the summary again. The caller has checked the tenant before asking."""
    return _ENDED.get_or_build(tag, build)


def has_ended_answer(tag: str | None) -> bool:
    """Whether the text of this version is kept (so its summary need not be read)."""
    return tag is not None and tag in _ENDED
