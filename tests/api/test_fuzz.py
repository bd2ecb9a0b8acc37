"""Bad input never breaks the service, and every answer is what the schema declares: schemathesis generates
requests (valid and invalid: positive and negative modes) from the app's OpenAPI schema and sends them to the
real app (PostgreSQL + Redis; no worker consumes this session's queue, so no generated analysis runs) with the
credentials of the security scheme each operation declares (schemathesis's OpenAPI-aware auth): an agency's
key for ``bearer``, and the operator key for ``operator``, which this app has set (CCONG_OPERATOR_KEY), so
the admin routes are exercised too instead of answering 403. No answer is a 5xx; every answer conforms to
the document (status declared, body schema, content type, declared headers); every 4xx is a JSON error
naming the field. Bounded: a few examples per operation and mode, derandomized; the DELETEs run last, so
that the real ids stay real for the other operations; the counts are printed."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from typing import Any

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis import checks as st_checks
from schemathesis.config import SchemathesisConfig
from test_resources import corridor_body, series_body

from ccong.api.app import create_app
from ccong.db.repo import Agencies
from ccong.db.session import session_scope
from ccong.jobs.runner import run_job
from ccong.settings import Settings

pytestmark = pytest.mark.service
#: examples per operation and mode (CCONG_FUZZ_EXAMPLES for a longer run by hand)
EXAMPLES = int(os.environ.get("CCONG_FUZZ_EXAMPLES", "20"))
#: the DELETEs, last and the narrowest first (a corridor's delete takes its scenarios and analyses with it)
DELETE_ORDER = ("/analyses/", "/scenarios/", "/sweeps/", "/corridors/", "/admin/")
#: what "conforms to the schema" means here (schemathesis's own checks)
SCHEMA_CHECKS = [st_checks.not_a_server_error, st_checks.status_code_conformance,
                 st_checks.content_type_conformance, st_checks.response_headers_conformance,
                 st_checks.response_schema_conformance]


def check_answer(response: Any, what: str) -> None:
    code = response.status_code
    assert code < 500, f"{what}: {code} {response.text[:2000]}"
    if 400 <= code < 500:
        ctype = response.headers.get("content-type") or [""]
        ctype = ctype[0] if isinstance(ctype, list) else ctype
        assert ctype.startswith("application/json"), f"{what}: {code} not JSON ({ctype})"
        body = response.json()
        assert isinstance(body.get("message"), str) and body["message"], f"{what}: {body}"
        errs = body.get("errors")
        assert errs and all(isinstance(e.get("field"), str) and e["field"] for e in errs), f"{what}: {body}"


def existing_ids(client: TestClient, settings_: Settings) -> dict[str, str]:
    """Real ids of this agency (one analysis succeeded, so its figures exist), for the path parameters."""
    corridor = client.post("/api/v1/corridors", json=corridor_body()).json()
    sc = client.post(f"/api/v1/corridors/{corridor['id']}/scenarios", json=series_body()).json()
    sweep = client.post("/api/v1/sweeps", json={"builtin": "synthetic-bottleneck", "steps": 20,
                                                "values": [5000], "options": {"np": 10, "nc": 5}}).json()
    aid = sweep["analyses"][0]
    assert run_job(aid, settings_.database_url, 1.0) == "succeeded"
    return {"corridor_id": corridor["id"], "scenario_id": sc["id"], "sweep_id": sweep["id"], "analysis_id": aid}


@pytest.fixture(scope="module")
def operator_app(api_settings: Settings) -> Iterator[tuple[Any, str]]:
    """The app with an operator key set (the session's app has none: its admin API answers 403)."""
    key = f"op-{uuid.uuid4().hex}"
    application = create_app(api_settings.model_copy(update={"operator_key": key}))
    with TestClient(application):
        yield application, key


def spare_agency(settings: Settings) -> dict[str, str]:
    """An agency whose key the admin operations may rotate and revoke (not the one the requests use)."""
    with session_scope(settings.database_url) as s:
        agency, key = Agencies(s).create(f"fuzz-spare-{uuid.uuid4().hex[:8]}")
        return {"agency_id": agency.id, "prefix": key[:10]}


def test_generated_requests_never_break_the_service(operator_app: tuple[Any, str], agency: tuple[str, str],
                                                    api_settings: Settings) -> None:
    app, operator_key = operator_app
    config = SchemathesisConfig.from_dict({"auth": {"auto-signup": False, "openapi": {
        "bearer": {"bearer": agency[1]}, "operator": {"bearer": operator_key}}}})
    schema = schemathesis.openapi.from_asgi("/openapi.json", app, config=config)
    client = TestClient(app, headers={"Authorization": f"Bearer {agency[1]}"})
    ids = existing_ids(client, api_settings) | spare_agency(api_settings)
    operations = [r.ok() for r in schema.get_all_operations()]  # type: ignore[union-attr]
    operations.sort(key=lambda op: (op.method.upper() == "DELETE",  # the real ids are deleted last
                                    next((i for i, part in enumerate(DELETE_ORDER) if part in op.path), 0)
                                    if op.method.upper() == "DELETE" else 0))
    assert len(operations) >= 15, [op.label for op in operations]
    declared = {op.label: {name for req in op.definition.raw.get("security", []) for name in req}
                for op in operations}
    assert {"operator"} == declared["GET /api/v1/admin/agencies"] and {"bearer"} == declared["GET /api/v1/analyses"]
    statuses: dict[str, set[int]] = {}
    unsatisfiable: list[str] = []
    tally = {"cases": 0, "server_errors": 0, "schema_violations": 0}
    violations: list[str] = []
    for op in operations:
        names = {p.name for p in op.iter_parameters() if p.location == "path"}
        runs: list[tuple[GenerationMode, dict[str, str] | None]] = [
            (GenerationMode.POSITIVE, None), (GenerationMode.NEGATIVE, None)]
        known = ids | {"name": "delay-bars" if "sweeps" in op.label else "time-space"}
        if names and names <= set(known):  # and again on ids that exist
            runs.append((GenerationMode.POSITIVE, {n: known[n] for n in names}))
        for mode, path in runs:

            @given(case=op.as_strategy(generation_mode=mode, path_parameters=path))
            @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck),
                      derandomize=True, database=None)
            def run(case: Any) -> None:
                label, mode_name = case.operation.label, case.meta.generation.mode.value if case.meta else "?"
                response = case.call()
                what = f"{mode_name} {case.method} {case.formatted_path} body={case.body!r:.300}"
                tally["cases"] += 1
                statuses.setdefault(label, set()).add(response.status_code)
                if response.status_code >= 500:
                    tally["server_errors"] += 1
                try:
                    case.validate_response(response, checks=SCHEMA_CHECKS)
                except Exception as e:  # schemathesis's FailureGroup: one or more checks failed
                    if response.status_code < 500:
                        tally["schema_violations"] += 1
                    violations.append(f"{what}: {response.status_code}: {str(e)[:600]}")
                check_answer(response, what)

            try:
                run()
            except Unsatisfiable:  # nothing of this operation can be invalid (e.g. no parameters)
                assert mode == GenerationMode.NEGATIVE, op.label
                unsatisfiable.append(op.label)
    # the generated requests reached the handlers (not only the validation layer)
    print({k: sorted(v) for k, v in statuses.items()}, "unsatisfiable:", unsatisfiable)
    print(f"schemathesis: {tally['cases']} cases, {tally['server_errors']} server errors, "
          f"{tally['schema_violations']} schema violations")
    assert not violations, "\n".join(violations[:20])
    assert any(c < 300 for codes in statuses.values() for c in codes), statuses
    assert any(422 in codes for codes in statuses.values()), statuses
    # the operator's key reached the admin routes (not only their 403 of an unset key)
    admin = {c for label, codes in statuses.items() if "/admin/" in label for c in codes}
    assert {200, 201} <= admin and 403 not in admin, statuses
    assert len(unsatisfiable) < len(operations) / 2, unsatisfiable
