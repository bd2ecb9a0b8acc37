"""Every status an operation's code can answer is declared for that operation in the OpenAPI document.

The statuses are read from the code, not from the document: for each route of the route table, the AST of
its handler and of its dependencies is walked, and of every function of ``ccong.api`` they refer to (called,
or passed on, as to ``offload.run``), transitively; each ``ApiError(N, ...)``, ``JsonProblem(N, ...)``,
``error_response(N, ...)`` and ``Response(status_code=N)`` there is a status the route can answer. The
middleware in front of every route (:data:`MIDDLEWARE`) adds its own by method, and the exception handlers
theirs (a database that went away is 503 on every route that opens a session). A ``raise ApiError(409, ...)``
added to a handler without declaring 409 fails this test (``test_an_undeclared_raise_is_caught`` checks that
the walk sees one)."""

from __future__ import annotations

import ast
import inspect
import textwrap
from collections.abc import Callable, Iterator
from types import FunctionType, ModuleType
from typing import Any

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

from ccong.api import deps
from ccong.api.http import guard, idempotency
from ccong.api.http.body_limit import BodyLimit

pytestmark = pytest.mark.service
#: constructors whose first argument (or ``status_code=``) is the status answered
STATUS_CONSTRUCTORS = {"ApiError", "JsonProblem", "error_response", "JSONResponse", "Response", "FigureJson"}
#: what the ASGI middleware in front of the routes can answer, by method (app.py installs them):
#: RouteGuard's checks of every request (405 and the OPTIONS 204 answer another method than the operation's,
#: so they are no status of it), its JSON parse of a body, BodyLimit, and Idempotency on POSTs under /api
MIDDLEWARE: dict[str, list[Callable[..., Any]]] = {
    "*": [guard.RouteGuard._check],
    "POST": [guard.RouteGuard._check_json, BodyLimit.__call__, BodyLimit._refuse,
             idempotency.Idempotency.__call__, idempotency._answer_existing],
    "PUT": [guard.RouteGuard._check_json, BodyLimit.__call__, BodyLimit._refuse],
    "PATCH": [guard.RouteGuard._check_json, BodyLimit.__call__, BodyLimit._refuse],
}
NOT_THE_OPERATIONS = {204, 405}
#: dependencies that open a database session: OperationalError -> 503 (ccong.api.http.errors)
DATABASE_DEPENDENCIES = {deps.get_repo, deps.get_session, deps.get_agency_id}


def _status_values(node: ast.expr, fn: FunctionType) -> set[int]:
    """The int statuses an expression can be: a literal, either branch of ``a if c else b``, or a parameter
    of ``fn`` with an int default."""
    if isinstance(node, ast.Constant) and isinstance(node.value, int) and 100 <= node.value < 600:
        return {node.value}
    if isinstance(node, ast.IfExp):
        return _status_values(node.body, fn) | _status_values(node.orelse, fn)
    if isinstance(node, ast.Name):
        try:
            param = inspect.signature(fn).parameters.get(node.id)
        except (TypeError, ValueError):
            return set()
        if param is not None and isinstance(param.default, int) and 100 <= param.default < 600:
            return {param.default}
    return set()


def _resolve(node: ast.expr, namespace: dict[str, Any]) -> Any:
    """``name`` or ``module.name`` (or ``Class.method``) in the function's globals; None when unknown."""
    if isinstance(node, ast.Name):
        return namespace.get(node.id)
    if isinstance(node, ast.Attribute):
        base = _resolve(node.value, namespace)
        if isinstance(base, (ModuleType, type)):
            return getattr(base, node.attr, None)
    return None


def _ours(obj: Any) -> bool:
    return getattr(obj, "__module__", "").startswith("ccong.api")


def _functions_of(obj: Any) -> Iterator[FunctionType]:
    obj = inspect.unwrap(obj) if callable(obj) else obj
    if isinstance(obj, FunctionType) and _ours(obj):
        yield obj
    elif isinstance(obj, type) and _ours(obj):  # a class of ours: its own methods
        yield from (v for v in vars(obj).values() if isinstance(v, FunctionType))


def statuses_of(roots: list[Any]) -> dict[int, str]:
    """status -> where (module.function) for every status the code reachable from ``roots`` can answer."""
    found: dict[int, str] = {}
    seen: set[FunctionType] = set()
    pending = [f for r in roots for f in _functions_of(r)]
    while pending:
        fn = pending.pop()
        if fn in seen:
            continue
        seen.add(fn)
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
        except (OSError, TypeError, SyntaxError):
            continue
        where = f"{fn.__module__}.{fn.__qualname__}"
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                name = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
                if name in STATUS_CONSTRUCTORS:
                    args = [*node.args[:1], *(k.value for k in node.keywords if k.arg in ("status", "status_code"))]
                    for arg in args:
                        for code in _status_values(arg, fn):
                            found.setdefault(code, where)
            if isinstance(node, (ast.Name, ast.Attribute)):
                target = _resolve(node, fn.__globals__)
                if target is not None:
                    pending.extend(_functions_of(target))
    return found


