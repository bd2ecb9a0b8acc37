"""The one job function. The Celery task (``worker/celery_app.py``) and the embedded process pool
(``ccong.jobs.local``) both call :func:`run_job` with an analysis id; everything else comes from the
database. A rerun of a finished job changes nothing; a rerun of a job whose worker died runs it again
and replaces (never duplicates) its result row.

An attempt is: claim the analysis (a new run token), read its inputs, run the engine while reporting
progress, store the result. Every write after the claim goes through ``store`` with the attempt's token,
so an attempt that lost the job (the reaper presumed its worker dead and requeued it) changes nothing."""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError
from sqlalchemy.exc import SQLAlchemyError

from ccong.analysis.options import AnalysisOptions
from ccong.analysis.result import BudgetExceeded, Cancelled, Progress, arrays_from_npz
from ccong.checks import demand_warnings
from ccong.db.models import TERMINAL, AnalysisStatus
from ccong.jobs import ensemble_day, store
from ccong.jobs.figures import stored_figures, study_figures
from ccong.scenario import Scenario

if TYPE_CHECKING:
    import numpy as np

    from ccong.analysis.result import AnalysisResult

log = logging.getLogger("ccong.jobs")

#: what :func:`run_job` returns when this attempt lost the job to another attempt (nothing was written)
SUPERSEDED = "superseded"


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


@dataclass(frozen=True)
class TimeLimit:
    """The worker's own limit on a job (Celery's soft time limit): the exception it raises inside the job,
    and the reason the attempt is failed with when it does."""

    exception: type[BaseException]
    reason: str


class _Heartbeat(threading.Thread):
    """Writes the attempt's heartbeat every ``interval_s`` while the engine runs. A thread suffices even while
    one IPOPT solve runs for minutes: CasADi's wrapper releases Python's lock for the whole call (its
    ``_casadi`` module is built with SWIG's thread support), so this thread beats on time during the solve
    (measured: 115 of 118 beats of 0.1 s during an 11.8 s solve, the longest gap 0.12 s; and
    ``tests/api/test_jobs.py`` runs solves longer than a stale limit beside a reaper)."""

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


class ProgressReporter:
    """The engine's two callbacks for one attempt. ``report`` writes each window's progress to the analysis
    (and raises ``LostClaim`` when the attempt lost the job); ``should_cancel``, asked between windows, stops
    the run when a cancel was requested or the time budget ``options.max_total_s`` (counted from the claim:
    the engine's own deadline starts only with the engine) is spent."""

    def __init__(self, url: str, claim: store.Claim, started: float, budget_s: float | None) -> None:
        self.url, self.claim, self.started, self.budget_s = url, claim, started, budget_s
        self.windows_done = 0
        self.windows_total: int | None = None

    def report(self, p: Progress) -> None:
        self.windows_done, self.windows_total = p.windows_done, p.windows_total
        store.progress(self.url, self.claim, p.windows_done, p.windows_total, p.elapsed_s, p.eta_s)

    def should_cancel(self) -> bool:
        if self.budget_s is not None and time.monotonic() - self.started > self.budget_s:
            total = self.windows_total if self.windows_total is not None else "?"
            raise BudgetExceeded(
                f"the analysis ran past its time budget (options.max_total_s = {self.budget_s:g} s) after "
                f"{self.windows_done} of {total} windows; raise max_total_s (at most CCONG_MAX_ANALYSIS_S), "
                "or use shorter horizons (np, nc) or a shorter period"
            )
        return store.cancel_requested(self.url, self.claim)


class _Refused(Exception):
    """The attempt cannot start; the message says why, for the analysis's ``error``."""


@dataclass
class _Inputs:
    scenario: Scenario
    options: AnalysisOptions
    #: the observed fields of an observed scenario: they go into the result (observed panel and metrics)
    observed: dict[str, np.ndarray] | None


