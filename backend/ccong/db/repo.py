"""Repositories. Every query that reads or writes tenant data lives here and is scoped to one agency:
:class:`Repo` is built with an ``agency_id`` and filters every statement on it, so another agency's id
reads as "not found". The unscoped operations the job machinery needs (claim, heartbeat, store by
analysis id) live in :mod:`ccong.jobs.store`; agency and key management is in :class:`Agencies`.
"""

from __future__ import annotations

import hashlib
import secrets
from collections.abc import Sequence
from datetime import timedelta
from typing import Any, TypeVar

from sqlalchemy import delete, func, or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from ccong.db import webhooks as webhook_store
from ccong.db.encoded import EncodedJSON
from ccong.db.models import (
    Agency,
    Analysis,
    AnalysisFigureRow,
    AnalysisResultRow,
    AnalysisStatus,
    ApiKey,
    Base,
    Corridor,
    IdempotencyRecord,
    ScenarioObserved,
    ScenarioRow,
    Study,
    StudyDayInput,
    StudyDayMember,
    StudyDayRow,
    Sweep,
    WebhookDelivery,
    utcnow,
)

T = TypeVar("T", bound=Base)
KEY_PREFIX = "ccg_"


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


class Agencies:
    """Agencies and their API keys (not tenant-scoped: this is how a tenant is found)."""

    def __init__(self, session: Session) -> None:
        self.s = session

    def get_or_create(self, name: str) -> Agency:
        agency = self.s.scalar(select(Agency).where(Agency.name == name))
        if agency is None:
            agency = Agency(name=name)
            self.s.add(agency)
            self.s.flush()
        return agency

    def create(self, name: str) -> tuple[Agency, str]:
        """A new agency and its first API key (returned in clear once; stored hashed)."""
        agency = Agency(name=name)
        self.s.add(agency)
        self.s.flush()
        return agency, self.add_key(agency.id)

    def add_key(self, agency_id: str) -> str:
        key = KEY_PREFIX + secrets.token_urlsafe(32)
        self.s.add(ApiKey(agency_id=agency_id, key_hash=hash_key(key), prefix=key[:10]))
        self.s.flush()
        return key

    def by_name(self, name: str) -> Agency | None:
        return self.s.scalar(select(Agency).where(Agency.name == name))

    def all(self) -> list[tuple[Agency, list[ApiKey]]]:
        """Every agency with its keys (hashes and prefixes only), oldest first."""
        agencies = self.s.scalars(select(Agency).order_by(Agency.created_at, Agency.name)).all()
        keys = self.s.scalars(select(ApiKey).order_by(ApiKey.created_at)).all()
        by_agency: dict[str, list[ApiKey]] = {}
        for k in keys:
            by_agency.setdefault(k.agency_id, []).append(k)
        return [(a, by_agency.get(a.id, [])) for a in agencies]

    def revoke(self, agency_id: str, prefix: str | None = None) -> int:
        """Revoke the agency's active keys (or only the one whose prefix is ``prefix``); returns how many."""
        q = update(ApiKey).where(ApiKey.agency_id == agency_id, ApiKey.revoked_at.is_(None))
        if prefix is not None:
            q = q.where(ApiKey.prefix == prefix)
        res = self.s.execute(q.values(revoked_at=utcnow()))
        self.s.flush()
        return int(getattr(res, "rowcount", 0) or 0)

    def rotate(self, agency_id: str) -> str:
        """A new key for the agency; its other keys are revoked in the same transaction."""
        self.revoke(agency_id)
        return self.add_key(agency_id)

    def by_key(self, key: str) -> Agency | None:
        return self.s.scalar(
            select(Agency)
            .join(ApiKey, ApiKey.agency_id == Agency.id)
            .where(ApiKey.key_hash == hash_key(key), ApiKey.revoked_at.is_(None))
        )


