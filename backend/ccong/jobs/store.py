"""Database operations of a job, addressed by analysis id (not agency-scoped: a job acts for the agency
that owns its analysis row). Every write of an attempt is conditional on its ``run_token``, so an
attempt that lost its claim (its worker was presumed dead and the job requeued) changes nothing."""

from __future__ import annotations

import functools
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, ParamSpec, TypeVar

from sqlalchemy import delete, exists, func, select, update
from sqlalchemy.engine import CursorResult
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError
from sqlalchemy.orm import Session
from sqlalchemy.sql.elements import ColumnElement

from ccong.db.models import (
    Analysis,
    AnalysisFigureRow,
    AnalysisResultRow,
    AnalysisStatus,
    ScenarioObserved,
    ScenarioRow,
    StudyDayInput,
    StudyDayMember,
    new_id,
    utcnow,
)
from ccong.db.session import session_scope

log = logging.getLogger("ccong.jobs.store")
P = ParamSpec("P")
R = TypeVar("R")
_retry = {"seconds": 60.0}


def set_retry(seconds: float) -> None:
    """How long the job's writes retry while the database is unreachable (per process)."""
    _retry["seconds"] = max(0.0, float(seconds))


def _transient(e: BaseException) -> bool:
    if isinstance(e, OperationalError | InterfaceError):
        return True
    return isinstance(e, DBAPIError) and bool(e.connection_invalidated)


def retrying(fn: Callable[P, R]) -> Callable[P, R]:
    """Retry ``fn`` (one transaction) with backoff while the database is unreachable, for at most the
    configured seconds; every operation here is a compare-and-set, so a retry after a commit whose
    answer was lost changes nothing twice."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        deadline = time.monotonic() + _retry["seconds"]
        delay = 0.2
        while True:
            try:
                return fn(*args, **kwargs)
            except Exception as e:
                if not _transient(e) or time.monotonic() + delay > deadline:
                    raise
                log.warning("database unavailable in %s (%s: %s); retrying in %.1f s", fn.__name__,
                            type(e).__name__, str(e).splitlines()[0][:200], delay)
                time.sleep(delay)
                delay = min(delay * 2, 5.0)

    return wrapper


class LostClaim(Exception):
    """This attempt no longer owns the analysis (it was requeued or finished elsewhere)."""


@dataclass
class Claim:
    analysis_id: str
    agency_id: str
    token: str
    attempt: int
    scenario: dict[str, Any]
    options: dict[str, Any]
    #: the observed fields of an observed scenario (``ccong.analysis.result.arrays_npz``), else None
    observed_npz: bytes | None = None
    #: a study's day: what its job reads (``StudyDayInput``), else None
    study: StudyJob | None = None


@dataclass
class StudyJob:
    """The inputs of a study day's job: the day's fields (``ccong.study.run.observed_bytes``), its given
    parameter file (None: the job calibrates) and the study's options (``StudyOptions.as_dict()``)."""

    observed_npz: bytes
    params: bytes | None
    options: dict[str, Any]
    #: a member of a day's ensemble (``StudyDayMember``): its index, and the day's analysis it is one fit of
    member: int | None = None
    day_analysis_id: str | None = None


@dataclass
class StudyOutcome:
    """What a study day's job writes besides the result: the day's record (calibration, fit), the scenario
    it ran (the calibrated one replaces the stored body) and its observed fields over the segments."""

    record: dict[str, Any]
    scenario: dict[str, Any]
    observed_npz: bytes
    observed_rows: int
    n_segments: int
    #: the day's calibrated fit (``ccong.study.fits``), kept for the next run of the same day, and its key
    calibration_key: str | None = None
    fitted_params: bytes | None = None


def _rowcount(res: Any) -> int:
    assert isinstance(res, CursorResult)
    return int(res.rowcount)


