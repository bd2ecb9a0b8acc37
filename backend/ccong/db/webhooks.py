"""The webhook deliveries' database operations (:mod:`ccong.webhooks.delivery`). Like the job store
(:mod:`ccong.jobs.store`) they are not scoped to one agency: the dispatcher delivers every agency's webhooks,
each under the agency of its row. What an agency reads of its webhooks (its secret, the attempts of one
resource) is in :class:`ccong.db.repo.Repo`. A state moves by compare-and-set, so several processes may
dispatch at once."""

from __future__ import annotations

import secrets
from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from ccong.db.models import (
    TERMINAL,
    Agency,
    Analysis,
    AnalysisResultRow,
    Study,
    StudyDayRow,
    Sweep,
    WebhookDelivery,
)

#: the resources that take a callback_url, by the kind a delivery names
MODELS: dict[str, type[Analysis] | type[Sweep] | type[Study]] = {"analysis": Analysis, "sweep": Sweep,
                                                                  "study": Study}


def new_secret() -> str:
    return "whsec_" + secrets.token_hex(24)


def agency_secret(s: Session, agency_id: str) -> str:
    """The agency's webhook signing secret, made on first use (committed)."""
    agency = s.get(Agency, agency_id)
    assert agency is not None
    if not agency.webhook_secret:
        s.execute(update(Agency).where(Agency.id == agency_id, Agency.webhook_secret.is_(None))
                  .values(webhook_secret=new_secret()))
        s.commit()
        s.refresh(agency)
    return str(agency.webhook_secret)


def resume(s: Session, sending: str, pending: str) -> None:
    """Every delivery left ``sending`` goes back to ``pending`` (committed)."""
    for model in MODELS.values():
        s.execute(update(model).where(model.webhook_state == sending).values(webhook_state=pending))
    s.commit()


def claimable(s: Session, kind: str, pending: str, limit: int = 100) -> list[str]:
    """Ids of ``kind`` with a callback URL and a pending webhook (an analysis: only one that has ended)."""
    model = MODELS[kind]
    q = select(model.id).where(model.callback_url.is_not(None), model.webhook_state == pending)
    if model is Analysis:
        q = q.where(Analysis.status.in_(list(TERMINAL)))
    return list(s.scalars(q.limit(limit)))


def get(s: Session, kind: str, id_: str) -> Any:
    return s.get(MODELS[kind], id_)


def move_state(s: Session, kind: str, id_: str, before: str, after: str) -> bool:
    """Compare-and-set of the webhook state (committed); False when another process moved it first."""
    model = MODELS[kind]
    done = s.execute(update(model).where(model.id == id_, model.webhook_state == before)
                     .values(webhook_state=after))
    s.commit()
    return getattr(done, "rowcount", 0) == 1


def attempts(s: Session, kind: str, id_: str) -> int:
    """How many delivery attempts the webhook of ``kind`` ``id_`` has had."""
    return int(s.scalar(select(func.count()).select_from(WebhookDelivery).where(
        getattr(WebhookDelivery, f"{kind}_id") == id_)) or 0)


def record(s: Session, delivery: WebhookDelivery, kind: str, id_: str, before: str, after: str) -> None:
    """One attempt stored and the webhook's state moved, in one commit."""
    model = MODELS[kind]
    s.add(delivery)
    s.execute(update(model).where(model.id == id_, model.webhook_state == before).values(webhook_state=after))
    s.commit()


def result_summary(s: Session, analysis_id: str) -> Any:
    return s.scalar(select(AnalysisResultRow.summary).where(AnalysisResultRow.analysis_id == analysis_id))


def _counts(rows: Any) -> dict[str, int]:
    return {str(st): int(n) for st, n in rows}


def sweep_counts(s: Session, sweep_id: str) -> dict[str, int]:
    """Status -> count of the sweep's analyses."""
    return _counts(s.execute(select(Analysis.status, func.count()).where(Analysis.sweep_id == sweep_id)
                             .group_by(Analysis.status)).all())


def study_refine_open(s: Session, study: Study) -> bool:
    """Screen, then refine: True while the study waits for its screens or a refined day's analysis runs."""
    if study.refine_state is None:
        return False
    if study.refine_state == "screening":
        return True
    running = s.scalar(select(func.count()).select_from(StudyDayRow)
                       .join(Analysis, Analysis.id == StudyDayRow.refined_analysis_id)
                       .where(StudyDayRow.study_id == study.id, Analysis.status.not_in(list(TERMINAL))))
    return bool(running)


def study_counts(s: Session, study_id: str) -> tuple[dict[str, int], int]:
    """Status -> count of the study's days' analyses, and how many of its days are synthetic."""
    counts = _counts(s.execute(select(Analysis.status, func.count())
                               .join(StudyDayRow, StudyDayRow.analysis_id == Analysis.id)
                               .where(StudyDayRow.study_id == study_id).group_by(Analysis.status)).all())
    synthetic = s.scalar(select(func.count()).select_from(StudyDayRow)
                         .where(StudyDayRow.study_id == study_id, StudyDayRow.synthetic.is_(True))) or 0
    return counts, int(synthetic)
