"""GET /api/v1/meta (issue 32): the dashboard's lists, each read from its engine registry, under the
declared response schema."""

from __future__ import annotations

from typing import get_args

import pytest
from fastapi.testclient import TestClient

from ccong import figures
from ccong.analysis.options import AnalysisOptions
from ccong.analysis.screen import FIDELITY_CHOICES, SCREEN_ERROR_BASIS, SCREEN_ERROR_POINTS
from ccong.analysis.sweeps import CONSTRAINTS
from ccong.interventions import CONTROLS
from ccong.io.formats import ARRAY_FORMATS, CORRIDOR_FORMATS, SOURCE_FORMATS
from ccong.measures import MEASURES

pytestmark = pytest.mark.service


def test_meta_lists_the_registries(client: TestClient) -> None:
    r = client.get("/api/v1/meta")
    assert r.status_code == 200, r.text
    m = r.json()
    assert [c["key"] for c in m["controls"]] == list(CONTROLS) == ["vsl", "rm"]
    for c in m["controls"]:
        kind = CONTROLS[c["key"]]
        assert (c["label"], c["short"], c["phrase"], c["axis"], c["field"], c["figure"], c["options_key"]) == (
            kind.label, kind.short, kind.phrase, kind.axis, kind.field, kind.figure, kind.options_key)
        assert c["options_key"] in AnalysisOptions.model_fields
        assert [s["field"] for s in c["settings"]] == [s.field for s in kind.settings]
        for s in c["settings"]:  # every setting is a field of its kind's options, with that field's bounds
            info = kind.options_model.model_fields[s["field"]]
            assert s["default"] == info.default
    rm = {s["field"]: s for s in m["controls"][1]["settings"]}
    assert (rm["min_rate_veh_h"]["minimum"], rm["min_rate_veh_h"]["maximum"]) == (0, 6000)
    assert [x["key"] for x in m["measures"]] == list(MEASURES)
    assert {x["key"] for x in m["measures"] if x["objective"]} == {k for k, v in MEASURES.items() if v.objective}
    assert m["measures"][0] == {"key": "tts", "label": "Total time spent", "unit": "veh-h", "objective": True,
                                "decimals": 2, "controllable_key": "controllable_congestion"}
    assert [f["extension"] for f in m["formats"]["corridor"]] == list(CORRIDOR_FORMATS)
    assert [f["extension"] for f in m["formats"]["array"]] == list(ARRAY_FORMATS)
    assert [f["key"] for f in m["formats"]["source"]] == list(SOURCE_FORMATS)
    assert [f["name"] for f in m["figures"]] == list(figures.NAMES)
    assert {f["name"]: f["controls"] for f in m["figures"]}["speed-limits"] == ["vsl"]
    assert {s["sweep"]: s["path"] for s in m["constraints"]} == CONSTRAINTS
    # issue 30: the fidelities the form offers are options.fidelity's values, the default first, the screen with
    # the stated error its results carry
    fidelity = AnalysisOptions.model_fields["fidelity"]
    assert [f["key"] for f in m["fidelities"]] == [c.key for c in FIDELITY_CHOICES] == list(get_args(fidelity.annotation))
    assert m["fidelities"][0]["key"] == fidelity.default == "full" and m["fidelities"][0]["error_points"] is None
    screen = {f["key"]: f for f in m["fidelities"]}["screen"]
    assert (screen["error_points"], screen["error_basis"]) == (SCREEN_ERROR_POINTS, SCREEN_ERROR_BASIS)


def test_meta_declares_its_schema(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    op = spec["paths"]["/api/v1/meta"]["get"]
    assert op["responses"]["200"]["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/MetaOut"}
    assert set(spec["components"]["schemas"]["MetaOut"]["properties"]) == {
        "controls", "measures", "formats", "figures", "constraints", "fidelities"}
