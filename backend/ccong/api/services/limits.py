"""Limits of one request and of one agency (settings in ``ccong.settings``: ``CCONG_MAX_*``).

Every refusal names the field and the limit: 422 for a scenario or options above a limit, 413 for a
body above ``max_upload_bytes`` (the ASGI middleware :class:`BodyLimit`), 429 with ``Retry-After`` when
an agency already has ``max_active_per_agency`` analyses queued or running.
"""

from __future__ import annotations

import math
import re
from typing import Any

from sqlalchemy import update
from starlette.requests import Request
from starlette.types import ASGIApp, Receive, Scope, Send

from ccong.api.asgi import replay_body
from ccong.api.errors import ApiError
from ccong.checks import implausible_demand
from ccong.db.models import Agency
from ccong.db.repo import Repo
from ccong.options import AnalysisOptions
from ccong.scenario import Scenario
from ccong.settings import Settings


def too_large(max_bytes: int, size: int | None) -> ApiError:
    """The 413 of a request body or upload of ``size`` bytes (None: unknown, above the limit)."""
    got = f"{size} bytes" if size is not None else "larger than that"
    return ApiError(413, f"the request body is {got}; the limit is {max_bytes} bytes "
                    "(CCONG_MAX_UPLOAD_BYTES): send a smaller file", "body")


def check_segments(settings: Settings, n: int, field: str = "segments") -> None:
    check_segment_count(settings.max_segments, n, field)


def check_segment_count(max_segments: int, n: int, field: str = "segments") -> None:
    """The one refusal of too many segments, whichever way the corridor came (JSON body or file, CSV table,
    observed day): the limit is CCONG_MAX_SEGMENTS, as the schema's maxItems says, never the engine's own
    bound (a 401-segment body answered pydantic's 'List should have at most 400 items' while the limit
    was 200)."""
    if n > max_segments:
        raise ApiError(422, f"{field}: the corridor has {n} segments; the limit is {max_segments} "
                       "(CCONG_MAX_SEGMENTS): merge segments or split the corridor", field)


#: header lines (names, units) a table may have above its rows
TABLE_HEADER_LINES = 5


def table_line_limit(settings: Settings, what: str) -> int:
    """The most lines a CSV table of ``what`` (``segments`` or ``steps``) may have, header included."""
    return (settings.max_segments if what == "segments" else settings.max_steps) + TABLE_HEADER_LINES


def refuse_table_rows(settings: Settings, filename: str, lines: int, what: str) -> None:
    """The 422 of a table with ``lines`` lines (-1: more than the limit, not counted to its end)."""
    limit = settings.max_segments if what == "segments" else settings.max_steps
    env = "CCONG_MAX_SEGMENTS" if what == "segments" else "CCONG_MAX_STEPS"
    fix = "merge segments or split the corridor" if what == "segments" else \
        "analyse a shorter period or use a longer step_s"
    counted = f"{lines} lines" if lines >= 0 else f"more than {table_line_limit(settings, what)} lines"
    raise ApiError(422, f"{what}: {filename} has {counted}; the limit is {limit} {what} ({env}): {fix}", what)


def check_table_rows(settings: Settings, filename: str, data: bytes, what: str) -> None:
    """Refuse a CSV table with more rows than the limits allow before it is parsed: counting lines is
    fast, parsing 500,000 rows to refuse them took 20 s. ``what`` is ``segments`` or ``steps``."""
    lines = data.count(b"\n") + (0 if data.endswith(b"\n") else 1)
    if lines > table_line_limit(settings, what):
        refuse_table_rows(settings, filename, lines, what)


_PART_NAME = re.compile(rb'\bname="([^"]*)"', re.IGNORECASE)
_PART_FILENAME = re.compile(rb'\bfilename="([^"]*)"', re.IGNORECASE)
_BOUNDARY = re.compile(r'boundary="?([^";]+)"?', re.IGNORECASE)


def _part_lines(body: bytes, start: int, delimiter: bytes, limit: int | None) -> tuple[int, int]:
    """(end of the part that starts at ``start``, its line count), scanning 64 kB at a time; with
    ``limit``, stops once the part has more lines than that (a 500,000-row table is known too long after
    its first rows, not after 15 MB): the end and the count are then -1, unknown."""
    lines, at, chunk = 0, start, 1 << 16
    while at < len(body):
        stop = min(len(body), at + chunk)
        found = body.find(delimiter, at, min(len(body), stop + len(delimiter) - 1))
        end = found if found >= 0 else stop
        lines += body.count(b"\n", at, end)
        if found >= 0:
            return found, lines + (0 if body.endswith(b"\n", start, found) else 1)
        if limit is not None and lines > limit:
            return -1, -1
        at = stop
    return -1, lines


