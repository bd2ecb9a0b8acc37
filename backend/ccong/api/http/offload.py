"""Parsing of large uploads in a separate process, so that it shares neither the event loop nor the GIL
with the requests the API answers meanwhile.

A thread keeps the event loop free but not the interpreter: a CSV table or a JSON scenario of thousands of
steps is pure-Python work, and while it runs every other request of the process waits for the GIL (the load
bench saw reads slow down while two upload threads parsed). :func:`run` sends such a function to a small
process pool (spawned; uploads at nice +5, figures at the API's priority, both above the solvers' nice
+10; ignoring SIGINT; ending itself when the server vanishes) and gives back its result, or raises the
same refusal the function raised there (an ``ApiError``, or the validation errors as a 422), converted to
plain data on the way because exceptions do not pickle reliably. Small bodies are parsed in a thread:
starting a process costs more than they do. The same process builds figures from stored results
(``run_in_process``, from the figure routes): a 720-step time-space figure is pure-Python work too.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
import threading
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from ccong.api.http.errors import ApiError, ValidationItems, validation_items
from ccong.api.http.jsonbody import JsonProblem

log = logging.getLogger("ccong.api.offload")
T = TypeVar("T")
#: bodies below this are parsed in a thread of the API process (a one-day series at 10 s, 8,640 rows, is
#: about 220 kB: its parse held the API's GIL for tens of ms, seen in a profile of the load bench)
PROCESS_BYTES = 64 * 1024
#: the processes, one per kind of work: "uploads" (parsing) and "figures" (built from stored results), so
#: that a reader waiting for a figure does not queue behind a large upload's parse
LANES = ("uploads", "figures")
#: how long a parsing or figure process may take to end after SIGTERM before it is killed
STOP_GRACE_S = 5.0
_lock = threading.Lock()
_pools: dict[str, ProcessPoolExecutor] = {}


#: CPU priority below the API's, per lane: a figure is on a reader's path (at the API's own priority); an
#: upload's parse is batch work of one client, which the reads of every other client must not wait behind
#: (the load bench: two clients uploading without pause kept this process busy a quarter of a core)
LANE_NICENESS = {"uploads": 5, "figures": 0}


def _new_pool(lane: str) -> ProcessPoolExecutor:
    from ccong.jobs.local import _pool_process_init

    return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_pool_process_init, initargs=(os.getpid(), LANE_NICENESS[lane]))


def _call(fn: Callable[..., Any], args: tuple[Any, ...]) -> tuple[Any, ...]:
    """In the pool process: the result, or the refusal as plain data."""
    try:
        return ("ok", fn(*args))
    except ApiError as e:
        return ("api", e.status, e.message, e.field, e.headers)
    except ValidationError as e:
        return ("validation", validation_items(list(e.errors()), drop_body=False))
    except JsonProblem as e:
        return ("json", e.status, e.message, e.field)


def _unpack(out: tuple[Any, ...]) -> Any:
    if out[0] == "ok":
        return out[1]
    if out[0] == "api":
        raise ApiError(out[1], out[2], out[3], out[4])
    if out[0] == "json":
        raise JsonProblem(out[1], out[2], out[3])
    raise ValidationItems(out[1])


async def run(fn: Callable[..., T], *args: Any, size: int) -> T:
    """``fn(*args)`` in the parsing process when the upload is large (``size`` bytes), else in a thread."""
    if size < PROCESS_BYTES:
        return await run_in_threadpool(fn, *args)
    loop = asyncio.get_running_loop()
    return await loop.run_in_executor(None, lambda: run_in_process(fn, *args))


def run_in_process(fn: Callable[..., T], *args: Any, lane: str = "uploads") -> T:
    """``fn(*args)`` in the ``lane``'s process, from a thread that may block on it (a sync route's thread):
    the API's interpreter stays free for other requests while it runs. A process that died is replaced
    once."""
    assert lane in LANES
    for attempt in (1, 2):
        with _lock:
            pool = _pools.get(lane)
            if pool is None:
                pool = _pools[lane] = _new_pool(lane)
        try:
            return _unpack(pool.submit(_call, fn, args).result())  # type: ignore[no-any-return]
        except BrokenProcessPool:  # the parsing process died (killed, out of memory): a new one, once
            log.warning("the upload parsing process died; starting a new one")
            with _lock:
                if _pools.get(lane) is pool:
                    del _pools[lane]
            if attempt == 2:
                raise
    raise AssertionError("unreachable")


def close() -> None:
    """End the parsing and figure processes (the service stops)."""
    with _lock:
        pools = list(_pools.values())
        _pools.clear()
    from ccong.jobs.local import stop_pool

    for pool in pools:
        stop_pool(pool, STOP_GRACE_S)
