"""Webhooks: an analysis or a sweep submitted with ``callback_url`` is POSTed there when it ends.

- When: an analysis as soon as it has ended (succeeded, failed, cancelled); a sweep once every analysis of it
  has ended. Submitting sets ``webhook_state = pending``; the dispatcher (a thread of the API process, like the
  reaper) finds pending ones that have ended and delivers them.
- What: ``{"event": "analysis.ended" | "sweep.ended", "id", "status", "url", ...}`` (an analysis's result summary
  when it succeeded, a sweep's counts).
- Signed: ``Ccong-Signature: t=<unix seconds>,v1=<hex HMAC-SHA256(secret, "<t>.<body>")>`` with the agency's
  webhook secret (``GET /api/v1/webhooks/secret``); a receiver recomputes it over the raw body and refuses an
  old ``t``. ``Ccong-Event`` and ``Ccong-Delivery`` (the delivery's id) come with it.
- Retried: a delivery that does not answer 2xx within ``TIMEOUT_S`` is tried again after 1, 2, 4, 8 ... s
  (``BACKOFF_S`` doubling), ``MAX_ATTEMPTS`` times in all; then ``webhook_state = failed``. Every attempt is a
  row of ``webhook_deliveries``, listed by ``GET /api/v1/analyses/{id}/webhooks``: its status code, or the
  outcome in fixed words (``egress.OUTCOMES``, "HTTP 503"), never the transport's error text (that would map
  the operator's network for the agency; the text goes to the operator's log).
- Aimed only outside: the URL's host is resolved at each attempt and the connection goes to the address that
  was checked (``ccong.webhooks.egress``); a refused URL or address fails the delivery at once, without a retry.
- Several API processes may run the dispatcher: each attempt is claimed by compare-and-set
  (``pending -> sending``), so one process sends it. A process that stops while sending leaves it ``sending``;
  the next start puts it back to ``pending`` (delivery is at least once: dedupe on ``Ccong-Delivery``'s event
  id ``<kind>:<id>``).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import threading
import time
from collections.abc import Callable
from datetime import datetime
from typing import Any

import httpx
from sqlalchemy.orm import Session, sessionmaker

from ccong.db import webhooks as store
from ccong.db.models import TERMINAL, Analysis, AnalysisStatus, Study, Sweep, WebhookDelivery, new_id
from ccong.webhooks import egress

log = logging.getLogger("ccong.api.webhooks")
PENDING, SENDING, DELIVERED, FAILED = "pending", "sending", "delivered", "failed"
MAX_ATTEMPTS = 5
BACKOFF_S = 1.0
TIMEOUT_S = 10.0


def signature(secret: str, timestamp: int, body: bytes) -> str:
    mac = hmac.new(secret.encode(), f"{timestamp}.".encode() + body, hashlib.sha256).hexdigest()
    return f"t={timestamp},v1={mac}"


def _iso(v: datetime | None) -> str | None:
    return v.isoformat() if v is not None else None


def _analysis_event(s: Session, a: Analysis) -> dict[str, Any]:
    body: dict[str, Any] = {"event": "analysis.ended", "id": a.id, "status": str(a.status), "label": a.label,
                            "sweep_id": a.sweep_id, "error": a.error, "finished_at": _iso(a.finished_at),
                            "url": f"/api/v1/analyses/{a.id}"}
    if a.status == AnalysisStatus.SUCCEEDED:
        body["result"] = store.result_summary(s, a.id)
    return body


def _sweep_event(s: Session, sweep: Sweep) -> dict[str, Any] | None:
    """The sweep's event once every analysis of it has ended; None before."""
    counts = store.sweep_counts(s, sweep.id)
    if not counts or any(st not in TERMINAL for st in counts):
        return None
    return {"event": "sweep.ended", "id": sweep.id, "counts": counts, "parameter": sweep.parameter,
            "values": list(sweep.values), "url": f"/api/v1/sweeps/{sweep.id}"}


def _study_event(s: Session, study: Study) -> dict[str, Any] | None:
    """The study's event once every day of it has ended; None before."""
    counts, synthetic = store.study_counts(s, study.id)
    if not counts or any(st not in TERMINAL for st in counts) or store.study_refine_open(s, study):
        return None
    return {"event": "study.ended", "id": study.id, "name": study.name, "counts": counts,
            "synthetic_days": synthetic, "url": f"/api/v1/studies/{study.id}"}