def _owned_by(c: Claim) -> tuple[ColumnElement[bool], ...]:
    """The rows attempt ``c`` still owns: its analysis, running with its token."""
    return Analysis.id == c.analysis_id, Analysis.run_token == c.token, Analysis.status == AnalysisStatus.RUNNING


@retrying
def claim(url: str, analysis_id: str, worker: str) -> Claim | str:
    """Move a queued analysis to running for this attempt; else return its status (nothing to do)."""
    token = new_id()
    now = utcnow()
    with session_scope(url) as s:
        res = s.execute(
            update(Analysis)
            .where(Analysis.id == analysis_id, Analysis.status == AnalysisStatus.QUEUED,
                   Analysis.attempts < Analysis.max_attempts)
            .values(
                status=AnalysisStatus.RUNNING,
                attempts=Analysis.attempts + 1,
                run_token=token,
                worker=worker[:200],
                started_at=now,
                heartbeat_at=now,
                windows_done=0,
                eta_s=None,
                elapsed_s=None,
                error=None,
            )
        )
        if _rowcount(res) == 1:
            row = s.execute(
                select(Analysis.agency_id, Analysis.attempts, ScenarioRow.body, Analysis.options,
                       ScenarioObserved.fields_npz)
                .join(ScenarioRow, ScenarioRow.id == Analysis.scenario_id)
                .outerjoin(ScenarioObserved, ScenarioObserved.scenario_id == ScenarioRow.id)
                .where(Analysis.id == analysis_id)
            ).one()
            study = s.execute(select(StudyDayInput.observed_npz, StudyDayInput.params, StudyDayInput.options)
                              .where(StudyDayInput.analysis_id == analysis_id)).one_or_none()
            member = s.execute(select(StudyDayMember.member, StudyDayMember.day_analysis_id)
                               .where(StudyDayMember.analysis_id == analysis_id)).one_or_none()
            job = (StudyJob(study[0], study[1], study[2], *(member or (None, None))) if study is not None
                   else None)
            return Claim(analysis_id, row[0], token, int(row[1]), row[2], row[3], row[4], job)
        a = s.get(Analysis, analysis_id)
        if a is None:
            return "missing"
        if a.status != AnalysisStatus.QUEUED:
            return a.status
        # queued with its attempts spent: fail it, unless it changed since (a cancel, say)
        res = s.execute(
            update(Analysis)
            .where(Analysis.id == analysis_id, Analysis.status == AnalysisStatus.QUEUED,
                   Analysis.attempts >= Analysis.max_attempts)
            .values(status=AnalysisStatus.FAILED, finished_at=now,
                    error=func.coalesce(Analysis.error, "")
                    + f" Gave up after {a.attempts} attempts (max_attempts = {a.max_attempts}).")
        )
        if _rowcount(res) == 1:
            return AnalysisStatus.FAILED
        return str(s.scalar(select(Analysis.status).where(Analysis.id == analysis_id)))


@retrying
def progress(url: str, c: Claim, windows_done: int, windows_total: int, elapsed_s: float, eta_s: float | None) -> None:
    with session_scope(url) as s:
        res = s.execute(
            update(Analysis)
            .where(*_owned_by(c))
            .values(
                windows_done=windows_done,
                windows_total=windows_total,
                elapsed_s=elapsed_s,
                eta_s=eta_s,
                heartbeat_at=utcnow(),
            )
        )
        if _rowcount(res) != 1:
            raise LostClaim(c.analysis_id)


@retrying
def heartbeat(url: str, c: Claim) -> bool:
    with session_scope(url) as s:
        res = s.execute(
            update(Analysis)
            .where(*_owned_by(c))
            .values(heartbeat_at=utcnow())
        )
        return _rowcount(res) == 1


@retrying
def cancel_requested(url: str, c: Claim) -> bool:
    """True when a cancel was requested; raises :class:`LostClaim` when this attempt lost the job."""
    with session_scope(url) as s:
        row = s.execute(
            select(Analysis.cancel_requested, Analysis.run_token, Analysis.status).where(Analysis.id == c.analysis_id)
        ).one_or_none()
    if row is None or row[1] != c.token or row[2] != AnalysisStatus.RUNNING:
        raise LostClaim(c.analysis_id)
    return bool(row[0])


