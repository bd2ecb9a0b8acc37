"""The OpenAPI document as a generated client needs it: what the server really answers.

FastAPI's own document declares ``HTTPValidationError{detail}`` for 422 while the service answers
``{message, errors}``, knows nothing of the 400/401/404/409/413/415/429/503 the routes raise, and states the
engine's hard bounds where the server applies its configured limits. :func:`build` fixes all of that on
the generated document once per app:

- every operation declares the error statuses it can answer with the real body (``ErrorOut``) and the
  headers that come with them (``Retry-After`` on 429 and 503, ``WWW-Authenticate`` on 401), ``Location``
  on 201/202, the rate-limit headers on submissions, and ``X-Request-ID`` on every answer;
- the limits in the schemas are the server's settings (``CCONG_MAX_SEGMENTS``, ``_STEPS``, ``_NP``, ...);
- the corridor upload declares both bodies it accepts (a corridor, or a full scenario);
- the upload bodies' schemas are added (they are declared by hand for JSON-or-multipart endpoints).
"""

from __future__ import annotations

import copy
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic.json_schema import models_json_schema

from ccong.api.schemas.common import ErrorOut
from ccong.api.schemas.corridors import CorridorIn, ScenarioFullIn, ScenarioIn
from ccong.api.schemas.evaluations import PlanIn
from ccong.settings import Settings

REF = "#/components/schemas/{model}"
ERROR = {"$ref": "#/components/schemas/ErrorOut"}
_STRING = {"schema": {"type": "string"}}
HEADERS = {
    "X-Request-ID": {"description": "the request's id (the caller's X-Request-ID, or a new one); also in the "
                     "service's log lines", **_STRING},
}
RATE = {
    "RateLimit-Limit": {"description": "analyses an agency may have queued or running (CCONG_MAX_ACTIVE_PER_AGENCY)",
                        "schema": {"type": "integer"}},
    "RateLimit-Remaining": {"description": "how many more it may submit now", "schema": {"type": "integer"}},
}
RETRY_AFTER = {"Retry-After": {"description": "seconds to wait before retrying", "schema": {"type": "integer"}}}
LOCATION = {"Location": {"description": "the URL of the created resource", **_STRING}}
REASONS = {
    400: "the body is not JSON (syntax), or not UTF-8",
    401: "no valid API key: send Authorization: Bearer KEY",
    404: "no such id for this agency (it does not exist or belongs to another agency)",
    409: "the resource is not in a state for this (e.g. an analysis that already ended, or has no result yet), "
         "or a request with this Idempotency-Key is still being handled (Retry-After)",
    413: "the body (or an archive's unpacked size) is above CCONG_MAX_UPLOAD_BYTES",
    403: "the admin API is off (no CCONG_OPERATOR_KEY configured)",
    415: "a content type or file type the endpoint does not take",
    422: "a field, parameter or file is invalid; errors[].field names it, the message says the fix",
    428: "an If-Match precondition is required",
    429: "the agency has CCONG_MAX_ACTIVE_PER_AGENCY analyses queued or running; retry after Retry-After",
    503: "the job broker or the database cannot be reached; retry later",
}


def _statuses(path: str, method: str) -> set[int]:
    """The statuses every operation of this kind answers, whatever its handler does: request validation
    (422, also an unknown query parameter: the route guard), the key check and the database (401, 503: any
    /api operation opens a session), an unknown id (404), a body's guards (400 JSON syntax, 413 size, 415
    content type), an ``Idempotency-Key`` whose first request is still running (409: the middleware claims
    the key on every POST under /api) and the admin API's switch (403). The statuses a handler raises itself
    (409 of a cancelled analysis, 429 of the cap, ...) are declared on its route (``responses=``) and kept;
    tests/api/test_declared_statuses.py reads every status from the code and checks it is declared."""
    codes = {422}
    if path.startswith("/api/"):
        codes |= {401, 503}
    if "{" in path:
        codes.add(404)
    if method in ("post", "put", "patch"):
        codes |= {400, 413, 415}
        if path.startswith("/api/"):
            codes.add(409)
    if path.startswith("/api/v1/admin"):
        codes.add(403)
    return codes


