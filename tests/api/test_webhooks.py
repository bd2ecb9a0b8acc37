"""Webhooks with a receiver on 127.0.0.1 (a real HTTP server in a thread), on real PostgreSQL: an analysis and a
sweep with callback_url are POSTed when they end, signed with the agency's secret (the receiver verifies the
HMAC over the raw body); a receiver that fails is retried with backoff until it answers 2xx; every attempt is
recorded and listed; another agency sees none of it."""

from __future__ import annotations

import hashlib
import hmac
import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest
from ccong_testkit.service import wait_for
from fastapi.testclient import TestClient

from ccong.jobs.runner import run_job
from ccong.settings import Settings

pytestmark = pytest.mark.service
SHORT = {"np": 10, "nc": 5}


class Receiver:
    def __init__(self, fail_first: int = 0) -> None:
        self.got: list[tuple[dict[str, str], bytes]] = []
        self.fail_first = fail_first
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802
                body = self.rfile.read(int(self.headers["Content-Length"]))
                receiver.got.append(({k.lower(): v for k, v in self.headers.items()}, body))
                code = 500 if len(receiver.got) <= receiver.fail_first else 204
                self.send_response(code)
                self.end_headers()

            def log_message(self, *args: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/hook"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.server.shutdown()


@pytest.fixture()
def receiver() -> Iterator[Receiver]:
    r = Receiver(fail_first=2)
    yield r
    r.close()


def verify(secret: str, headers: dict[str, str], body: bytes) -> bool:
    parts = dict(p.split("=", 1) for p in headers["ccong-signature"].split(","))
    mac = hmac.new(secret.encode(), f"{parts['t']}.".encode() + body, hashlib.sha256).hexdigest()
    return hmac.compare_digest(mac, parts["v1"])


def test_an_analysis_webhook_is_signed_retried_and_recorded(
        client: TestClient, other_client: TestClient, receiver: Receiver, api_settings: Settings) -> None:
    secret = client.get("/api/v1/webhooks/secret").json()["secret"]
    assert secret.startswith("whsec_") and client.get("/api/v1/webhooks/secret").json()["secret"] == secret
    aid = client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "steps": 20, "options": SHORT,
                                                "callback_url": receiver.url}).json()["id"]
    assert client.get(f"/api/v1/analyses/{aid}/webhooks").json() == {"state": "pending", "items": []}
    assert run_job(aid, api_settings.database_url, 1.0) == "succeeded"
    # the receiver fails twice; the third attempt (after 1 s and 2 s of backoff) is delivered
    done = wait_for(lambda: (w := client.get(f"/api/v1/analyses/{aid}/webhooks").json())["state"] == "delivered"
                    and w, 60, "the webhook to be delivered")
    assert [(d["attempt"], d["ok"], d["status_code"], d["error"]) for d in done["items"]] == [
        (1, False, 500, "HTTP 500"), (2, False, 500, "HTTP 500"), (3, True, 204, None)]
    assert len(receiver.got) == 3
    for headers, body in receiver.got:
        assert verify(secret, headers, body) and headers["ccong-event"] == "analysis.ended"
        assert headers["ccong-delivery"] == f"analysis:{aid}"
    event = json.loads(receiver.got[-1][1])
    assert event["id"] == aid and event["status"] == "succeeded" and "controllable_congestion" in event["result"]
    assert not verify("whsec_wrong", *receiver.got[-1])
    assert other_client.get(f"/api/v1/analyses/{aid}/webhooks").status_code == 404


def test_a_sweep_webhook_comes_once_every_analysis_ended(client: TestClient, receiver: Receiver) -> None:
    receiver.fail_first = 0
    secret = client.post("/api/v1/webhooks/secret/rotate").json()["secret"]
    sweep = client.post("/api/v1/sweeps", json={"builtin": "synthetic-bottleneck", "steps": 20, "values": [5000, 5200],
                                                "options": SHORT, "callback_url": receiver.url}).json()
    assert client.post(f"/api/v1/analyses/{sweep['analyses'][0]}/cancel").status_code == 200
    assert client.get(f"/api/v1/sweeps/{sweep['id']}/webhooks").json()["state"] == "pending"  # one still queued
    assert client.post(f"/api/v1/sweeps/{sweep['id']}/cancel").status_code == 200
    wait_for(lambda: client.get(f"/api/v1/sweeps/{sweep['id']}/webhooks").json()["state"] == "delivered", 30,
             "the sweep's webhook")
    assert len(receiver.got) == 1
    headers, body = receiver.got[0]
    assert verify(secret, headers, body) and json.loads(body)["counts"] == {"cancelled": 2}
    r = client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "callback_url": "ftp://x/y"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "callback_url"
