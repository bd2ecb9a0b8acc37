"""One large upload does not stall the others: its parsing runs off the event loop, and a table with too many
rows is refused before it is parsed. The app runs in a real uvicorn server (one event loop, as in production);
/healthz is timed while the upload is processed. The test compares the two durations with each other (a
health check must take a small part of the upload's time), never with a fixed number of seconds."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import uvicorn
from ccong_testkit.service import free_port, wait_for

from ccong.api.app import create_app
from ccong.db.repo import Agencies
from ccong.db.session import session_scope
from ccong.settings import Settings

pytestmark = pytest.mark.service
STEPS = 100_000  # the largest scenario the settings allow: a few MB of JSON to parse and validate


@pytest.fixture()
def server(api_settings: Settings) -> Iterator[tuple[str, str]]:
    settings = api_settings.model_copy(update={"max_steps": STEPS})
    app = create_app(settings)
    with session_scope(settings.database_url) as s:
        _, key = Agencies(s).create(f"stall-{uuid.uuid4().hex[:8]}")
    port = free_port()
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{port}"
    wait_for(lambda: srv.started, 30, "uvicorn start")
    yield base, key
    srv.should_exit = True
    thread.join(30)


def _time_health_during(base: str, upload: threading.Thread) -> list[float]:
    latencies = []
    with httpx.Client(base_url=base, timeout=120) as c:
        while upload.is_alive():
            t0 = time.perf_counter()
            assert c.get("/healthz").status_code == 200
            latencies.append(time.perf_counter() - t0)
            time.sleep(0.02)
    return latencies


def test_healthz_stays_fast_while_large_tables_are_parsed(server: tuple[str, str]) -> None:
    base, key = server
    examples = Path(__file__).resolve().parents[2] / "examples"
    segs = (examples / "corridor-segments.csv").read_bytes()
    header = (examples / "corridor-series.csv").read_text().splitlines()[:2]
    series = "\n".join(header + [f"{10 * i},{3000 + i % 7},20,300,0.05" for i in range(STEPS)]).encode()
    out: dict[str, float | int] = {}

    def post() -> None:
        t0 = time.perf_counter()
        r = httpx.post(f"{base}/api/v1/corridors", timeout=300, headers={"Authorization": f"Bearer {key}"},
                       files={"file": ("segs.csv", segs, "text/csv"), "series": ("series.csv", series, "text/csv")})
        out.update(status=r.status_code, seconds=time.perf_counter() - t0, text=len(r.text))

    upload = threading.Thread(target=post)
    upload.start()
    latencies = _time_health_during(base, upload)
    upload.join()
    print(f"upload of a {STEPS}-step series ({len(series) / 1e6:.1f} MB): {out['seconds']:.2f} s ({out['status']}); "
          f"/healthz meanwhile: {len(latencies)} answers, max {max(latencies) * 1000:.0f} ms")
    assert out["status"] == 201, out
    assert len(latencies) >= 3, latencies
    assert max(latencies) < float(out["seconds"]) / 4, (latencies, out)


def test_a_500k_row_segment_table_is_refused_without_parsing(server: tuple[str, str]) -> None:
    base, key = server
    segs = (Path(__file__).resolve().parents[2] / "examples" / "corridor-segments.csv").read_text().splitlines()
    table = ("\n".join(segs[:2] + [segs[-1]] * 500_000)).encode()
    r = httpx.post(f"{base}/api/v1/corridors", files={"file": ("segs.csv", table, "text/csv")}, timeout=300,
                   headers={"Authorization": f"Bearer {key}"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "segments", r.text[:500]
    # known too long from its first 64 kB, not counted to the end of its 15 MB
    assert "segs.csv has more than 205 lines" in r.json()["message"] and "CCONG_MAX_SEGMENTS" in r.json()["message"]
