"""The SQL of a study day whose calibration ensemble runs as member jobs (issue 29, table ``study_day_members``):
which day a member belongs to, which days wait for their members, and a day's end in one locked transaction.
What the end is (cancelled, failed, or the members' combined result) is decided by ``ccong.jobs.ensemble_day``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session

from ccong.db.models import (
    TERMINAL,
    Analysis,
    AnalysisFigureRow,
    AnalysisResultRow,
    AnalysisStatus,
    ScenarioObserved,
    ScenarioRow,
    StudyDayInput,
    StudyDayMember,
    utcnow,
)


@dataclass(frozen=True)
class MemberState:
    """One member's analysis as its day's end reads it."""

    member: int
    analysis_id: str
    status: str
    error: str | None
    cancel_requested: bool
    #: its record (``ccong.study.run.ComputedMember.record``; None before its job stored one)
    record: dict[str, Any] | None
    elapsed_s: float | None


@dataclass(frozen=True)
class StoredResult:
    """A member's stored result row."""

    summary: dict[str, Any]
    data: dict[str, Any]
    fields_npz: bytes


@dataclass
class CombinedDay:
    """What a day whose members succeeded stores as its own: its result, figures, record, the scenario it ran
    and its observed fields over the segments (as a one-process study day's job stores them)."""

    summary: dict[str, Any]
    data: dict[str, Any]
    fields_npz: bytes
    record: dict[str, Any]
    scenario: dict[str, Any]
    windows: int
    figures: dict[tuple[str, str], bytes] = field(default_factory=dict)
    observed_npz: bytes | None = None
    observed_rows: int = 0


@dataclass
class DayEnd:
    status: AnalysisStatus
    error: str | None
    combined: CombinedDay | None = None


#: (the day's cancel_requested, its members, a member's stored result by analysis id) -> the end, or None
Decide = Callable[[bool, list[MemberState], Callable[[str], StoredResult]], DayEnd | None]


def day_of_member(s: Session, analysis_id: str) -> str | None:
    """The day's analysis of which ``analysis_id`` is an ensemble member (None: it is none)."""
    return s.scalar(select(StudyDayMember.day_analysis_id).where(StudyDayMember.analysis_id == analysis_id))


def waiting_days(s: Session) -> list[str]:
    """Every day that is running with ensemble members (it ends when they have all ended)."""
    return list(s.scalars(select(Analysis.id).where(
        Analysis.status == AnalysisStatus.RUNNING,
        select(StudyDayMember.id).where(StudyDayMember.day_analysis_id == Analysis.id).exists())))


def _result_of(s: Session, analysis_id: str) -> StoredResult:
    row = s.execute(select(AnalysisResultRow).where(AnalysisResultRow.analysis_id == analysis_id)).scalar_one()
    return StoredResult(row.summary, row.data, row.fields_npz)


def end_day(s: Session, day_id: str, decide: Decide) -> str | None:
    """End the running day ``day_id`` as ``decide`` says once every member has ended, in the caller's
    transaction with the day's row locked (PostgreSQL: two members ending at once end it once); the new status,
    or None (a member still queued or running, the day not running, or ``decide`` left it)."""
    day = s.execute(select(Analysis).where(Analysis.id == day_id, Analysis.status == AnalysisStatus.RUNNING)
                    .with_for_update()).scalar_one_or_none()
    if day is None:
        return None
    rows = s.execute(
        select(StudyDayMember.member, Analysis.id, Analysis.status, Analysis.error, Analysis.cancel_requested,
               StudyDayInput.record, Analysis.elapsed_s)
        .join(Analysis, Analysis.id == StudyDayMember.analysis_id)
        .outerjoin(StudyDayInput, StudyDayInput.analysis_id == Analysis.id)
        .where(StudyDayMember.day_analysis_id == day_id).order_by(StudyDayMember.member)).all()
    members = [MemberState(int(r[0]), r[1], str(r[2]), r[3], bool(r[4]), r[5], r[6]) for r in rows]
    if not members or any(m.status not in TERMINAL for m in members):
        return None
    end = decide(bool(day.cancel_requested), members, lambda aid: _result_of(s, aid))
    if end is None:
        return None
    values: dict[str, Any] = {"status": end.status, "error": end.error, "finished_at": utcnow(), "eta_s": None,
                              "elapsed_s": sum(float(m.elapsed_s or 0.0) for m in members)}
    if end.combined is not None:
        _store_combined(s, day, end.combined)
        values.update(eta_s=0.0, windows_done=end.combined.windows, windows_total=end.combined.windows)
    res = s.execute(update(Analysis).where(Analysis.id == day_id, Analysis.status == AnalysisStatus.RUNNING)
                    .values(**values))
    if not getattr(res, "rowcount", 0):
        s.rollback()
        return None
    return str(end.status)


def _store_combined(s: Session, day: Analysis, c: CombinedDay) -> None:
    s.execute(delete(AnalysisResultRow).where(AnalysisResultRow.analysis_id == day.id))
    s.execute(delete(AnalysisFigureRow).where(AnalysisFigureRow.analysis_id == day.id))
    s.add(AnalysisResultRow(analysis_id=day.id, agency_id=day.agency_id, summary=c.summary, data=c.data,
                            fields_npz=c.fields_npz))
    for (name, units), body in c.figures.items():
        s.add(AnalysisFigureRow(analysis_id=day.id, agency_id=day.agency_id, name=name, units=units, body=body))
    s.execute(update(StudyDayInput).where(StudyDayInput.analysis_id == day.id).values(record=c.record))
    s.execute(update(ScenarioRow).where(ScenarioRow.id == day.scenario_id)
              .values(body=c.scenario, name=str(c.scenario.get("name", "study day"))[:200]))
    s.execute(delete(ScenarioObserved).where(ScenarioObserved.scenario_id == day.scenario_id))
    if c.observed_npz is not None:
        s.add(ScenarioObserved(scenario_id=day.scenario_id, agency_id=day.agency_id, steps=c.observed_rows,
                               n_segments=len(c.scenario.get("segments") or []), fields_npz=c.observed_npz,
                               meta={"study_day": True}))