def multipart_files(content_type: str, body: bytes, limits: dict[str, int] | None = None
                    ) -> list[tuple[str, str, int, int]]:
    """(field, filename, payload start, lines or -1) of each file part of a multipart body, split with bytes
    operations only (no per-byte Python loop), so that a table's rows can be counted before the full
    multipart parse, which holds the API's interpreter while it runs (a 15 MB body). ``limits`` (field ->
    lines) ends the scan at the first part with more lines than its limit: that part is the last one
    listed. Best effort: a part this cannot split is left to the full parser, which refuses or accepts it."""
    found = _BOUNDARY.search(content_type)
    if found is None:
        return []
    delimiter = b"\r\n--" + found.group(1).encode("latin-1")
    out: list[tuple[str, str, int, int]] = []
    at = body.find(delimiter[2:])
    while at >= 0:
        head_start = at + len(delimiter) - 2
        head_end = body.find(b"\r\n\r\n", head_start, head_start + 4096)
        if head_end < 0:
            break
        head = body[head_start:head_end]
        name, filename = _PART_NAME.search(head), _PART_FILENAME.search(head)
        field = name.group(1).decode("utf-8", "replace") if name is not None else ""
        limit = (limits or {}).get(field)
        end, lines = _part_lines(body, head_end + 4, delimiter, limit)
        if name is not None and filename is not None:
            out.append((field, filename.group(1).decode("utf-8", "replace"), head_end + 4, lines))
        if end < 0:
            break
        at = end + 2
    return out


def check_multipart_tables(settings: Settings, content_type: str, body: bytes, fields: dict[str, str]) -> None:
    """Refuse a CSV part with more rows than the limits allow while the body is still raw bytes.
    ``fields`` maps a form field to what its rows are (``segments`` or ``steps``)."""
    if not content_type.startswith("multipart/form-data"):
        return
    allowed = {field: table_line_limit(settings, what) for field, what in fields.items()}
    for field, filename, _, lines in multipart_files(content_type, body, allowed):
        if field in fields and filename.lower().endswith(".csv") and (lines < 0 or lines > allowed[field]):
            refuse_table_rows(settings, filename, lines, fields[field])


def check_scenario(settings: Settings, scenario: Scenario, prefix: str = "") -> None:
    """Size limits and numerically impossible demand of a scenario (its own validation has run)."""
    check_segments(settings, scenario.n_segments, f"{prefix}segments")
    if scenario.steps > settings.max_steps:
        field = f"{prefix}steps"
        raise ApiError(422, f"{field}: the scenario has {scenario.steps} steps; the limit is {settings.max_steps} "
                       "(CCONG_MAX_STEPS): analyse a shorter period or use a longer step_s", field)
    msg = implausible_demand(scenario)
    if msg is not None:
        raise ApiError(422, msg, f"{prefix}demand_veh_h")


def check_options(settings: Settings, options: AnalysisOptions, prefix: str = "options") -> AnalysisOptions:
    """Horizons and solver budgets within the limits; the total budget defaults to ``max_analysis_s``."""
    bad = _non_finite(options.model_dump(mode="python"), prefix)
    if bad is not None:
        raise ApiError(422, f"{bad} is not a finite number; give a number (or leave it out for no bound)", bad)
    n_p, n_c = options.horizons
    hold = options.constraints.hold_steps
    np_field = f"{prefix}.np" if options.np is not None or hold is None else f"{prefix}.constraints.hold_steps"
    nc_field = f"{prefix}.nc" if options.nc is not None or hold is None else f"{prefix}.constraints.hold_steps"
    if n_p > settings.max_np:
        raise ApiError(422, f"{np_field}: the prediction horizon is {n_p} steps; the limit is {settings.max_np} "
                       "(CCONG_MAX_NP)", np_field)
    if n_c > settings.max_nc:
        raise ApiError(422, f"{nc_field}: the control horizon is {n_c} steps; the limit is {settings.max_nc} "
                       "(CCONG_MAX_NC)", nc_field)
    if options.max_cpu_s > settings.max_window_cpu_s:
        field = f"{prefix}.max_cpu_s"
        raise ApiError(422, f"{field} = {options.max_cpu_s:g} s per window is above the limit of "
                       f"{settings.max_window_cpu_s:g} s (CCONG_MAX_WINDOW_CPU_S)", field)
    if options.max_total_s is not None and options.max_total_s > settings.max_analysis_s:
        field = f"{prefix}.max_total_s"
        raise ApiError(422, f"{field} = {options.max_total_s:g} s is above the limit of {settings.max_analysis_s:g} s "
                       "per analysis (CCONG_MAX_ANALYSIS_S)", field)
    if options.max_total_s is None:
        options = options.model_copy(update={"max_total_s": settings.max_analysis_s})
    return options


