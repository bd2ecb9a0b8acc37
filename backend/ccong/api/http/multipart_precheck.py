"""A CSV table's rows counted while the body is still raw bytes, so that a table above CCONG_MAX_SEGMENTS or
CCONG_MAX_STEPS rows is refused (422) before the full multipart parse, which holds the API's interpreter while
it runs."""

from __future__ import annotations

import re

from ccong.api.http.errors import ApiError
from ccong.settings import Settings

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