class _Attempt:
    """One claimed run of an analysis, as named steps; each ends the attempt through ``store`` (token-checked)."""

    def __init__(self, url: str, claim: store.Claim, beat: _Heartbeat,
                 time_limit_errors: tuple[type[BaseException], ...]) -> None:
        self.url, self.claim, self.beat = url, claim, beat
        self.time_limit_errors = time_limit_errors
        self.started = time.monotonic()

    def elapsed_s(self) -> float:
        return time.monotonic() - self.started

    def end(self, status: AnalysisStatus, error: str | None) -> str:
        """End the attempt as failed or cancelled; SUPERSEDED when another attempt owns the job now."""
        return status if store.finish(self.url, self.claim, status, error, self.elapsed_s()) else SUPERSEDED

    def run(self) -> str:
        if self.claim.study is not None:
            return self.run_study_day(self.claim.study)
        try:
            run_analysis = self.load_engine()
            inputs = self.read_inputs()
        except _Refused as e:
            return self.end(AnalysisStatus.FAILED, str(e))
        progress = ProgressReporter(self.url, self.claim, self.started, inputs.options.max_total_s)
        try:
            result = run_analysis(inputs.scenario, inputs.options, progress=progress.report,
                                  should_cancel=progress.should_cancel, observed=inputs.observed)
        except Cancelled:
            return self.end(AnalysisStatus.CANCELLED, None)
        except BudgetExceeded as e:
            return self.end(AnalysisStatus.FAILED, str(e))
        except store.LostClaim:
            log.warning("analysis %s: attempt %d lost its claim; stopping", self.claim.analysis_id, self.claim.attempt)
            return SUPERSEDED
        except self.time_limit_errors:
            raise
        except Exception as e:  # the engine refused the input or failed: a message a planner can act on
            if self.beat.lost:
                return SUPERSEDED
            msg = str(e) if isinstance(e, ValueError) else f"{type(e).__name__}: {e}"
            log.error("analysis %s failed: %s\n%s", self.claim.analysis_id, msg, traceback.format_exc())
            return self.end(AnalysisStatus.FAILED, f"the analysis failed: {msg}")
        return self.store_result(result, inputs.scenario, progress.windows_total)

    def guarded(self, work: Callable[[], Any], what: str, failed: str) -> tuple[Any, str | None]:
        """``work()``'s value and None, or None and how the job ended: cancelled, failed (the budget, or any
        error: ``failed`` and the error), superseded (the claim lost); a time limit propagates."""
        try:
            return work(), None
        except Cancelled:
            return None, self.end(AnalysisStatus.CANCELLED, None)
        except BudgetExceeded as e:
            return None, self.end(AnalysisStatus.FAILED, str(e))
        except store.LostClaim:
            return None, SUPERSEDED
        except self.time_limit_errors:
            raise
        except Exception as e:  # noqa: BLE001 - the job ends failed with why; the worker goes on
            if self.beat.lost:
                return None, SUPERSEDED
            log.error("%s %s failed: %s\n%s", what, self.claim.analysis_id, e, traceback.format_exc())
            return None, self.end(AnalysisStatus.FAILED, f"{failed}: {type(e).__name__}: {e}")

    def run_study_day(self, job: store.StudyJob) -> str:
        """A study's day: the study's per-day engine call (``ccong.study.run.compute_day``: calibrate or take
        the given parameters, the fit report and its flag, the analysis or CC 0 without congestion), its
        result stored as an analysis's, with the day's record and the scenario it ran. A member of a day's
        ensemble runs :meth:`run_study_member` instead."""
        import json
        import tempfile
        from pathlib import Path

        if job.member is not None:
            return self.run_study_member(job)

        try:
            from ccong.analysis.result import arrays_npz
            from ccong.study.fits import DayFit
            from ccong.study.run import (
                StudyOptions,
                calibration_key_of,
                compute_day,
                observed_from_bytes,
                reuses_fits,
            )
        except ImportError as e:
            return self.end(AnalysisStatus.FAILED, f"the engine could not be loaded on worker {worker_name()}: {e}")
        try:
            options = StudyOptions.from_dict(job.options)
            obs = observed_from_bytes(job.observed_npz)
        except Exception as e:  # noqa: BLE001 - stored inputs that cannot be read: the day fails, with why
            return self.end(AnalysisStatus.FAILED, f"the stored study day cannot be read ({type(e).__name__}: {e})")
        progress = ProgressReporter(self.url, self.claim, self.started, options.analysis.max_total_s)
        # the day's fit, if a run of the same day (its screen, a study under other analysis options) kept one
        key = calibration_key_of(obs, options) if reuses_fits(job.params is not None, options) else None
        try:
            stored = store.stored_fit(self.url, self.claim.agency_id, key) if key else None
        except SQLAlchemyError:  # the database is away for a moment: calibrate (the result's write retries)
            log.warning("analysis %s: could not read a kept fit; the day is calibrated", self.claim.analysis_id)
            stored = None
        fit = DayFit.stored(*stored) if stored else None

        def work() -> Any:
            with tempfile.TemporaryDirectory(prefix="ccong-study-day-") as tmp:
                params_path = None
                if job.params is not None:
                    params_path = str(Path(tmp) / "given-params.json")
                    Path(params_path).write_bytes(job.params)
                return compute_day(obs, params_path, options, Path(tmp) / "work", progress=progress.report,
                                   should_cancel=progress.should_cancel, fit=fit)

        # a failed day does not fail the study: its row says why
        day, ended = self.guarded(work, "study day", "the study day failed")
        if ended is not None:
            return ended
        result = day.result
        data, npz = result.to_dict(), result.fields_npz()
        observed = result.observed or {}
        rows = int(next(iter(observed.values())).shape[0]) if observed else 0
        outcome = store.StudyOutcome(record=json.loads(json.dumps(day.record(), default=float)),
                                     scenario=day.scenario.model_dump(mode="json"),
                                     observed_npz=arrays_npz(observed) if observed else b"", observed_rows=rows,
                                     n_segments=day.scenario.n_segments, calibration_key=key,
                                     fitted_params=day.day_fit.params if key and day.day_fit else None)
        windows = int(result.summary.get("windows") or 0)
        ok = store.store_result(self.url, self.claim, dict(result.summary), data, npz, windows, self.elapsed_s(),
                                study_figures(data, npz), study=outcome)
        return AnalysisStatus.SUCCEEDED if ok else SUPERSEDED

    def run_study_member(self, job: store.StudyJob) -> str:
        """One member of a study day's ensemble (``ccong.study.run.compute_member``: its fit, then, when it is
        kept, the day on its parameters), stored as its own analysis with its record; a member that was not
        kept ends failed with its fit row as the record and why. The day is ended by ``run_job`` after."""
        import tempfile
        from pathlib import Path

        try:
            from ccong.study.run import StudyOptions, compute_member, observed_from_bytes
        except ImportError as e:
            return self.end(AnalysisStatus.FAILED, f"the engine could not be loaded on worker {worker_name()}: {e}")
        assert job.member is not None
        try:
            options = StudyOptions.from_dict(job.options)
            obs = observed_from_bytes(job.observed_npz)
        except Exception as e:  # noqa: BLE001 - stored inputs that cannot be read: the member fails, with why
            return self.end(AnalysisStatus.FAILED, f"the stored study day cannot be read ({type(e).__name__}: {e})")
        progress = ProgressReporter(self.url, self.claim, self.started, options.analysis.max_total_s)
        member_index = job.member

        def work() -> Any:
            with tempfile.TemporaryDirectory(prefix="ccong-study-member-") as tmp:
                return compute_member(obs, options, member_index, Path(tmp), progress=progress.report,
                                      should_cancel=progress.should_cancel)

        # the member's row says why; the day goes on with the others
        member, ended = self.guarded(work, "ensemble member", f"ensemble member {job.member} failed")
        if ended is not None:
            return ended
        record = member.record()
        if member.day is None:
            row = member.row
            why = row.get("error") or ("it missed the error goals" if not row.get("meets_goals")
                                       else "it failed the stability check")
            ok = store.finish(self.url, self.claim, AnalysisStatus.FAILED,
                              f"ensemble member {job.member} ({row.get('label')}) was not kept: {why}",
                              self.elapsed_s(), record=record)
            return AnalysisStatus.FAILED if ok else SUPERSEDED
        result = member.day.result
        data, npz = result.to_dict(), result.fields_npz()
        windows = int(result.summary.get("windows") or 0)
        ok = store.store_result(self.url, self.claim, dict(result.summary), data, npz, windows, self.elapsed_s(),
                                study_figures(data, npz), record=record)
        return AnalysisStatus.SUCCEEDED if ok else SUPERSEDED

    @staticmethod
    def load_engine() -> Callable[..., AnalysisResult]:
        try:
            from ccong.analysis.engine import run_analysis  # the engine is imported only where it runs
        except ImportError as e:
            raise _Refused(f"the engine could not be loaded on worker {worker_name()}: {e}") from e
        return run_analysis

    def read_inputs(self) -> _Inputs:
        try:
            scenario = Scenario.model_validate(self.claim.scenario)
            options = AnalysisOptions.model_validate(self.claim.options)
        except ValidationError as e:
            raise _Refused(f"the stored scenario or options are invalid: {e}") from e
        try:
            observed = arrays_from_npz(self.claim.observed_npz) if self.claim.observed_npz else None
        except self.time_limit_errors:
            raise
        except Exception as e:
            raise _Refused(f"the stored observed fields of the scenario cannot be read ({e}); "
                           "upload the observed day again") from e
        return _Inputs(scenario, options, observed)

    def store_result(self, result: AnalysisResult, scenario: Scenario, windows_total: int | None) -> str:
        """Write the result, with the demand warnings the engine does not know of (``ccong.checks``)."""
        summary = dict(result.summary)
        notes = list(summary.get("warnings") or [])
        summary["warnings"] = notes + [w for w in demand_warnings(scenario) if w not in notes]
        data, npz = result.to_dict(), result.fields_npz()
        ok = store.store_result(self.url, self.claim, summary, data, npz, windows_total, self.elapsed_s(),
                                stored_figures(data, npz))
        return AnalysisStatus.SUCCEEDED if ok else SUPERSEDED