def _non_finite(obj: Any, path: str) -> str | None:
    """The path of the first NaN or infinite number in a nested dict/list, or None."""
    if isinstance(obj, float):
        return None if math.isfinite(obj) else path
    if isinstance(obj, dict):
        for k, v in obj.items():
            found = _non_finite(v, f"{path}.{k}")
            if found:
                return found
    if isinstance(obj, list):
        for i, v in enumerate(obj):
            found = _non_finite(v, f"{path}[{i}]")
            if found:
                return found
    return None


def check_active(repo: Repo, settings: Settings, new: int) -> dict[str, str]:
    """429 when the agency's queued + running analyses and ``new`` more exceed its cap; else the rate-limit
    headers of the answer (``RateLimit-Limit``, ``RateLimit-Remaining`` once these ``new`` are in).

    The check and the caller's insert are one atomic step on both databases: a no-op UPDATE of the agency
    row, the first write of the transaction, locks the row on PostgreSQL and takes SQLite's write lock
    (SQLite has no row locks, and ``SELECT ... FOR UPDATE`` is ignored there: with cap 5 and 40 parallel
    submissions 6 got in). The lock holds until the caller commits its analyses, so the count cannot
    change between this check and the insert."""
    repo.s.execute(update(Agency).where(Agency.id == repo.agency_id).values(name=Agency.name))
    active = repo.count_active()
    cap = settings.max_active_per_agency
    if active + new > cap:
        extra = f" and this request adds {new}" if new > 1 else ""
        raise ApiError(
            429,
            f"your agency has {active} analyses queued or running{extra}; the limit is {cap} "
            f"(CCONG_MAX_ACTIVE_PER_AGENCY): retry after {settings.retry_after_s} s, or cancel some",
            "analyses",
            {"Retry-After": str(settings.retry_after_s), "RateLimit-Limit": str(cap),
             "RateLimit-Remaining": str(max(0, cap - active))},
        )
    return {"RateLimit-Limit": str(cap), "RateLimit-Remaining": str(cap - active - new)}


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
        from fastapi.responses import JSONResponse

        err = too_large(self.settings.max_upload_bytes, size)
        body: dict[str, Any] = {"message": err.message, "errors": [{"field": err.field, "message": err.message}]}
        await JSONResponse(body, status_code=413, headers={"Connection": "close"})(scope, receive, send)


async def read_upload(
    request: Request, max_bytes: int, raw_types: tuple[str, ...], raw_name: str, missing_file: str,
    unsupported: str, accept_untyped: bool = False,
) -> tuple[str, bytes]:
    """(filename, bytes) of an upload: the multipart field ``file`` (its filename, else ``raw_name``) or a raw
    body of one of ``raw_types`` (or of no content type, when ``accept_untyped``). A declared or actual size
    above ``max_bytes`` is a 413; ``missing_file`` and ``unsupported`` (with ``{ctype}``) are the 422 and 415
    messages."""
    ctype = request.headers.get("content-type", "")
    length = request.headers.get("content-length")
    if length and length.isdigit() and int(length) > max_bytes:
        raise too_large(max_bytes, int(length))
    if ctype.startswith("multipart/form-data"):
        form = await request.form()
        file = form.get("file")
        if file is None or isinstance(file, str):
            raise ApiError(422, missing_file, "file")
        name, data = file.filename or raw_name, await file.read()
    elif (not ctype and accept_untyped) or (ctype and ctype.startswith(raw_types)):
        name, data = raw_name, await request.body()
    else:
        raise ApiError(415, unsupported.format(ctype=ctype or "none"), "content-type")
    if len(data) > max_bytes:
        raise too_large(max_bytes, len(data))
    return name, data
