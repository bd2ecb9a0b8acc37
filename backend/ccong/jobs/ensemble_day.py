"""A study day's calibration ensemble as separate jobs (issue 29): with ``options.ensemble`` K above 1 the API
makes the day's analysis (the one its :class:`~ccong.db.models.StudyDayRow` links) and K member analyses, one
job each (``ccong.study.run.compute_member``: calibrate member i, then its MPC). The day's analysis runs no
job: it is ``running`` from its creation and ends here once the last of its members has ended.

:func:`decide` says how: cancelled when a cancel was asked for (of the day or of a member); failed when no
member was kept (the one-process ensemble's message); else succeeded with the first kept member's result,
record, figures and scenario, and ``controllable_congestion_range`` over the kept members' CC: the row
``ccong.study.run.compute_day`` writes for the same day in one process. A day is ended when a member job ends
(``ccong.jobs.runner.run_job``), by the reaper's passes (a member ended by the reaper, a claim or a cancel) and
by the API's cancel (``combine=False``: a day whose members succeeded is combined by a worker or the reaper, which
build its figures). The end is one transaction on the day's locked row (``ccong.db.ensemble_days.end_day``)."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from typing import Any

from sqlalchemy.orm import Session

from ccong.db import ensemble_days
from ccong.db.ensemble_days import CombinedDay, DayEnd, MemberState, StoredResult
from ccong.db.models import AnalysisStatus
from ccong.db.session import session_scope

log = logging.getLogger("ccong.jobs.ensemble_day")


def kept_members(members: list[MemberState]) -> list[MemberState]:
    """The members that succeeded with a kept fit (a member that was not kept ends failed)."""
    return [m for m in members if m.status == AnalysisStatus.SUCCEEDED
            and ((m.record or {}).get("member_row") or {}).get("kept")]


def decide(cancel_requested: bool, members: list[MemberState], result_of: Callable[[str], StoredResult],
           combine: bool = True) -> DayEnd | None:
    """The end of a day whose members have all ended (None: a combine left to a worker, ``combine=False``)."""
    from ccong.study.run import no_member_kept

    kept = kept_members(members)
    if cancel_requested or any(m.status == AnalysisStatus.CANCELLED for m in members):
        return DayEnd(AnalysisStatus.CANCELLED, None)
    if not kept:
        why = "; ".join(f"member {m.member}: {m.error or 'not kept'}" for m in members)
        return DayEnd(AnalysisStatus.FAILED, f"the study day failed: {no_member_kept(len(members))} ({why})"[:4000])
    if not combine:
        return None
    return DayEnd(AnalysisStatus.SUCCEEDED, None, combined(members, kept, result_of(kept[0].analysis_id)))


def combined(members: list[MemberState], kept: list[MemberState], first: StoredResult) -> CombinedDay:
    """The day's result from its members': the first kept member's analysis, with the range over the kept ones
    and every member's fit row, as a one-process day (``compute_day`` with the ensemble) records it."""
    from ccong.analysis.ensemble_run import cc_range
    from ccong.analysis.result import AnalysisResult, arrays_npz
    from ccong.jobs.figures import study_figures
    from ccong.jobs.store import finite_json
    from ccong.study.run import ensemble_calibration, range_member

    record = kept[0].record
    assert record is not None
    rows = [m.record["member_row"] if m.record and m.record.get("member_row")
            else {"member": m.member, "error": m.error, "meets_goals": False, "stable": False, "kept": False}
            for m in members]
    band = cc_range([range_member(m.member, m.record["member_row"], float(m.record["summary"]["controllable_congestion"]))
                     for m in kept if m.record is not None])
    fits_s = sum(float(r.get("wall_s") or 0.0) for r in rows)

    def clean(x: Any) -> Any:
        return finite_json(json.loads(json.dumps(x, default=float)))

    data = clean({**first.data, "summary": {**first.data["summary"], "controllable_congestion_range": band}})
    summary = clean({**first.summary, "controllable_congestion_range": band})
    day_record = clean({"format": record["format"], "fit": record["fit"], "summary": data["summary"],
                        "calibration": ensemble_calibration(len(members), rows, [m.member for m in kept], fits_s),
                        "wall_s": fits_s + sum(float((m.record or {}).get("wall_s") or 0.0) for m in kept)})
    observed = AnalysisResult.from_stored(data, first.fields_npz).observed or {}
    return CombinedDay(
        summary=summary, data=data, fields_npz=first.fields_npz, record=day_record, scenario=record["scenario"],
        windows=int(summary.get("windows") or 0), figures=study_figures(data, first.fields_npz),
        observed_npz=arrays_npz(observed) if observed else None,
        observed_rows=int(next(iter(observed.values())).shape[0]) if observed else 0)


def finish_day_in(s: Session, day_id: str, combine: bool = True) -> str | None:
    """End the day ``day_id`` in the session ``s`` once every member has ended; its new status, or None."""
    return ensemble_days.end_day(s, day_id, lambda cancel, members, result_of: decide(cancel, members, result_of,
                                                                                        combine))


def finish_day(url: str, day_id: str, combine: bool = True) -> str | None:
    """:func:`finish_day_in` in a transaction of its own."""
    with session_scope(url) as s:
        return finish_day_in(s, day_id, combine)


def after_member(url: str, analysis_id: str) -> str | None:
    """When ``analysis_id`` is an ensemble member whose job just ended: end its day if it was the last."""
    try:
        with session_scope(url) as s:
            day_id = ensemble_days.day_of_member(s, analysis_id)
        return finish_day(url, day_id) if day_id is not None else None
    except Exception:  # the reaper's next pass ends the day; the member's own end stands
        log.exception("the study day of ensemble member %s could not be ended; the reaper tries again", analysis_id)
        return None


def finish_ready_days(url: str) -> list[tuple[str, str]]:
    """Every running day whose members have all ended, ended (the reaper's pass): (day id, status)."""
    with session_scope(url) as s:
        ids = ensemble_days.waiting_days(s)
    out = []
    for day_id in ids:
        status = finish_day(url, day_id)
        if status is not None:
            log.info("study day %s ended %s with its ensemble's last member", day_id, status)
            out.append((day_id, status))
    return out
