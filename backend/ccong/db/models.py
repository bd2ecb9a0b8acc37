"""SQLAlchemy 2 models. Every tenant-owned row carries ``agency_id``; repositories filter on it.

Ids are random UUID strings (hex), so ids cannot be enumerated across agencies.
"""

from __future__ import annotations

import uuid
from datetime import UTC, datetime
from enum import StrEnum
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

class AnalysisStatus(StrEnum):
    """The states of an analysis; the last three are terminal. The API creates an analysis queued, and
    cancels it (or fails it when its job cannot be sent) while it is still queued; every other change is
    ``ccong.jobs.store``'s, conditional on the attempt's run token."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"


TERMINAL = frozenset({AnalysisStatus.SUCCEEDED, AnalysisStatus.FAILED, AnalysisStatus.CANCELLED})


def new_id() -> str:
    return uuid.uuid4().hex


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON, datetime: DateTime(timezone=True)}


class Agency(Base):
    __tablename__ = "agencies"
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    #: the HMAC key of its webhooks (GET /api/v1/webhooks/secret); made on first use
    webhook_secret: Mapped[str | None] = mapped_column(String(64), default=None)


class ApiKey(Base):
    """An agency's API key, stored as a SHA-256 hash (the key itself is shown once, at creation)."""

    __tablename__ = "api_keys"
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"), index=True)
    key_hash: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(default=None)


class IdempotencyRecord(Base):
    """One ``Idempotency-Key`` of an agency: the request it was first used with (a fingerprint) and, once
    that request succeeded, its answer, replayed to every retry with the same key (``ccong.api.http.idempotency``).
    ``status`` is NULL while the first request is still being handled."""

    __tablename__ = "idempotency_keys"
    __table_args__ = (UniqueConstraint("agency_id", "key", name="uq_idempotency_keys_agency_id_key"),)
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"))
    key: Mapped[str] = mapped_column(String(200))
    fingerprint: Mapped[str] = mapped_column(String(64))
    status: Mapped[int | None] = mapped_column(Integer, default=None)
    location: Mapped[str | None] = mapped_column(String(300), default=None)
    body: Mapped[bytes | None] = mapped_column(LargeBinary, default=None)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Corridor(Base):
    """Geometry and METANET parameters (a Scenario without its series)."""

    __tablename__ = "corridors"
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    definition: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class ScenarioRow(Base):
    """A full, validated Scenario (``body`` is ``Scenario.model_dump()``)."""

    __tablename__ = "scenarios"
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"), index=True)
    corridor_id: Mapped[str | None] = mapped_column(ForeignKey("corridors.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    source: Mapped[str] = mapped_column(String(40))  # builtin:<name> | json | observed
    body: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)



class ScenarioObserved(Base):
    """The observed fields an observed scenario was built from (``source = "observed"``): speed km/h,
    density veh/km/lane and flow veh/h over the modelled segments, each (steps, n_segments), as a
    compressed npz (``ccong.analysis.result.arrays_npz``); at most one row per scenario. A table of its own, not a
    column of ``scenarios``: the fields are (steps x segments x 3) numbers, which listing or claiming a
    scenario need not read."""

    __tablename__ = "scenario_observed"
    __table_args__ = (UniqueConstraint("scenario_id", name="uq_scenario_observed_scenario_id"),)
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    scenario_id: Mapped[str] = mapped_column(ForeignKey("scenarios.id", ondelete="CASCADE"))
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"), index=True)
    steps: Mapped[int] = mapped_column(Integer)
    n_segments: Mapped[int] = mapped_column(Integer)
    fields_npz: Mapped[bytes] = mapped_column(LargeBinary)
    #: what the upload held (file names, cell_km, step_s, meta.json), for the record
    meta: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

class Sweep(Base):
    __tablename__ = "sweeps"
    __table_args__ = (Index("ix_sweeps_webhook_state", "webhook_state"),)
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"), index=True)
    scenario_id: Mapped[str | None] = mapped_column(ForeignKey("scenarios.id", ondelete="SET NULL"))
    builtin: Mapped[str | None] = mapped_column(String(60))
    parameter: Mapped[str] = mapped_column(String(60))
    values: Mapped[list[Any]] = mapped_column(JSON)
    options: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: POSTed once every analysis of the sweep has ended (``ccong.webhooks.delivery``)
    callback_url: Mapped[str | None] = mapped_column(String(2000), default=None)
    webhook_state: Mapped[str | None] = mapped_column(String(16), default=None)  # pending | delivered | failed
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Analysis(Base):
    """One job. The database owns its state; workers change it only through ``ccong.jobs.store``."""

    __tablename__ = "analyses"
    __table_args__ = (Index("ix_analyses_status_heartbeat", "status", "heartbeat_at"),
                      Index("ix_analyses_webhook_state", "webhook_state"),
                      Index("ix_analyses_status_enqueued", "status", "enqueued_at"))
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"), index=True)
    scenario_id: Mapped[str] = mapped_column(ForeignKey("scenarios.id", ondelete="CASCADE"), index=True)
    sweep_id: Mapped[str | None] = mapped_column(ForeignKey("sweeps.id", ondelete="CASCADE"), index=True)
    sweep_value: Mapped[float | None] = mapped_column(Float)
    label: Mapped[str] = mapped_column(String(300))
    options: Mapped[dict[str, Any]] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16), default=AnalysisStatus.QUEUED.value)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer, default=3)
    run_token: Mapped[str | None] = mapped_column(String(32))  # owner of the current attempt
    worker: Mapped[str | None] = mapped_column(String(200))
    windows_done: Mapped[int] = mapped_column(Integer, default=0)
    windows_total: Mapped[int | None] = mapped_column(Integer)
    elapsed_s: Mapped[float | None] = mapped_column(Float)
    eta_s: Mapped[float | None] = mapped_column(Float)
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    #: when its job message was last sent; a queued analysis whose message the broker lost is resent
    enqueued_at: Mapped[datetime | None] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(default=None)
    heartbeat_at: Mapped[datetime | None] = mapped_column(default=None)
    finished_at: Mapped[datetime | None] = mapped_column(default=None)
    #: POSTed when the analysis ends (``ccong.webhooks.delivery``); the state of that delivery
    callback_url: Mapped[str | None] = mapped_column(String(2000), default=None)
    webhook_state: Mapped[str | None] = mapped_column(String(16), default=None)  # pending | delivered | failed


