"""What the analyses' routes do apart from HTTP: a built-in scenario, a new analysis enqueued once its row has
committed, an analysis as its answer body."""

from __future__ import annotations

import logging
from typing import Any

from ccong.analysis.options import AnalysisOptions
from ccong.api.http.errors import ApiError, not_found
from ccong.api.schemas.analyses import AnalysisOut
from ccong.api.schemas.common import ProgressOut
from ccong.api.schemas.results import ResultSummary
from ccong.db.models import Analysis, AnalysisStatus, ScenarioRow, Sweep
from ccong.db.repo import Repo
from ccong.jobs import store
from ccong.jobs.queue import JobQueue
from ccong.settings import Settings

log = logging.getLogger("ccong.api")


def enqueue_committed(repo: Repo, queue: JobQueue, analyses: list[Analysis]) -> None:
    """Commit the rows, then send their jobs (a worker must find the row it is given)."""
    repo.s.commit()
    for a in analyses:
        try:
            queue.enqueue(a.id)
        except Exception as e:
            log.exception("could not enqueue %s", a.id)
            error = f"the job broker could not be reached ({type(e).__name__}: {e}); resubmit when /healthz is ok"
            store.fail_unsent(repo.s, a.id, error)
            repo.s.commit()
            raise ApiError(503, error, "broker") from e


def new_analysis(
    repo: Repo,
    settings: Settings,
    scenario_row: ScenarioRow,
    options: AnalysisOptions,
    label: str | None,
    sweep: Sweep | None = None,
    value: float | None = None,
) -> Analysis:
    return repo.add_analysis(
        scenario_row.id,
        options.model_dump(mode="json"),
        label or scenario_row.name,
        settings.max_attempts,
        sweep_id=sweep.id if sweep else None,
        sweep_value=value,
    )


def analysis_out(a: Analysis, summary: dict[str, Any] | None) -> AnalysisOut:
    return AnalysisOut(
        id=a.id,
        status=AnalysisStatus(a.status),
        label=a.label,
        scenario_id=a.scenario_id,
        sweep_id=a.sweep_id,
        sweep_value=a.sweep_value,
        options=a.options,
        progress=ProgressOut(
            windows_done=a.windows_done, windows_total=a.windows_total, elapsed_s=a.elapsed_s, eta_s=a.eta_s
        ),
        result=ResultSummary.model_validate(summary) if summary is not None and a.status == AnalysisStatus.SUCCEEDED
        else None,
        error=a.error if a.status != AnalysisStatus.SUCCEEDED else None,
        cancel_requested=a.cancel_requested,
        attempts=a.attempts,
        max_attempts=a.max_attempts,
        created_at=a.created_at,
        started_at=a.started_at,
        finished_at=a.finished_at,
        heartbeat_at=a.heartbeat_at,
    )


def get_analysis_or_404(repo: Repo, analysis_id: str) -> Analysis:
    a = repo.get_analysis(analysis_id)
    if a is None:
        raise not_found("analysis", analysis_id)
    return a
