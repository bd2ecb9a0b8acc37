"""Errors as JSON: ``{"message": "...", "errors": [{"field": "options.np", "message": "..."}]}``.

Every message names the field and says what to change."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from ccong.api.http.jsonbody import JsonProblem
from ccong.db.session import NulInText

logger = logging.getLogger(__name__)
#: seconds a client is asked to wait before sending a request again that met an unavailable database
DATABASE_RETRY_AFTER_S = 2


class ApiError(Exception):
    def __init__(self, status: int, message: str, field: str | None = None,
                 headers: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.status, self.message, self.field, self.headers = status, message, field, headers


class ValidationItems(Exception):
    """Validation errors already shaped as ``[{field, message}]`` (from the upload parsing process)."""

    def __init__(self, items: list[dict[str, str]]) -> None:
        super().__init__(items)
        self.items = items


def not_found(kind: str, id_: str) -> ApiError:
    return ApiError(404, f"no {kind} with id '{id_}' (it does not exist or belongs to another agency)", f"{kind}_id")


def _loc(loc: tuple[Any, ...] | list[Any], drop_body: bool = True) -> str:
    parts = [str(p) for p in loc]
    if drop_body and parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:]
    out = ""
    for p in parts:
        if p.isdigit():
            out += f"[{p}]"
        elif p in ("function-after", "function-before", "tagged-union", "literal['free']", "list[float]") or \
                p.startswith(("function-", "literal[")):
            continue
        else:
            out += f".{p}" if out else p
    return out or "body"


def validation_items(errors: list[Any], prefix: str = "", drop_body: bool = True) -> list[dict[str, str]]:
    items = []
    for e in errors:
        field = _loc(e.get("loc", ()), drop_body)
        if prefix:
            field = prefix if field == "body" else f"{prefix}.{field}"
        msg = str(e.get("msg", "invalid"))
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        if e.get("type") == "extra_forbidden":
            msg = "unknown field; remove it (see the schema at /docs)"
        elif e.get("type") == "missing":
            msg = "required field is missing; add it"
        items.append({"field": field, "message": msg})
    return items


def error_response(status: int, message: str, field: str | None, headers: dict[str, str] | None = None,
                   items: list[dict[str, str]] | None = None) -> JSONResponse:
    """The one error body of the service (:class:`ccong.api.schemas.common.ErrorOut`): ``message``, and in
    ``errors`` the field it names with the same message (none without a field), or ``items`` when given."""
    errors = items if items is not None else ([{"field": field, "message": message}] if field else [])
    return JSONResponse({"message": message, "errors": errors}, status_code=status, headers=headers)


def validation_response(items: list[dict[str, str]], status: int = 422) -> JSONResponse:
    head = "; ".join(f"{i['field']}: {i['message']}" for i in items[:5])
    more = f" (and {len(items) - 5} more)" if len(items) > 5 else ""
    return error_response(status, f"invalid request: {head}{more}", None, items=items)


def _resources(app: FastAPI) -> str:
    """The API's resources (/api/v1/corridors, ...), from the route table the guard reads
    (``app.state.routes``), so the list cannot go stale."""
    paths = (info.path for info in getattr(app.state, "routes", []))
    return ", ".join(sorted({"/".join(p.split("/")[:4]) for p in paths if p.startswith("/api/")}))


def install(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(_: Request, exc: ApiError) -> JSONResponse:
        return error_response(exc.status, exc.message, exc.field, exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _request_validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        return validation_response(validation_items(list(exc.errors())))

    @app.exception_handler(ValidationError)
    async def _pydantic_validation(_: Request, exc: ValidationError) -> JSONResponse:
        return validation_response(validation_items(list(exc.errors()), drop_body=False))

    @app.exception_handler(ValidationItems)
    async def _items(_: Request, exc: ValidationItems) -> JSONResponse:
        return validation_response(exc.items)

    @app.exception_handler(NulInText)
    async def _nul(_: Request, exc: NulInText) -> JSONResponse:
        return error_response(422, str(exc), exc.field)

    @app.exception_handler(JsonProblem)
    async def _json(_: Request, exc: JsonProblem) -> JSONResponse:
        return error_response(exc.status, exc.message, exc.field)

    @app.exception_handler(OperationalError)
    async def _database_unavailable(_: Request, exc: OperationalError) -> JSONResponse:
        # the database went away (a restart drops every pooled connection; the pool replaces them on the
        # next checkout) or refused for a while (a lock or statement timeout): the request may simply be sent
        # again, so 503 with Retry-After, as declared on every operation, never a 500
        logger.warning("database unavailable: %s", str(exc.orig or exc).splitlines()[0][:200])
        message = "the database cannot be reached or is busy; send the request again after Retry-After seconds"
        return error_response(503, message, "database", {"Retry-After": str(DATABASE_RETRY_AFTER_S)})

    @app.exception_handler(ArithmeticError)
    async def _arithmetic(_: Request, exc: ArithmeticError) -> JSONResponse:
        # a safety net: numbers that pass every bound yet overflow or divide by zero in a check
        message = (f"the numbers of the request cannot be computed with ({type(exc).__name__}: {exc}); check "
                   "step_s, the segment lengths and the series for extreme values")
        return error_response(422, message, "body")

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        message = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        field = "body"
        if exc.status_code == 404 and message == "Not Found":
            message = (f"no endpoint at {request.url.path}; the API's resources are {_resources(app)} "
                       "(every endpoint, with its fields, at /docs)")
            field = "path"
        if exc.status_code == 405:
            message = f"method not allowed here: {message}"
            field = "method"
        return error_response(exc.status_code, message, field, getattr(exc, "headers", None))