@retrying
def finish(url: str, c: Claim, status: str, error: str | None = None, elapsed_s: float | None = None,
           record: dict[str, Any] | None = None) -> bool:
    """End this attempt as ``failed`` or ``cancelled`` (no result row); False when it no longer owns the job.
    ``record``: the study job's record, kept with the end (an ensemble member that was not kept: its fit row)."""
    assert status in (AnalysisStatus.FAILED, AnalysisStatus.CANCELLED)
    with session_scope(url) as s:
        if record is not None:
            s.execute(update(StudyDayInput).where(StudyDayInput.analysis_id == c.analysis_id,
                                                  exists().where(*_owned_by(c)))
                      .values(record=finite_json(record)))
        values: dict[str, Any] = {"status": status, "error": error, "finished_at": utcnow(), "eta_s": None}
        if elapsed_s is not None:
            values["elapsed_s"] = elapsed_s
        res = s.execute(
            update(Analysis)
            .where(*_owned_by(c))
            .values(**values)
        )
        return _rowcount(res) == 1


def finite_json(obj: Any) -> Any:
    """``obj`` with every non-finite float (a window attempt whose plan diverged has TTS inf) as None:
    PostgreSQL's JSON refuses NaN and Infinity, and so does a strict JSON reader of the API's answers."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_json(v) for v in obj]
    return obj


@retrying
def store_result(url: str, c: Claim, summary: dict[str, Any], data: dict[str, Any], npz: bytes,
                 windows_total: int | None, elapsed_s: float | None,
                 figures: dict[tuple[str, str], bytes] | None = None, study: StudyOutcome | None = None,
                 record: dict[str, Any] | None = None) -> bool:
    """Write the result and its ``figures`` ((name, units) -> plotly JSON) and mark the analysis succeeded,
    in one transaction. A rerun replaces the rows (unique ``analysis_id``), so the database ends in the same
    state; a stale attempt writes nothing. ``study``: a study day's outcome; ``record``: a study job's record
    alone (an ensemble member's: its fit row and its day, ``ccong.study.run.ComputedMember.record``)."""
    summary, data = finite_json(summary), finite_json(data)
    with session_scope(url) as s:
        res = s.execute(
            update(Analysis)
            .where(*_owned_by(c))
            .values(
                status=AnalysisStatus.SUCCEEDED,
                error=None,
                finished_at=utcnow(),
                eta_s=0.0,
                windows_done=windows_total if windows_total is not None else Analysis.windows_done,
                windows_total=windows_total if windows_total is not None else Analysis.windows_total,
                elapsed_s=elapsed_s,
            )
        )
        if _rowcount(res) != 1:
            s.rollback()
            # a retry after a commit whose answer was lost: the attempt's result is there already
            done = s.execute(
                select(func.count()).select_from(AnalysisResultRow)
                .join(Analysis, Analysis.id == AnalysisResultRow.analysis_id)
                .where(Analysis.id == c.analysis_id, Analysis.run_token == c.token, Analysis.status == AnalysisStatus.SUCCEEDED)
            ).scalar()
            return bool(done)
        s.execute(delete(AnalysisResultRow).where(AnalysisResultRow.analysis_id == c.analysis_id))
        s.execute(delete(AnalysisFigureRow).where(AnalysisFigureRow.analysis_id == c.analysis_id))
        s.add(AnalysisResultRow(analysis_id=c.analysis_id, agency_id=c.agency_id, summary=summary, data=data,
                                fields_npz=npz))
        for (name, units), body in (figures or {}).items():
            s.add(AnalysisFigureRow(analysis_id=c.analysis_id, agency_id=c.agency_id, name=name, units=units,
                                    body=body))
        if study is not None:
            _store_study_day(s, c, study)
        elif record is not None:
            s.execute(update(StudyDayInput).where(StudyDayInput.analysis_id == c.analysis_id)
                      .values(record=finite_json(record)))
    return True


def _store_study_day(s: Session, c: Claim, study: StudyOutcome) -> None:
    """A study day's record, its scenario as run (calibrated) and its observed fields, in the result's
    transaction."""
    s.execute(update(StudyDayInput).where(StudyDayInput.analysis_id == c.analysis_id)
              .values(record=finite_json(study.record), calibration_key=study.calibration_key,
                      fitted_params=study.fitted_params))
    scenario_id = s.scalar(select(Analysis.scenario_id).where(Analysis.id == c.analysis_id))
    s.execute(update(ScenarioRow).where(ScenarioRow.id == scenario_id)
              .values(body=study.scenario, name=str(study.scenario.get("name", "study day"))[:200]))
    s.execute(delete(ScenarioObserved).where(ScenarioObserved.scenario_id == scenario_id))
    s.add(ScenarioObserved(scenario_id=scenario_id, agency_id=c.agency_id, steps=study.observed_rows,
                           n_segments=study.n_segments, fields_npz=study.observed_npz, meta={"study_day": True}))


@retrying
def stored_fit(url: str, agency_id: str, calibration_key: str) -> tuple[bytes, dict[str, Any]] | None:
    """A fit the agency's studies computed for a day with this calibration key (``ccong.study.fits``): its
    parameter file and calibration record; None when no day of the agency has one."""
    with session_scope(url) as s:
        row = s.execute(select(StudyDayInput.fitted_params, StudyDayInput.record)
                        .where(StudyDayInput.agency_id == agency_id, StudyDayInput.calibration_key == calibration_key,
                               StudyDayInput.fitted_params.is_not(None))
                        .order_by(StudyDayInput.created_at).limit(1)).one_or_none()
    if row is None or row[0] is None:
        return None
    return bytes(row[0]), dict((row[1] or {}).get("calibration") or {})


def fail_unsent(s: Session, analysis_id: str, error: str) -> bool:
    """CAS in the caller's session (the API's, which created the row): fail a queued analysis whose job
    could not be sent. False when it is queued no more: the message got through after all and a worker
    claimed it, so the failure to send is not the analysis's."""
    res = s.execute(
        update(Analysis)
        .where(Analysis.id == analysis_id, Analysis.status == AnalysisStatus.QUEUED)
        .values(status=AnalysisStatus.FAILED, finished_at=utcnow(), error=error)
    )
    return _rowcount(res) == 1


# ---- reaper queries ----

@dataclass(frozen=True)
class RunningAttempt:
    """A running attempt as the reaper (and the embedded pool's stop) sees it."""

    analysis_id: str
    token: str | None
    attempts: int
    max_attempts: int
    cancel_requested: bool
    heartbeat_at: datetime | None
    worker: str | None = None  # host:pid of the process that claimed it


_RUNNING_COLUMNS = (Analysis.id, Analysis.run_token, Analysis.attempts, Analysis.max_attempts,
                    Analysis.cancel_requested, Analysis.heartbeat_at, Analysis.worker)


def _running(row: Any) -> RunningAttempt:
    return RunningAttempt(row[0], row[1], int(row[2]), int(row[3]), bool(row[4]), row[5], row[6])


#: a study day whose ensemble runs as member jobs: ``running`` with no attempt of its own (no worker, no
#: heartbeat) until its last member ends (``ccong.jobs.ensemble_day``)
HAS_MEMBERS = exists().where(StudyDayMember.day_analysis_id == Analysis.id)


def running_attempts(url: str) -> list[RunningAttempt]:
    """Every running attempt (one per busy worker process) with its last heartbeat; a study day waiting for its
    ensemble's member jobs is no attempt (its members are)."""
    with session_scope(url) as s:
        rows = s.execute(select(*_RUNNING_COLUMNS).where(Analysis.status == AnalysisStatus.RUNNING,
                                                         ~HAS_MEMBERS)).all()
    return [_running(r) for r in rows]


def running_attempt(url: str, analysis_id: str) -> RunningAttempt | None:
    """The running attempt of one analysis, or None when it is not running."""
    with session_scope(url) as s:
        row = s.execute(select(*_RUNNING_COLUMNS).where(Analysis.id == analysis_id,
                                                        Analysis.status == AnalysisStatus.RUNNING)).one_or_none()
    return None if row is None else _running(row)


def after_lost_attempt(attempt: RunningAttempt, why: str, may_fail: bool = True) -> tuple[AnalysisStatus, str]:
    """The one policy for a running attempt whose process is gone (a worker the reaper found silent, a pool
    process the stopping service ended): the status :func:`release_stale` moves it to, and the reason
    recorded. Cancelled when a cancel was requested; else queued again while attempts are left, failed
    once ``max_attempts`` were spent. ``may_fail=False`` (the service stopped its own pool: not the job's
    fault) queues it whatever it spent; the claim at the next start fails it if none is left."""
    a, m = attempt.attempts, attempt.max_attempts
    if attempt.cancel_requested:
        return AnalysisStatus.CANCELLED, f"cancelled; {why}"
    if not may_fail:
        return AnalysisStatus.QUEUED, (f"attempt {a} of {m} was lost: {why}; requeued: it runs again when the "
                                       "service starts")
    if a < m:
        return AnalysisStatus.QUEUED, f"attempt {a} of {m} was lost: {why}; requeued"
    return AnalysisStatus.FAILED, (f"worker lost: {why} on attempt {a} of {m}; giving up. "
                                   "Resubmit the analysis, or raise CCONG_MAX_ATTEMPTS if workers are restarted often")


def release_stale(url: str, analysis_id: str, token: str | None, status: AnalysisStatus, error: str) -> bool:
    """CAS: move a stale running attempt to ``status`` (queued/failed/cancelled) unless someone else did."""
    values: dict[str, Any] = {"status": status, "error": error, "run_token": None, "eta_s": None}
    if status != AnalysisStatus.QUEUED:
        values["finished_at"] = utcnow()
    else:
        values["enqueued_at"] = utcnow()
    with session_scope(url) as s:
        cond = [Analysis.id == analysis_id, Analysis.status == AnalysisStatus.RUNNING]
        cond.append(Analysis.run_token == token if token is not None else Analysis.run_token.is_(None))
        res = s.execute(update(Analysis).where(*cond).values(**values))
        return _rowcount(res) == 1


def queued_ids(url: str) -> list[str]:
    with session_scope(url) as s:
        return list(s.scalars(select(Analysis.id).where(Analysis.status == AnalysisStatus.QUEUED).order_by(Analysis.created_at)))


# ---- reconciler queries: queued analyses whose message was lost ----

def queued_before(url: str, older_than_s: float) -> list[str]:
    """Queued analyses whose message was last sent more than ``older_than_s`` ago."""
    cutoff = utcnow() - timedelta(seconds=older_than_s)
    with session_scope(url) as s:
        return list(s.scalars(
            select(Analysis.id)
            .where(Analysis.status == AnalysisStatus.QUEUED, (Analysis.enqueued_at < cutoff) | Analysis.enqueued_at.is_(None))
            .order_by(Analysis.created_at)
            .limit(1000)
        ))


def mark_resent(url: str, analysis_id: str, older_than_s: float) -> bool:
    """CAS: stamp a new send time unless another reconciler (or a send) did it first."""
    cutoff = utcnow() - timedelta(seconds=older_than_s)
    with session_scope(url) as s:
        res = s.execute(
            update(Analysis)
            .where(Analysis.id == analysis_id, Analysis.status == AnalysisStatus.QUEUED,
                   (Analysis.enqueued_at < cutoff) | Analysis.enqueued_at.is_(None))
            .values(enqueued_at=utcnow())
        )
        return _rowcount(res) == 1