class AnalysisResultRow(Base):
    """The stored result of one analysis: exactly one row per analysis (unique ``analysis_id``)."""

    __tablename__ = "analysis_results"
    __table_args__ = (UniqueConstraint("analysis_id", name="uq_analysis_results_analysis_id"),)
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    analysis_id: Mapped[str] = mapped_column(ForeignKey("analyses.id", ondelete="CASCADE"))
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"), index=True)
    summary: Mapped[dict[str, Any]] = mapped_column(JSON)
    data: Mapped[dict[str, Any]] = mapped_column(JSON)  # AnalysisResult.to_dict()
    fields_npz: Mapped[bytes] = mapped_column(LargeBinary)  # AnalysisResult.fields_npz()
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class AnalysisFigureRow(Base):
    """A figure of a succeeded analysis as the plotly JSON text the API serves, built by the worker with
    the result (one transaction), so that no reader waits for a figure's first build."""

    __tablename__ = "analysis_figures"
    __table_args__ = (UniqueConstraint("analysis_id", "name", "units", name="uq_analysis_figures_name_units"),)
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    analysis_id: Mapped[str] = mapped_column(ForeignKey("analyses.id", ondelete="CASCADE"))
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(40))
    units: Mapped[str] = mapped_column(String(10))
    body: Mapped[bytes] = mapped_column(LargeBinary)