def run_job(analysis_id: str, database_url: str, heartbeat_interval_s: float = 3.0, db_retry_s: float = 60.0,
            time_limit: TimeLimit | None = None) -> str:
    """Run analysis ``analysis_id`` if it is queued; return its final status (or why nothing ran).

    Database writes are retried for ``db_retry_s`` while the database is unreachable (a restart). When the
    worker's ``time_limit`` fires during the attempt, the attempt is failed with its reason; the token
    check in ``store.finish`` keeps a stale attempt's limit from failing the attempt that owns the job now."""
    store.set_retry(db_retry_s)
    claim = store.claim(database_url, analysis_id, worker_name())
    if isinstance(claim, str):
        log.info("analysis %s not run: status %s", analysis_id, claim)
        if claim in TERMINAL:  # a member the claim failed (its attempts spent) may be its day's last
            ensemble_day.after_member(database_url, analysis_id)
        return claim
    try:
        return _run_claimed(database_url, claim, heartbeat_interval_s, time_limit)
    finally:
        if claim.study is not None and claim.study.day_analysis_id is not None:
            ensemble_day.after_member(database_url, analysis_id)


def _run_claimed(database_url: str, claim: store.Claim, heartbeat_interval_s: float,
                 time_limit: TimeLimit | None) -> str:
    analysis_id = claim.analysis_id
    time_limit_errors = (time_limit.exception,) if time_limit is not None else ()
    beat = _Heartbeat(database_url, claim, heartbeat_interval_s)
    beat.start()
    attempt = _Attempt(database_url, claim, beat, time_limit_errors)
    try:
        return attempt.run()
    except time_limit_errors:
        assert time_limit is not None
        outcome = attempt.end(AnalysisStatus.FAILED, time_limit.reason)
        log.error("analysis %s, attempt %d: the worker's time limit fired (%s)", analysis_id, claim.attempt, outcome)
        return outcome
    finally:
        beat.stop.set()
        beat.join(timeout=5)