class Repo:
    """Tenant data of one agency."""

    def __init__(self, session: Session, agency_id: str) -> None:
        self.s = session
        self.agency_id = agency_id

    # ---- generic scoped helpers ----
    def _get(self, model: type[T], id_: str) -> T | None:
        stmt: Any = select(model).where(model.id == id_, model.agency_id == self.agency_id)  # type: ignore[attr-defined]
        return self.s.scalar(stmt)  # type: ignore[no-any-return]

    def _add(self, row: T) -> T:
        row.agency_id = self.agency_id  # type: ignore[attr-defined]
        self.s.add(row)
        self.s.flush()
        return row

    # ---- corridors ----
    def add_corridor(self, name: str, definition: dict[str, Any]) -> Corridor:
        return self._add(Corridor(name=name, definition=definition))

    def get_corridor(self, id_: str) -> Corridor | None:
        return self._get(Corridor, id_)

    def list_corridors(self, limit: int = 100, offset: int = 0) -> Sequence[Corridor]:
        return self.s.scalars(
            select(Corridor)
            .where(Corridor.agency_id == self.agency_id)
            .order_by(Corridor.created_at.desc(), Corridor.id)
            .limit(limit)
            .offset(offset)
        ).all()

    # ---- scenarios ----
    def add_scenario(self, name: str, source: str, body: dict[str, Any] | EncodedJSON,
                     corridor_id: str | None) -> ScenarioRow:
        # an EncodedJSON is written as its text (ccong.db.encoded): the column's type does not see it
        return self._add(ScenarioRow(name=name, source=source, body=body, corridor_id=corridor_id))  # type: ignore[arg-type]

    def get_scenario(self, id_: str) -> ScenarioRow | None:
        return self._get(ScenarioRow, id_)

    def add_observed(self, scenario_id: str, steps: int, n_segments: int, npz: bytes,
                     meta: dict[str, Any]) -> ScenarioObserved:
        return self._add(ScenarioObserved(scenario_id=scenario_id, steps=steps, n_segments=n_segments,
                                          fields_npz=npz, meta=meta))

    def observed_meta(self, scenario_id: str) -> dict[str, Any] | None:
        """What an observed scenario's fields are (steps, segments, upload), without the arrays."""
        row = self.s.execute(
            select(ScenarioObserved.steps, ScenarioObserved.n_segments, ScenarioObserved.meta).where(
                ScenarioObserved.scenario_id == scenario_id, ScenarioObserved.agency_id == self.agency_id)
        ).one_or_none()
        return None if row is None else {"steps": row[0], "n_segments": row[1], **(row[2] or {})}

    def list_scenarios(self, corridor_id: str, limit: int | None = None, offset: int = 0) -> Sequence[ScenarioRow]:
        q = (select(ScenarioRow)
             .where(ScenarioRow.agency_id == self.agency_id, ScenarioRow.corridor_id == corridor_id)
             .order_by(ScenarioRow.created_at.desc(), ScenarioRow.id).offset(offset))
        return self.s.scalars(q.limit(limit) if limit is not None else q).all()

    # ---- counts of the lists ({items, total, limit, offset}) ----
    def _count(self, model: Any, *where: Any) -> int:
        return int(self.s.scalar(select(func.count()).select_from(model)
                                 .where(model.agency_id == self.agency_id, *where)) or 0)

    def count_corridors(self) -> int:
        return self._count(Corridor)

    def count_scenarios(self, corridor_id: str) -> int:
        return self._count(ScenarioRow, ScenarioRow.corridor_id == corridor_id)

    def count_analyses(self, status: str | None = None, sweep_id: str | None = None) -> int:
        where = [Analysis.status == status] if status is not None else []
        if sweep_id is not None:
            where.append(Analysis.sweep_id == sweep_id)
        return self._count(Analysis, *where)

    def count_sweeps(self) -> int:
        return self._count(Sweep)

    # ---- deletion: what depends on a row, and the delete itself (the database cascades the rest) ----
    def analyses_of(self, *, scenario_ids: Sequence[str] = (), corridor_id: str | None = None,
                    sweep_id: str | None = None) -> Sequence[Analysis]:
        q = select(Analysis).where(Analysis.agency_id == self.agency_id)
        if corridor_id is not None:
            q = q.where(Analysis.scenario_id.in_(
                select(ScenarioRow.id).where(ScenarioRow.agency_id == self.agency_id,
                                             ScenarioRow.corridor_id == corridor_id)))
        elif sweep_id is not None:
            q = q.where(Analysis.sweep_id == sweep_id)
        else:
            q = q.where(Analysis.scenario_id.in_(list(scenario_ids)))
        return self.s.scalars(q).all()

    def delete(self, row: Base) -> None:
        self.s.delete(row)
        self.s.flush()

    # ---- analyses ----
    def add_analysis(
        self,
        scenario_id: str,
        options: dict[str, Any],
        label: str,
        max_attempts: int,
        sweep_id: str | None = None,
        sweep_value: float | None = None,
    ) -> Analysis:
        return self._add(
            Analysis(
                scenario_id=scenario_id,
                options=options,
                label=label,
                status=AnalysisStatus.QUEUED,
                max_attempts=max_attempts,
                sweep_id=sweep_id,
                sweep_value=sweep_value,
                attempts=0,
                windows_done=0,
                cancel_requested=False,
            )
        )

    def get_analysis(self, id_: str) -> Analysis | None:
        return self._get(Analysis, id_)

    def list_analyses(
        self, status: str | None = None, sweep_id: str | None = None, limit: int = 100, offset: int = 0
    ) -> Sequence[Analysis]:
        q = select(Analysis).where(Analysis.agency_id == self.agency_id)
        if status is not None:
            q = q.where(Analysis.status == status)
        if sweep_id is not None:
            q = q.where(Analysis.sweep_id == sweep_id)
        q = q.order_by(Analysis.created_at.desc(), Analysis.id).limit(limit).offset(offset)
        return self.s.scalars(q).all()

    def count_active(self) -> int:
        return int(
            self.s.scalar(
                select(func.count())
                .select_from(Analysis)
                .where(Analysis.agency_id == self.agency_id,
                       Analysis.status.in_((AnalysisStatus.QUEUED, AnalysisStatus.RUNNING)))
            )
            or 0
        )

    def request_cancel(self, id_: str) -> Analysis | None:
        """Queued: cancelled at once. Running: the worker stops at its next window. Terminal: unchanged."""
        a = self.get_analysis(id_)
        if a is None:
            return None
        now = utcnow()
        self.s.execute(
            update(Analysis)
            .where(Analysis.id == id_, Analysis.agency_id == self.agency_id,
                   Analysis.status == AnalysisStatus.QUEUED)
            .values(status=AnalysisStatus.CANCELLED, cancel_requested=True, finished_at=now, error=None)
        )
        self.s.execute(
            update(Analysis)
            .where(Analysis.id == id_, Analysis.agency_id == self.agency_id,
                   Analysis.status == AnalysisStatus.RUNNING)
            .values(cancel_requested=True)
        )
        self.s.flush()
        self.s.refresh(a)
        return a

    # ---- results ----
    def get_figure(self, analysis_id: str, name: str, units: str) -> bytes | None:
        """A figure the worker stored with the result (plotly JSON), or None."""
        return self.s.scalar(
            select(AnalysisFigureRow.body).where(
                AnalysisFigureRow.analysis_id == analysis_id, AnalysisFigureRow.agency_id == self.agency_id,
                AnalysisFigureRow.name == name, AnalysisFigureRow.units == units,
            )
        )

    def get_result(self, analysis_id: str) -> AnalysisResultRow | None:
        return self.s.scalar(
            select(AnalysisResultRow).where(
                AnalysisResultRow.analysis_id == analysis_id, AnalysisResultRow.agency_id == self.agency_id
            )
        )

    def summaries(self, analysis_ids: Sequence[str]) -> dict[str, dict[str, Any]]:
        if not analysis_ids:
            return {}
        rows = self.s.execute(
            select(AnalysisResultRow.analysis_id, AnalysisResultRow.summary).where(
                AnalysisResultRow.agency_id == self.agency_id, AnalysisResultRow.analysis_id.in_(analysis_ids)
            )
        ).all()
        return {r[0]: r[1] for r in rows}

    def finished_version(self) -> tuple[str, str]:
        """What changes whenever the agency's set of succeeded analyses does: one more ends (the latest end
        time moves) or one is deleted (the count drops). A cache of anything built over them is valid while
        this holds (labels and results of an ended analysis never change)."""
        count, last = self.s.execute(
            select(func.count(Analysis.id), func.max(Analysis.finished_at))
            .where(Analysis.agency_id == self.agency_id, Analysis.status == AnalysisStatus.SUCCEEDED)
        ).one()
        return str(count), last.isoformat() if last is not None else ""

    def finished_with_summary(self, limit: int = 1000, among: Sequence[str] | None = None
                              ) -> Sequence[tuple[Analysis, dict[str, Any]]]:
        """The agency's succeeded analyses with their summaries, oldest first (``among``: of these ids only)."""
        query = (
            select(Analysis, AnalysisResultRow.summary)
            .join(AnalysisResultRow, AnalysisResultRow.analysis_id == Analysis.id)
            .where(Analysis.agency_id == self.agency_id, Analysis.status == AnalysisStatus.SUCCEEDED)
        )
        if among is not None:
            query = query.where(Analysis.id.in_(among))
        rows = self.s.execute(query.order_by(Analysis.created_at, Analysis.id).limit(limit)).all()
        return [(r[0], r[1]) for r in rows]

    def succeeded_ids(self, limit: int = 1000) -> list[str]:
        """The ids of the agency's succeeded analyses, oldest first: what a cache of their (never changing)
        summaries is checked against, without reading a summary."""
        return list(self.s.scalars(
            select(Analysis.id)
            .where(Analysis.agency_id == self.agency_id, Analysis.status == AnalysisStatus.SUCCEEDED)
            .order_by(Analysis.created_at, Analysis.id)
            .limit(limit)
        ))

    def latest_succeeded(self, scenario_id: str) -> Analysis | None:
        """The scenario's latest succeeded analysis."""
        return self.s.scalar(
            select(Analysis)
            .where(Analysis.agency_id == self.agency_id, Analysis.scenario_id == scenario_id,
                   Analysis.status == AnalysisStatus.SUCCEEDED)
            .order_by(Analysis.created_at.desc())
            .limit(1)
        )

    # ---- sweeps ----
    def add_sweep(
        self, scenario_id: str | None, builtin: str | None, parameter: str, values: list[float], options: dict[str, Any]
    ) -> Sweep:
        return self._add(
            Sweep(scenario_id=scenario_id, builtin=builtin, parameter=parameter, values=values, options=options)
        )

    def get_sweep(self, id_: str) -> Sweep | None:
        return self._get(Sweep, id_)

    def list_sweeps(self, limit: int = 100, offset: int = 0) -> Sequence[Sweep]:
        return self.s.scalars(
            select(Sweep)
            .where(Sweep.agency_id == self.agency_id)
            .order_by(Sweep.created_at.desc(), Sweep.id)
            .limit(limit)
            .offset(offset)
        ).all()

    def sweep_analyses(self, sweep_id: str) -> Sequence[Analysis]:
        return self.s.scalars(
            select(Analysis)
            .where(Analysis.agency_id == self.agency_id, Analysis.sweep_id == sweep_id)
            .order_by(Analysis.sweep_value, Analysis.id)
        ).all()

    # ---- studies ----
    def add_study(self, name: str, corridor_id: str | None, options: dict[str, Any],
                  geometry: dict[str, Any]) -> Study:
        return self._add(Study(name=name, corridor_id=corridor_id, options=options, geometry=geometry))

    def get_study(self, id_: str) -> Study | None:
        return self._get(Study, id_)

    def list_studies(self, limit: int = 100, offset: int = 0) -> Sequence[Study]:
        return self.s.scalars(
            select(Study).where(Study.agency_id == self.agency_id)
            .order_by(Study.created_at.desc(), Study.id).limit(limit).offset(offset)
        ).all()

    def count_studies(self) -> int:
        return self._count(Study)

    def add_study_day(self, study_id: str, analysis_id: str, date: str, source: str, synthetic: bool,
                      reused: bool) -> StudyDayRow:
        return self._add(StudyDayRow(study_id=study_id, analysis_id=analysis_id, date=date, source=source[:300],
                                     synthetic=synthetic, reused=reused))

    def study_days(self, study_id: str) -> Sequence[tuple[StudyDayRow, Analysis]]:
        """The study's days by date, each with its analysis."""
        rows = self.s.execute(
            select(StudyDayRow, Analysis).join(Analysis, Analysis.id == StudyDayRow.analysis_id)
            .where(StudyDayRow.agency_id == self.agency_id, StudyDayRow.study_id == study_id)
            .order_by(StudyDayRow.date)
        ).all()
        return [(r[0], r[1]) for r in rows]

    def study_refined(self, study_id: str) -> dict[str, Analysis]:
        """Screen, then refine: the study's refined days' full-fidelity analyses, by date."""
        rows = self.s.execute(
            select(StudyDayRow.date, Analysis).join(Analysis, Analysis.id == StudyDayRow.refined_analysis_id)
            .where(StudyDayRow.agency_id == self.agency_id, StudyDayRow.study_id == study_id)
        ).all()
        return {r[0]: r[1] for r in rows}

    def add_study_input(self, analysis_id: str, content_key: str, observed_npz: bytes, params: bytes | None,
                        options: dict[str, Any]) -> StudyDayInput:
        return self._add(StudyDayInput(analysis_id=analysis_id, content_key=content_key,
                                       observed_npz=observed_npz, params=params, options=options))

    def study_input(self, analysis_id: str) -> StudyDayInput | None:
        """What a study day's job reads (its fields, given parameters and options)."""
        return self.s.scalar(select(StudyDayInput).where(StudyDayInput.agency_id == self.agency_id,
                                                         StudyDayInput.analysis_id == analysis_id))

    def add_study_member(self, day_analysis_id: str, member: int, analysis_id: str) -> StudyDayMember:
        return self._add(StudyDayMember(day_analysis_id=day_analysis_id, member=member, analysis_id=analysis_id))

    def study_members(self, day_analysis_ids: Sequence[str]) -> dict[str, list[Analysis]]:
        """Each day's ensemble member analyses, by member (days of one fit: absent)."""
        if not day_analysis_ids:
            return {}
        rows = self.s.execute(
            select(StudyDayMember.day_analysis_id, Analysis).join(Analysis, Analysis.id == StudyDayMember.analysis_id)
            .where(StudyDayMember.agency_id == self.agency_id,
                   StudyDayMember.day_analysis_id.in_(list(day_analysis_ids)))
            .order_by(StudyDayMember.member)).all()
        out: dict[str, list[Analysis]] = {}
        for day_id, a in rows:
            out.setdefault(day_id, []).append(a)
        return out

    def reusable_day(self, content_key: str) -> Analysis | None:
        """The agency's analysis of a study day under ``content_key`` that succeeded or is on its way (queued,
        running): a study with that day and those options reads it instead of computing it again. A failed
        or cancelled one is not reused (it is computed again)."""
        return self.s.scalar(
            select(Analysis).join(StudyDayInput, StudyDayInput.analysis_id == Analysis.id)
            .where(StudyDayInput.agency_id == self.agency_id, StudyDayInput.content_key == content_key,
                   Analysis.status.in_((AnalysisStatus.SUCCEEDED, AnalysisStatus.QUEUED, AnalysisStatus.RUNNING)))
            .order_by((Analysis.status == AnalysisStatus.SUCCEEDED).desc(), Analysis.created_at.desc())
            .limit(1)
        )

    def study_records(self, analysis_ids: Sequence[str]) -> dict[str, dict[str, Any] | None]:
        """Each study-day analysis's record (calibration and fit; None before its job stored it)."""
        if not analysis_ids:
            return {}
        rows = self.s.execute(
            select(StudyDayInput.analysis_id, StudyDayInput.record)
            .where(StudyDayInput.agency_id == self.agency_id, StudyDayInput.analysis_id.in_(list(analysis_ids)))
        ).all()
        return {r[0]: r[1] for r in rows}

    def studies_of_analysis(self, analysis_id: str) -> list[str]:
        """The studies one analysis is a day of."""
        return list(self.s.scalars(
            select(StudyDayRow.study_id).distinct().where(
                StudyDayRow.agency_id == self.agency_id,
                or_(StudyDayRow.analysis_id == analysis_id, StudyDayRow.refined_analysis_id == analysis_id))))

    def retry_analysis(self, analysis_id: str) -> bool:
        """CAS: a failed or cancelled analysis queued again with its attempts renewed (the retry of a study's
        day); False when it is not failed or cancelled (any more)."""
        res = self.s.execute(
            update(Analysis)
            .where(Analysis.id == analysis_id, Analysis.agency_id == self.agency_id,
                   Analysis.status.in_((AnalysisStatus.FAILED, AnalysisStatus.CANCELLED)))
            .values(status=AnalysisStatus.QUEUED, attempts=0, error=None, finished_at=None, started_at=None,
                    cancel_requested=False, windows_done=0, windows_total=None, eta_s=None, elapsed_s=None,
                    run_token=None, enqueued_at=utcnow())
        )
        self.s.flush()
        return bool(getattr(res, "rowcount", 0))

    def study_day_corridors(self, analysis_ids: Sequence[str]) -> dict[str, str]:
        """For each of these analyses that is a study's day: its study's corridor as the decision chart names
        it (the stored corridor's name, else the study's name), so that a study's days group by corridor."""
        if not analysis_ids:
            return {}
        wanted = set(analysis_ids)
        rows = self.s.execute(
            select(StudyDayRow.analysis_id, StudyDayRow.refined_analysis_id, Corridor.name, Study.name)
            .join(Study, Study.id == StudyDayRow.study_id)
            .outerjoin(Corridor, Corridor.id == Study.corridor_id)
            .where(StudyDayRow.agency_id == self.agency_id,
                   or_(StudyDayRow.analysis_id.in_(list(wanted)), StudyDayRow.refined_analysis_id.in_(list(wanted))))
            .order_by(Study.created_at)
        ).all()
        out: dict[str, str] = {}
        for analysis_id, refined_id, corridor, study in rows:
            for i in (analysis_id, refined_id):  # a refined day's full analysis groups with its screen
                if i in wanted:
                    out.setdefault(i, corridor or study)
        return out

    def refined_days(self, analysis_ids: Sequence[str]) -> dict[str, str]:
        """Screen, then refine: for each of these analyses that is a refined study day's screen, the day's
        full-fidelity analysis (the decision chart draws the day once, as that one)."""
        if not analysis_ids:
            return {}
        rows = self.s.execute(
            select(StudyDayRow.analysis_id, StudyDayRow.refined_analysis_id)
            .where(StudyDayRow.agency_id == self.agency_id, StudyDayRow.refined_analysis_id.is_not(None),
                   StudyDayRow.analysis_id.in_(list(analysis_ids)))
        ).all()
        return {r[0]: r[1] for r in rows if r[1] is not None}

    # ---- the agency itself ----
    def lock_agency(self) -> None:
        """Serialise this agency's writes until the caller commits: a no-op UPDATE of the agency row, the first
        write of the transaction, locks the row on PostgreSQL and takes SQLite's write lock (SQLite has no row
        locks, and ``SELECT ... FOR UPDATE`` is ignored there: with cap 5 and 40 parallel submissions 6 got
        in)."""
        self.s.execute(update(Agency).where(Agency.id == self.agency_id).values(name=Agency.name))

    # ---- webhooks ----
    def webhook_secret(self) -> str:
        """The agency's webhook signing secret, made on first use (committed)."""
        return webhook_store.agency_secret(self.s, self.agency_id)

    def rotate_webhook_secret(self) -> str:
        self.s.execute(update(Agency).where(Agency.id == self.agency_id)
                       .values(webhook_secret=webhook_store.new_secret()))
        self.s.commit()
        return self.webhook_secret()

    def webhook_deliveries(self, kind: str, id_: str) -> Sequence[WebhookDelivery]:
        """Every delivery attempt of the webhook of the ``kind`` (analysis, sweep, study) ``id_``, oldest first."""
        column = getattr(WebhookDelivery, f"{kind}_id")
        return self.s.scalars(select(WebhookDelivery).where(WebhookDelivery.agency_id == self.agency_id, column == id_)
                              .order_by(WebhookDelivery.created_at, WebhookDelivery.attempt)).all()

    # ---- idempotency keys ----
    def claim_idempotency_key(self, key: str, fingerprint: str, keep_s: float) -> IdempotencyRecord | None:
        """None: this request holds the key now (committed). Else the record of an earlier request with it
        (detached); a record older than ``keep_s`` is removed first."""
        self.s.execute(delete(IdempotencyRecord).where(
            IdempotencyRecord.agency_id == self.agency_id, IdempotencyRecord.key == key,
            IdempotencyRecord.created_at < utcnow() - timedelta(seconds=keep_s)))
        self.s.add(IdempotencyRecord(agency_id=self.agency_id, key=key, fingerprint=fingerprint))
        try:
            self.s.commit()
            return None
        except IntegrityError:
            self.s.rollback()
        found = self.s.scalar(select(IdempotencyRecord).where(IdempotencyRecord.agency_id == self.agency_id,
                                                              IdempotencyRecord.key == key))
        if found is None:  # released meanwhile: claim again
            return self.claim_idempotency_key(key, fingerprint, keep_s)
        self.s.expunge(found)
        return found

    def store_idempotent_answer(self, key: str, status: int, location: str | None, body: bytes) -> None:
        self.s.execute(update(IdempotencyRecord)
                       .where(IdempotencyRecord.agency_id == self.agency_id, IdempotencyRecord.key == key)
                       .values(status=status, location=location, body=body))
        self.s.commit()

    def release_idempotency_key(self, key: str) -> None:
        """The key of a request that got no answer to keep (committed): a retry may claim it again."""
        self.s.execute(delete(IdempotencyRecord).where(IdempotencyRecord.agency_id == self.agency_id,
                                                       IdempotencyRecord.key == key,
                                                       IdempotencyRecord.status.is_(None)))
        self.s.commit()