class WebhookDelivery(Base):
    """One attempt to POST a webhook: what was sent where, and what came back."""

    __tablename__ = "webhook_deliveries"
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"), index=True)
    analysis_id: Mapped[str | None] = mapped_column(ForeignKey("analyses.id", ondelete="CASCADE"), index=True)
    sweep_id: Mapped[str | None] = mapped_column(ForeignKey("sweeps.id", ondelete="CASCADE"), index=True)
    study_id: Mapped[str | None] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"), index=True)
    event: Mapped[str] = mapped_column(String(40))
    url: Mapped[str] = mapped_column(String(2000))
    attempt: Mapped[int] = mapped_column(Integer)
    status_code: Mapped[int | None] = mapped_column(Integer, default=None)
    error: Mapped[str | None] = mapped_column(Text, default=None)
    ok: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Study(Base):
    """Many days of one corridor with one set of options (issue 28): each day is an analysis whose job is the
    study's per-day engine call (``ccong.study.run.compute_day``), linked by :class:`StudyDayRow`."""

    __tablename__ = "studies"
    __table_args__ = (Index("ix_studies_webhook_state", "webhook_state"),)
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"), index=True)
    corridor_id: Mapped[str | None] = mapped_column(ForeignKey("corridors.id", ondelete="SET NULL"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    #: ``ccong.study.run.StudyOptions.as_dict()``
    options: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: the study's corridor as its first day has it (cells, cell_km, step_s, lanes, ramps)
    geometry: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: POSTed once every day of the study has ended (``ccong.webhooks.delivery``)
    callback_url: Mapped[str | None] = mapped_column(String(2000), default=None)
    webhook_state: Mapped[str | None] = mapped_column(String(16), default=None)
    #: screen, then refine (issue 30; the rule is ``options["refine"]``): None for a study of one fidelity,
    #: ``screening`` until every day's screen has ended, then ``refining`` once the refined days' analyses are
    #: made (``ccong.api.services.study_refine``)
    refine_state: Mapped[str | None] = mapped_column(String(16), default=None, index=True)
    #: why a screened study's refined days are not made yet (they wait for the agency's quota), shown while it
    #: waits; cleared when they are made
    refine_note: Mapped[str | None] = mapped_column(String(1000), default=None)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class StudyDayRow(Base):
    """One day of a study: its date, where it came from, and the analysis that computes it (shared with
    another study of the same day and options: the content key)."""

    __tablename__ = "study_days"
    __table_args__ = (UniqueConstraint("study_id", "date", name="uq_study_days_study_id_date"),)
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"), index=True)
    study_id: Mapped[str] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"), index=True)
    analysis_id: Mapped[str] = mapped_column(ForeignKey("analyses.id", ondelete="CASCADE"), index=True)
    date: Mapped[str] = mapped_column(String(10))
    source: Mapped[str] = mapped_column(String(300))
    synthetic: Mapped[bool] = mapped_column(Boolean, default=False)
    #: found computed (or being computed) for an earlier study under the same content key
    reused: Mapped[bool] = mapped_column(Boolean, default=False)
    #: a refined day's full-fidelity analysis (screen, then refine: ``analysis_id`` is its screen)
    refined_analysis_id: Mapped[str | None] = mapped_column(ForeignKey("analyses.id", ondelete="SET NULL"),
                                                            default=None, index=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class StudyDayInput(Base):
    """What a study day's job reads (one row per such analysis): the day's observed fields
    (``ccong.study.run.observed_bytes``), its given parameters (or None: calibrated by the job), the study's
    options and the content key; and, once the job ended, the day's record (calibration, fit) and its fitted parameters."""

    __tablename__ = "study_day_inputs"
    __table_args__ = (UniqueConstraint("analysis_id", name="uq_study_day_inputs_analysis_id"),
                      Index("ix_study_day_inputs_agency_key", "agency_id", "content_key"),
                      Index("ix_study_day_inputs_agency_calibration", "agency_id", "calibration_key"))
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"))
    analysis_id: Mapped[str] = mapped_column(ForeignKey("analyses.id", ondelete="CASCADE"))
    content_key: Mapped[str] = mapped_column(String(64))
    observed_npz: Mapped[bytes] = mapped_column(LargeBinary)
    params: Mapped[bytes | None] = mapped_column(LargeBinary, default=None)
    options: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: day.json of ``ccong study``: {format, calibration, fit, summary, wall_s}; written with the result
    record: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)
    #: the day's calibrated fit (its params.json) and the key of what it depends on
    #: (``ccong.study.run.calibration_key_of``): the next run of the same day takes it (``ccong.study.fits``);
    #: written with the result, None for given parameters and ensembles
    calibration_key: Mapped[str | None] = mapped_column(String(64), default=None)
    fitted_params: Mapped[bytes | None] = mapped_column(LargeBinary, default=None)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class StudyDayMember(Base):
    """One member of a study day's calibration ensemble (``options.ensemble`` K above 1, issue 29): its own
    analysis, a separate job on the workers that calibrates member ``member`` and runs its MPC. The day's
    analysis (``day_analysis_id``, the one :class:`StudyDayRow` links) runs no job of its own: it is
    ``running`` while its members run and ends when the last of them has ended (``ccong.jobs.ensemble_day``),
    with the first kept member's result and the range over the kept ones."""

    __tablename__ = "study_day_members"
    __table_args__ = (UniqueConstraint("day_analysis_id", "member", name="uq_study_day_members_day_member"),
                      UniqueConstraint("analysis_id", name="uq_study_day_members_analysis_id"))
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    agency_id: Mapped[str] = mapped_column(ForeignKey("agencies.id", ondelete="CASCADE"), index=True)
    day_analysis_id: Mapped[str] = mapped_column(ForeignKey("analyses.id", ondelete="CASCADE"), index=True)
    member: Mapped[int] = mapped_column(Integer)
    analysis_id: Mapped[str] = mapped_column(ForeignKey("analyses.id", ondelete="CASCADE"))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