def _dependency_calls(route: APIRoute) -> list[Any]:
    calls, pending = [], list(route.dependant.dependencies)
    while pending:
        dep = pending.pop()
        if dep.call is not None:
            calls.append(dep.call)
        pending.extend(dep.dependencies)
    return calls


def route_statuses(route: APIRoute, path: str, method: str) -> dict[int, str]:
    """Every status one operation can answer, each with where in the code it comes from."""
    calls = _dependency_calls(route)
    found = statuses_of([route.endpoint, *calls])
    middleware = [*MIDDLEWARE["*"], *MIDDLEWARE.get(method, [])]
    if method == "POST" and not path.startswith("/api/"):
        middleware = [m for m in middleware if m.__module__ != idempotency.__name__]
    for code, where in statuses_of(middleware).items():
        if code not in NOT_THE_OPERATIONS:
            found.setdefault(code, where)
    if route.status_code is not None:
        found.setdefault(route.status_code, "the route's status_code")
    if route.dependant.path_params or route.dependant.query_params or route.dependant.header_params \
            or route.dependant.body_params or calls:
        found.setdefault(422, "request validation (ccong.api.http.errors)")
    if any(c in DATABASE_DEPENDENCIES for c in calls):
        found.setdefault(503, "a database that went away (ccong.api.http.errors, OperationalError)")
    return found


def operations(app: Any) -> Iterator[tuple[APIRoute, str, str]]:
    """(route, path, method) of every operation in the document, from the routers the app includes."""
    for prefix, router in app.state.routers:
        for route in router.routes:
            if isinstance(route, APIRoute) and route.include_in_schema:
                for method in sorted(route.methods or ()):
                    yield route, prefix + route.path, method


def test_every_status_the_code_can_answer_is_declared(app: Any) -> None:
    spec = TestClient(app).get("/openapi.json").json()
    missing: list[str] = []
    counted = 0
    for route, path, method in operations(app):
        declared = {int(c) for c in spec["paths"][path][method.lower()]["responses"] if c.isdigit()}
        found = route_statuses(route, path, method)
        counted += len(found)
        missing += [f"{method} {path}: {code} (from {where}) is not declared"
                    for code, where in sorted(found.items()) if code not in declared]
    print(f"{counted} (operation, status) pairs read from the code, all declared" if not missing else "")
    assert not missing, "\n".join(missing)
    assert counted > 100


def test_the_walk_reads_the_statuses_of_the_code(app: Any) -> None:
    """The walk finds what the code is known to raise: a cancelled analysis's 409 on /evaluations (through
    a helper), the 404 of ``not_found``, the 401 of the key check (a dependency), the 429 of the cap."""
    routes = {(path, method): route for route, path, method in operations(app)}
    evaluations = route_statuses(routes["/api/v1/scenarios/{scenario_id}/evaluations", "POST"],
                                 "/api/v1/scenarios/{scenario_id}/evaluations", "POST")
    assert {401, 404, 409, 413, 415, 422, 503} <= set(evaluations), evaluations
    assert {409, 429, 503} <= set(route_statuses(routes["/api/v1/analyses", "POST"], "/api/v1/analyses", "POST"))
    assert 403 in route_statuses(routes["/api/v1/admin/agencies", "GET"], "/api/v1/admin/agencies", "GET")


def test_an_undeclared_raise_is_caught() -> None:
    """A handler that raises a status nobody declared: the walk sees it, so the first test would fail."""
    from ccong.api.http.errors import ApiError

    def handler(analysis_id: str) -> None:
        if analysis_id == "busy":
            raise ApiError(418, "a teapot", "analysis_id")

    handler.__module__ = "ccong.api.routes.example"
    assert 418 in statuses_of([handler])


def test_a_cancelled_analysis_answers_the_declared_409(client: TestClient, app: Any) -> None:
    """The case schemathesis found (ST103): /evaluations against a cancelled analysis answers 409, and the
    document declares 409 for that operation."""
    import json

    from fixtures.scenarios import jammed

    scenario = jammed(steps=30)
    sid = client.post("/api/v1/corridors", json=json.loads(scenario.model_dump_json())).json()["scenario_id"]
    aid = client.post("/api/v1/analyses", json={"scenario_id": sid, "options": {"np": 10, "nc": 5}}).json()["id"]
    assert client.post(f"/api/v1/analyses/{aid}/cancel").json()["status"] == "cancelled"
    plan = "\n".join(",".join(["150"] * scenario.params.n_controlled) for _ in range(scenario.steps))
    r = client.post(f"/api/v1/scenarios/{sid}/evaluations?analysis_id={aid}", content=plan,
                    headers={"Content-Type": "text/csv"})
    assert r.status_code == 409, r.text
    assert r.json()["errors"][0]["field"] == "analysis_id"
    spec = TestClient(app).get("/openapi.json").json()
    assert "409" in spec["paths"]["/api/v1/scenarios/{scenario_id}/evaluations"]["post"]["responses"]
