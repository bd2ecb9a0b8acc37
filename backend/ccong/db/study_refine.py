"""The unscoped queries of a study's refinement (``ccong.api.services.study_refine``): which studies wait for
it with every day's screen ended, and the compare-and-set that hands one study to one process."""

from __future__ import annotations

from sqlalchemy import exists, select, update
from sqlalchemy.orm import Session

from ccong.db.models import TERMINAL, Analysis, Study, StudyDayRow


def ready_studies(s: Session, state: str) -> list[tuple[str, str]]:
    """(study id, agency id) of the studies in ``state`` whose every day's analysis has ended, oldest first."""
    open_day = exists().where(StudyDayRow.study_id == Study.id, Analysis.id == StudyDayRow.analysis_id,
                              Analysis.status.not_in(list(TERMINAL)))
    rows = s.execute(select(Study.id, Study.agency_id).where(Study.refine_state == state, ~open_day)
                     .order_by(Study.created_at)).all()
    return [(r[0], r[1]) for r in rows]


def move_refine_state(s: Session, study_id: str, old: str, new: str) -> bool:
    """CAS in the caller's transaction: the study from ``old`` to ``new``; False when it is not in ``old``."""
    res = s.execute(update(Study).where(Study.id == study_id, Study.refine_state == old).values(refine_state=new))
    return bool(getattr(res, "rowcount", 0) == 1)


def note_refine_wait(s: Session, study_id: str, state: str, note: str | None) -> None:
    """In the caller's transaction: why the study's refined days wait (None: they wait no more), if the study
    is still in ``state`` (a cancel or another process's refinement wins)."""
    s.execute(update(Study).where(Study.id == study_id, Study.refine_state == state)
              .values(refine_note=note[:1000] if note else None))