def _error_response(code: int) -> dict[str, Any]:
    headers = dict(HEADERS)
    if code in (429, 503):
        headers |= RETRY_AFTER
    if code == 401:
        headers["WWW-Authenticate"] = {"description": "Bearer", **_STRING}
    return {"description": REASONS.get(code, "error"), "headers": headers,
            "content": {"application/json": {"schema": ERROR}}}


def _set_limits(schemas: dict[str, Any], settings: Settings) -> None:
    """The schemas' bounds are the server's limits, so a generated client refuses what the server would."""

    def bound(model: str, prop: str, key: str, value: float) -> None:
        node = schemas.get(model, {}).get("properties", {}).get(prop)
        if node is None:
            return
        for target in [node, *node.get("anyOf", [])]:
            if target.get("type") in ("integer", "number", "array"):
                target[key] = value

    for model in ("CorridorIn", "ScenarioFullIn"):
        bound(model, "segments", "maxItems", settings.max_segments)
    for model in ("ScenarioIn", "ScenarioFullIn"):
        bound(model, "steps", "maximum", settings.max_steps)
    bound("AnalysisOptions", "np", "maximum", settings.max_np)
    bound("AnalysisOptions", "nc", "maximum", settings.max_nc)
    bound("AnalysisOptions", "max_cpu_s", "maximum", settings.max_window_cpu_s)
    bound("AnalysisOptions", "max_total_s", "maximum", settings.max_analysis_s)
    for model in ("AnalysisCreate", "SweepCreate"):
        bound(model, "steps", "maximum", min(720, settings.max_steps))
    plan = schemas.get("PlanIn", {}).get("properties", {}).get("speed_limits_kmh")
    if plan is not None:  # one row per step, one limit per segment at most
        plan["maxItems"] = settings.max_steps
        plan.get("items", {})["maxItems"] = settings.max_segments


def build(app: FastAPI, settings: Settings) -> dict[str, Any]:
    schema = get_openapi(title=app.title, version=app.version, summary=app.summary, description=app.description,
                         routes=app.routes)
    _, defs = models_json_schema(
        [(CorridorIn, "validation"), (ScenarioIn, "validation"), (ScenarioFullIn, "validation"),
         (ErrorOut, "validation"), (PlanIn, "validation")], ref_template=REF)
    comps = schema.setdefault("components", {}).setdefault("schemas", {})
    for name, s in defs.get("$defs", {}).items():
        comps.setdefault(name, s)
    comps.pop("HTTPValidationError", None)
    comps.pop("ValidationError", None)
    for path, item in schema.get("paths", {}).items():
        for method, op in item.items():
            if not isinstance(op, dict) or "responses" not in op:
                continue
            responses = op["responses"]
            # the route's own (responses=) and FastAPI's 422: replaced by the real error body below
            raised = {int(c) for c in responses if c.isdigit() and int(c) >= 400}
            if path == "/healthz":
                raised.discard(503)  # its 503 carries the health body, declared on the route
            for code in sorted(raised | _statuses(path, method)):
                responses[str(code)] = _error_response(code)
            if any(p.get("name") == "If-None-Match" for p in op.get("parameters", [])):
                responses["304"] = {"description": "not modified: the If-None-Match tag still holds (no body)",
                                    "headers": {"ETag": {"description": "the tag", **_STRING}}}
                ok = responses.get("200", {})
                ok.setdefault("headers", {})["ETag"] = {
                    "description": "set once the analysis has ended (it never changes again)", **_STRING}
                ok["headers"]["Cache-Control"] = {"description": "private, immutable once ended; no-cache before",
                                                  **_STRING}
            for code, resp in responses.items():
                headers = resp.setdefault("headers", {})
                headers.update(HEADERS)
                if code in ("201", "202"):
                    headers.update(LOCATION)
                if method == "post" and path in ("/api/v1/analyses", "/api/v1/sweeps") and code in ("202", "429"):
                    headers.update(RATE)
            if path == "/api/v1/corridors" and method == "post":
                body = op["requestBody"]["content"]["application/json"]
                body["schema"] = {"oneOf": [{"$ref": REF.format(model="CorridorIn")},
                                            {"$ref": REF.format(model="ScenarioFullIn")}]}
    _set_limits(comps, settings)
    return copy.deepcopy(schema)


def install(app: FastAPI, settings: Settings) -> None:
    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = build(app, settings)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
