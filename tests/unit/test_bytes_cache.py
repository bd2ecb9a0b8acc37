"""The answer-text cache builds each key once, however many readers ask for it at the same moment, and a
failed build leaves the key to the next reader instead of to nobody."""

from __future__ import annotations

import threading
import time

import pytest

from ccong.api.http.caching import BytesCache


def test_concurrent_readers_of_one_key_share_one_build() -> None:
    cache = BytesCache(8)
    builds = []
    start = threading.Barrier(8)

    def build() -> bytes:
        builds.append(threading.get_ident())
        time.sleep(0.2)  # long enough that every reader arrives while it runs
        return b"chart"

    got: list[bytes] = []

    def reader() -> None:
        start.wait()
        got.append(cache.get_or_build("decision-chart", build))

    threads = [threading.Thread(target=reader) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(5)
    assert got == [b"chart"] * 8
    assert len(builds) == 1
    assert cache.get_or_build("other", lambda: b"x") == b"x"  # other keys are not held up


def test_a_failed_build_is_retried_by_a_waiting_reader() -> None:
    cache = BytesCache(8)
    entered = threading.Event()

    def failing() -> bytes:
        entered.set()
        time.sleep(0.1)
        raise RuntimeError("database went away")

    def first() -> None:
        with pytest.raises(RuntimeError):
            cache.get_or_build("k", failing)

    t = threading.Thread(target=first)
    t.start()
    entered.wait(5)
    assert cache.get_or_build("k", lambda: b"second") == b"second"  # waited, then built in its place
    t.join(5)
    assert "k" in cache


def test_the_least_recently_used_text_is_dropped_beyond_the_size() -> None:
    cache = BytesCache(2)
    for k in ("a", "b"):
        cache.get_or_build(k, lambda k=k: k.encode())
    cache.get_or_build("a", lambda: b"rebuilt")  # a is now the most recent
    cache.get_or_build("c", lambda: b"c")
    assert "a" in cache and "c" in cache and "b" not in cache
