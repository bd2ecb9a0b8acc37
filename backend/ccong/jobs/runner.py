"""The one job function. The Celery task (``worker/celery_app.py``) and the embedded process pool
(``ccong.jobs.local``) both call :func:`run_job` with an analysis id; everything else comes from the
database. A rerun of a finished job changes nothing; a rerun of a job whose worker died runs it again
and replaces (never duplicates) its result row."""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import traceback

from pydantic import ValidationError

from ccong.db.models import CANCELLED, FAILED, SUCCEEDED
from ccong.jobs import store
from ccong.jobs.numerics import demand_warnings
from ccong.options import AnalysisOptions
from ccong.result import BudgetExceeded, Cancelled, Progress, arrays_from_npz
from ccong.scenario import Scenario

log = logging.getLogger("ccong.jobs")


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


class _Heartbeat(threading.Thread):
    """Writes the attempt's heartbeat every ``interval_s`` while the engine runs (a window may be long)."""

    def __init__(self, url: str, claim: store.Claim, interval_s: float) -> None:
        super().__init__(daemon=True, name=f"heartbeat-{claim.analysis_id[:8]}")
        self.url, self.claim, self.interval_s = url, claim, interval_s
        self.stop = threading.Event()
        self.lost = False

    def run(self) -> None:
        while not self.stop.wait(self.interval_s):
            try:
                if not store.heartbeat(self.url, self.claim):
                    self.lost = True
                    return
            except Exception:  # a DB hiccup: try again at the next beat
                log.exception("heartbeat of %s failed", self.claim.analysis_id)


def run_job(analysis_id: str, database_url: str, heartbeat_interval_s: float = 10.0, db_retry_s: float = 60.0) -> str:
    """Run analysis ``analysis_id`` if it is queued; return its final status (or why nothing ran).

    Database writes are retried for ``db_retry_s`` while the database is unreachable (a restart); the
    total budget ``options.max_total_s`` counts from the claim (the engine's own deadline starts with the
    engine) and is checked between windows."""
    store.set_retry(db_retry_s)
    claim = store.claim(database_url, analysis_id, worker_name())
    if isinstance(claim, str):
        log.info("analysis %s not run: status %s", analysis_id, claim)
        return claim
    url = database_url
    t0 = time.monotonic()
    beat = _Heartbeat(url, claim, heartbeat_interval_s)
    beat.start()
    try:
        try:
            from ccong.engine import run_analysis  # the engine is imported only where it runs
        except ImportError as e:
            store.finish(url, claim, FAILED, f"the engine could not be loaded on worker {worker_name()}: {e}")
            return FAILED
        try:
            scenario = Scenario.model_validate(claim.scenario)
            options = AnalysisOptions.model_validate(claim.options)
        except ValidationError as e:
            store.finish(url, claim, FAILED, f"the stored scenario or options are invalid: {e}")
            return FAILED
        # an observed scenario: its fields go into the result (observed panel, observed planner metrics)
        try:
            observed = arrays_from_npz(claim.observed_npz) if claim.observed_npz else None
        except Exception as e:
            store.finish(url, claim, FAILED, f"the stored observed fields of the scenario cannot be read ({e}); "
                         "upload the observed day again")
            return FAILED

        windows_total: list[int] = []
        windows_done: list[int] = [0]
        budget = options.max_total_s

        def on_progress(p: Progress) -> None:
            windows_total[:] = [p.windows_total]
            windows_done[0] = p.windows_done
            store.progress(url, claim, p.windows_done, p.windows_total, p.elapsed_s, p.eta_s)

        def should_cancel() -> bool:
            if budget is not None and time.monotonic() - t0 > budget:
                total = windows_total[0] if windows_total else "?"
                raise BudgetExceeded(
                    f"the analysis ran past its time budget (options.max_total_s = {budget:g} s) after "
                    f"{windows_done[0]} of {total} windows; raise max_total_s (at most CCONG_MAX_ANALYSIS_S), "
                    "or use shorter horizons (np, nc) or a shorter period"
                )
            return store.cancel_requested(url, claim)

        try:
            result = run_analysis(scenario, options, progress=on_progress, should_cancel=should_cancel,
                                  observed=observed)
        except Cancelled:
            store.finish(url, claim, CANCELLED, None, time.monotonic() - t0)
            return CANCELLED
        except BudgetExceeded as e:
            store.finish(url, claim, FAILED, str(e), time.monotonic() - t0)
            return FAILED
        except store.LostClaim:
            log.warning("analysis %s: attempt %d lost its claim; stopping", analysis_id, claim.attempt)
            return "superseded"
        except Exception as e:  # the engine refused the input or failed: a message a planner can act on
            if beat.lost:
                return "superseded"
            msg = f"{type(e).__name__}: {e}" if not isinstance(e, ValueError) else str(e)
            log.error("analysis %s failed: %s\n%s", analysis_id, msg, traceback.format_exc())
            store.finish(url, claim, FAILED, f"the analysis failed: {msg}", time.monotonic() - t0)
            return FAILED
        summary = dict(result.summary)
        notes = list(summary.get("warnings") or [])
        summary["warnings"] = notes + [w for w in demand_warnings(scenario) if w not in notes]
        ok = store.store_result(
            url, claim, summary, result.to_dict(), result.fields_npz(),
            windows_total[0] if windows_total else None, time.monotonic() - t0,
        )
        return SUCCEEDED if ok else "superseded"
    finally:
        beat.stop.set()
        beat.join(timeout=5)
