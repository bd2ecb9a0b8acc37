"""Reading an upload within the size limit: a multipart file or a raw body (413 above CCONG_MAX_UPLOAD_BYTES, 415
for a type the route does not take), and strict JSON of a body or file."""

from __future__ import annotations

from typing import Any

from starlette.requests import Request

from ccong.api.http.errors import ApiError
from ccong.api.http.jsonbody import JsonProblem, loads_strict


def parse_json_bytes(data: bytes, what: str) -> Any:
    """Strict JSON (:func:`ccong.api.http.jsonbody.loads_strict`): a request body that is not JSON is 400, an
    uploaded file that is not JSON, and numbers or text the service cannot take, 422; each names ``what``."""
    try:
        return loads_strict(data, what, syntax_status=400 if what == "body" else 422)
    except JsonProblem as e:
        raise ApiError(e.status, e.message, e.field) from e


def too_large(max_bytes: int, size: int | None) -> ApiError:
    """The 413 of a request body or upload of ``size`` bytes (None: unknown, above the limit)."""
    got = f"{size} bytes" if size is not None else "larger than that"
    return ApiError(413, f"the request body is {got}; the limit is {max_bytes} bytes "
                    "(CCONG_MAX_UPLOAD_BYTES): send a smaller file", "body")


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
