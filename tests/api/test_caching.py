"""ETag and Cache-Control on real PostgreSQL: an ended analysis and its figures carry a strong ETag and an
immutable private Cache-Control; If-None-Match answers 304 without a body; a queued analysis is no-cache and
has no ETag; the tags differ per figure and units."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from ccong.jobs.runner import run_job
from ccong.settings import Settings

pytestmark = pytest.mark.service


def test_an_ended_analysis_and_its_figures_are_cacheable(client: TestClient, api_settings: Settings) -> None:
    aid = client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "steps": 20,
                                                "options": {"np": 10, "nc": 5}}).json()["id"]
    queued = client.get(f"/api/v1/analyses/{aid}")
    assert "etag" not in queued.headers and queued.headers["cache-control"] == "no-cache"
    assert run_job(aid, api_settings.database_url, 1.0) == "succeeded"
    done = client.get(f"/api/v1/analyses/{aid}")
    tag = done.headers["etag"]
    assert "immutable" in done.headers["cache-control"] and "private" in done.headers["cache-control"]
    again = client.get(f"/api/v1/analyses/{aid}", headers={"If-None-Match": tag})
    assert again.status_code == 304 and again.content == b"" and again.headers["etag"] == tag
    assert client.get(f"/api/v1/analyses/{aid}", headers={"If-None-Match": '"other"'}).status_code == 200
    tags = set()
    for name in ("time-space", "speed-limits"):
        for units in ("metric", "us"):
            fig = client.get(f"/api/v1/analyses/{aid}/figures/{name}", params={"units": units})
            assert fig.status_code == 200 and "immutable" in fig.headers["cache-control"]
            tags.add(fig.headers["etag"])
            r = client.get(f"/api/v1/analyses/{aid}/figures/{name}", params={"units": units},
                           headers={"If-None-Match": fig.headers["etag"]})
            assert r.status_code == 304 and r.content == b""
    assert len(tags) == 4 and tag not in tags


def _chart_ids(client: TestClient) -> set[str]:
    chart = client.get("/api/v1/decision-chart")
    assert chart.status_code == 200 and chart.headers["content-type"].startswith("application/json")
    return {i for trace in chart.json()["data"] for i in (trace.get("customdata") or [])}


def test_the_cached_decision_chart_follows_finished_and_deleted_analyses(client: TestClient,
                                                                         api_settings: Settings) -> None:
    """The chart is rebuilt only when the agency's succeeded analyses change: a new one appears on it, a
    deleted one leaves it, and a read in between is the same answer."""
    body = {"builtin": "synthetic-bottleneck", "steps": 20, "options": {"np": 10, "nc": 5}}
    first = client.post("/api/v1/analyses", json=body | {"peak_demand_veh_h": 5600}).json()["id"]
    assert run_job(first, api_settings.database_url, 1.0) == "succeeded"
    assert first in _chart_ids(client)
    before = client.get("/api/v1/decision-chart")
    assert client.get("/api/v1/decision-chart").content == before.content  # served again, unchanged
    tag = before.headers["etag"]
    assert "no-cache" in before.headers["cache-control"] and "private" in before.headers["cache-control"]
    unchanged = client.get("/api/v1/decision-chart", headers={"If-None-Match": tag})
    assert unchanged.status_code == 304 and unchanged.content == b""
    assert client.get("/api/v1/decision-chart", params={"units": "us"}, headers={"If-None-Match": tag}
                      ).status_code == 200  # the other units are another chart
    second = client.post("/api/v1/analyses", json=body | {"peak_demand_veh_h": 6000}).json()["id"]
    assert second not in _chart_ids(client)  # queued: not on the chart yet
    assert run_job(second, api_settings.database_url, 1.0) == "succeeded"
    assert {first, second} <= _chart_ids(client)
    changed = client.get("/api/v1/decision-chart", headers={"If-None-Match": tag})
    assert changed.status_code == 200 and changed.headers["etag"] != tag
    assert client.delete(f"/api/v1/analyses/{first}").status_code == 204
    ids = _chart_ids(client)
    assert first not in ids and second in ids
    assert client.get("/api/v1/decision-chart", headers={"If-None-Match": changed.headers["etag"]}
                      ).status_code == 200  # a deletion moves the tag too
    # an ended analysis's answer is served from its cached text and still reads as the same analysis
    a = client.get(f"/api/v1/analyses/{second}")
    assert a.json()["id"] == second and a.json()["status"] == "succeeded" and a.json()["result"]["steps"] == 20


def test_a_list_serves_each_ended_analysis_as_its_own_get_does(client: TestClient, api_settings: Settings) -> None:
    """The list builds an ended analysis's item once per ETag, the very text of its GET: the items equal the
    GETs (result included) before and after the texts are cached; a queued one is built afresh."""
    body = {"builtin": "synthetic-bottleneck", "steps": 20, "options": {"np": 10, "nc": 5}}
    done = client.post("/api/v1/analyses", json=body).json()["id"]
    assert run_job(done, api_settings.database_url, 1.0) == "succeeded"
    queued = client.post("/api/v1/analyses", json=body | {"peak_demand_veh_h": 6000}).json()["id"]
    first = client.get("/api/v1/analyses", params={"limit": 1000})  # builds the ended one's text
    assert first.status_code == 200 and first.headers["content-type"].startswith("application/json")
    again = client.get("/api/v1/analyses", params={"limit": 1000})  # serves it from the cache
    assert again.content == first.content
    page = again.json()
    assert {"items", "total", "limit", "offset"} == set(page) and page["limit"] == 1000
    items = {i["id"]: i for i in page["items"]}
    assert items[done] == client.get(f"/api/v1/analyses/{done}").json()
    assert items[done]["result"]["steps"] == 20
    assert items[queued] == client.get(f"/api/v1/analyses/{queued}").json() and items[queued]["status"] == "queued"
    assert page["total"] >= 2
    only = client.get("/api/v1/analyses", params={"status": "succeeded", "limit": 1, "offset": 0}).json()
    assert len(only["items"]) == 1 and only["items"][0]["status"] == "succeeded" and only["limit"] == 1
