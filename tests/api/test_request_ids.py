"""Every answer carries X-Request-ID (the caller's when it sent a sane one), and the service's log lines of
the request name it: the access line, and any line logged while the request is handled."""

from __future__ import annotations

import logging

import pytest
from fastapi.testclient import TestClient

pytestmark = pytest.mark.service


def test_request_ids_on_answers_and_log_lines(client: TestClient, anonymous: TestClient,
                                              caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO):
        r = client.get("/api/v1/corridors", headers={"X-Request-ID": "trace-42"})
        assert r.headers["x-request-id"] == "trace-42"
        timing = r.headers["server-timing"]  # the service's own time, W3C Server-Timing
        assert timing.startswith("app;dur=") and float(timing.split("=", 1)[1]) >= 0.0
        generated = client.get("/api/v1/nope").headers["x-request-id"]  # a 404 too
        assert len(generated) == 32
        assert anonymous.get("/api/v1/corridors").headers["x-request-id"]  # and a 401
        odd = client.get("/healthz", headers={"X-Request-ID": "bad id with spaces"}).headers["x-request-id"]
        assert odd != "bad id with spaces"
        logging.getLogger("ccong.api").info("outside a request")
    lines = [rec.getMessage() for rec in caplog.records if rec.name == "ccong.api.access"]
    assert any("request_id=trace-42" in line and "/api/v1/corridors" in line for line in lines), lines
    assert any(f"request_id={generated}" in line for line in lines), lines
    outside = [rec for rec in caplog.records if rec.getMessage().startswith("outside a request")]
    assert outside and outside[0].request_id == "-" and "request_id=" not in outside[0].getMessage()