_EVENTS: dict[str, Callable[[Session, Any], dict[str, Any] | None]] = {
    "analysis": _analysis_event, "sweep": _sweep_event, "study": _study_event}


class Dispatcher:
    """Finds ended analyses and sweeps with a pending webhook and delivers them (see the module doc)."""

    def __init__(self, maker: sessionmaker[Session], policy: egress.EgressPolicy) -> None:
        self.maker = maker
        self.transport = egress.PinnedTransport(policy)  # every attempt resolves, checks and pins the host
        self.client = egress.http_client(self.transport, TIMEOUT_S)
        self._next_try: dict[tuple[str, str], float] = {}

    def resume(self) -> None:
        """At start: deliveries a stopped process was sending go back to pending (at-least-once: a receiver
        may see one twice, with the same event id)."""
        with self.maker() as s:
            store.resume(s, SENDING, PENDING)

    def run_once(self) -> int:
        """One pass; returns how many deliveries were attempted."""
        attempted = 0
        now = time.monotonic()
        for kind in store.MODELS:
            with self.maker() as s:
                ids = store.claimable(s, kind, PENDING)
            for id_ in ids:
                if self._next_try.get((kind, id_), 0.0) > now:
                    continue
                attempted += self._deliver(kind, id_)
        return attempted

    def _deliver(self, kind: str, id_: str) -> int:
        with self.maker() as s:
            row = store.get(s, kind, id_)
            if row is None or row.webhook_state != PENDING:
                return 0
            event = _EVENTS[kind](s, row)
            if event is None:
                return 0  # a sweep or study with analyses still running
            if not store.move_state(s, kind, id_, PENDING, SENDING):
                return 0
            url, agency_id = row.callback_url, row.agency_id
            attempt = 1 + store.attempts(s, kind, id_)
            secret = store.agency_secret(s, agency_id)
        body = json.dumps(event, allow_nan=False, default=str).encode()
        delivery = WebhookDelivery(id=new_id(), agency_id=agency_id, event=event["event"], url=url, attempt=attempt,
                                   analysis_id=id_ if kind == "analysis" else None,
                                   sweep_id=id_ if kind == "sweep" else None,
                                   study_id=id_ if kind == "study" else None)
        headers = {"Content-Type": "application/json", "Ccong-Event": event["event"],
                   "Ccong-Delivery": f"{kind}:{id_}", "Ccong-Attempt": str(attempt),
                   "Ccong-Signature": signature(secret, int(time.time()), body), "User-Agent": "ccong-webhooks/1"}
        detail = ""
        try:
            r = self.client.post(url, content=body, headers=headers)
            delivery.status_code, delivery.ok = r.status_code, 200 <= r.status_code < 300
            if not delivery.ok:
                delivery.error = f"HTTP {r.status_code}" if 100 <= r.status_code <= 599 else egress.PROTOCOL_ERROR
        except (egress.Refused, httpx.HTTPError) as e:
            delivery.error = egress.outcome_of(e)
            detail = f" ({e.reason})" if isinstance(e, egress.Refused) else f" ({type(e).__name__}: {e})"
        final = attempt >= MAX_ATTEMPTS or delivery.error in egress.FINAL
        state = DELIVERED if delivery.ok else (FAILED if final else PENDING)
        with self.maker() as s:
            store.record(s, delivery, kind, id_, SENDING, state)
        if state == PENDING:
            self._next_try[(kind, id_)] = time.monotonic() + BACKOFF_S * 2 ** (attempt - 1)
        else:
            self._next_try.pop((kind, id_), None)
        log.info("webhook %s %s -> %s: attempt %d, %s%s", kind, id_, url, attempt,
                 delivery.status_code if delivery.ok else delivery.error, detail)
        return 1


class WebhookThread(threading.Thread):
    def __init__(self, maker: sessionmaker[Session], policy: egress.EgressPolicy, interval_s: float = 0.5) -> None:
        super().__init__(name="ccong-webhooks", daemon=True)
        self.dispatcher = Dispatcher(maker, policy)
        self.interval_s = interval_s
        self._stop_event = threading.Event()

    def run(self) -> None:
        try:
            self.dispatcher.resume()
        except Exception:
            log.exception("could not resume webhook deliveries")
        while not self._stop_event.wait(self.interval_s):
            try:
                self.dispatcher.run_once()
            except Exception:  # the database is down for a moment: the next pass retries
                log.exception("webhook pass failed")

    def stop(self) -> None:
        self._stop_event.set()
        self.join(timeout=TIMEOUT_S + 5)
