"""Analyses: submit (202, queued), read status/progress/result, cancel, figures."""

from __future__ import annotations

from functools import partial
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Response

from ccong.api.deps import EgressDep, IdempotencyKey, QueueDep, RepoDep, SettingsDep, strict_body
from ccong.api.http import caching
from ccong.api.http.errors import ApiError, not_found
from ccong.api.schemas.analyses import (
    AnalysisAccepted,
    AnalysisCreate,
    AnalysisFigure,
    AnalysisList,
    AnalysisOut,
)
from ccong.api.schemas.common import ErrorOut, Units, error_responses
from ccong.api.services import deletion
from ccong.api.services.analyses import (
    analysis_out,
    enqueue_committed,
    get_analysis_or_404,
    new_analysis,
)
from ccong.api.services.corridors import add_scenario
from ccong.api.services.figures import FigureJson, analysis_figure
from ccong.api.services.limits import check_options, check_scenario
from ccong.api.services.quota import check_active
from ccong.api.services.webhooks import check_callback_url
from ccong.builtin import builtin_scenario
from ccong.db.models import TERMINAL, Analysis, AnalysisStatus
from ccong.interventions import unavailable
from ccong.scenario import Scenario
from ccong.webhooks.delivery import PENDING

router = APIRouter(tags=["analyses"])


@router.post(
    "/analyses",
    status_code=202,
    response_model=AnalysisAccepted,
    responses={404: {"model": ErrorOut}, 413: {"model": ErrorOut}, 422: {"model": ErrorOut},
               429: {"model": ErrorOut}, 503: {"model": ErrorOut}},
    summary="Submit an analysis of a stored scenario or of a built-in one",
    description="422 when the scenario or the options exceed a limit (CCONG_MAX_STEPS, _SEGMENTS, _NP, _NC, "
    "_WINDOW_CPU_S, _ANALYSIS_S); 429 with Retry-After when the agency has CCONG_MAX_ACTIVE_PER_AGENCY "
    "analyses queued or running.",
)
def create_analysis(body: AnalysisCreate, repo: RepoDep, settings: SettingsDep, queue: QueueDep, response: Response,
                    _strict: Annotated[None, Depends(strict_body(AnalysisCreate))],
                    egress: EgressDep, idempotency_key: IdempotencyKey = None) -> AnalysisAccepted:
    check_callback_url(egress, body.callback_url)
    options = check_options(settings, body.options)
    if body.builtin is not None:
        scenario = builtin_scenario(body.builtin, body.peak_demand_veh_h, body.steps)
        check_scenario(settings, scenario)
        _check_interventions(scenario, options.interventions)
        quota = check_active(repo, settings, 1)
        row = add_scenario(repo, scenario, f"builtin:{body.builtin}", None)
    else:
        assert body.scenario_id is not None
        found = repo.get_scenario(body.scenario_id)
        if found is None:
            raise not_found("scenario", body.scenario_id)
        if found.body.get("pending"):
            raise ApiError(409, f"scenario '{body.scenario_id}' is a study's day whose model is stored when its job "
                           "ends (it is calibrated there); analyse it once the day has succeeded", "scenario_id")
        stored = Scenario.model_validate(found.body)
        check_scenario(settings, stored, "scenario.")
        _check_interventions(stored, options.interventions)
        quota = check_active(repo, settings, 1)
        row = found
    a = new_analysis(repo, settings, row, options, body.label)
    if body.callback_url is not None:
        a.callback_url, a.webhook_state = body.callback_url, PENDING
    enqueue_committed(repo, queue, [a])
    url = f"/api/v1/analyses/{a.id}"
    response.headers["Location"] = url
    response.headers.update(quota)
    return AnalysisAccepted(id=a.id, status=AnalysisStatus.QUEUED, url=url)


def _check_interventions(scenario: Scenario, interventions: list[str]) -> None:
    """A 422 at submission, not a failed job, for an intervention the scenario cannot carry."""
    refused = unavailable(interventions, scenario.params)
    if refused:
        kind, message = refused[0]
        raise ApiError(422, f"options.{message} (scenario '{scenario.name}'); or leave {kind.key} out of interventions",
                       "options.interventions")


@router.get("/analyses", response_model=AnalysisList)
def list_analyses(
    repo: RepoDep,
    status: AnalysisStatus | None = None,
    sweep_id: str | None = None,
    limit: int = Query(100, ge=1, le=1000),
    offset: int = Query(0, ge=0, le=1_000_000),
) -> AnalysisList | Response:
    """Each ended analysis is the very text its own GET serves (built once per ETag), so a list of 50
    ended analyses reads and validates no summary again; the rest are built as before."""
    rows = repo.list_analyses(status, sweep_id, limit, offset)
    tags = {a.id: caching.etag(a) for a in rows}
    summaries = repo.summaries([a.id for a in rows if a.status == AnalysisStatus.SUCCEEDED
                                and not caching.has_ended_answer(tags[a.id])])

    def text(a: Analysis) -> bytes:
        summary = None
        if a.status == AnalysisStatus.SUCCEEDED:  # a text evicted since the check above reads its own
            summary = summaries[a.id] if a.id in summaries else repo.summaries([a.id]).get(a.id)
        return analysis_out(a, summary).model_dump_json().encode()

    def item(a: Analysis) -> bytes:
        tag = tags[a.id]
        return text(a) if tag is None else caching.ended_answer(tag, partial(text, a))

    items = [item(a) for a in rows]
    total = repo.count_analyses(status, sweep_id)
    body = b'{"items":[%b],"total":%d,"limit":%d,"offset":%d}' % (b",".join(items), total, limit, offset)
    return Response(body, media_type="application/json")


@router.delete("/analyses/{analysis_id}", status_code=204, response_class=Response, responses=error_responses(409),
               summary="Delete an analysis and its result (running: cancelled first, 409 with Retry-After until it "
               "stops; an analysis of a sweep goes with its sweep)")
def delete_analysis(analysis_id: str, repo: RepoDep) -> Response:
    deletion.delete_analysis(repo, analysis_id)
    return Response(status_code=204)


@router.get("/analyses/{analysis_id}", response_model=AnalysisOut, responses={404: {"model": ErrorOut}})
def get_analysis(analysis_id: str, repo: RepoDep, response: Response,
                 if_none_match: caching.IfNoneMatch = None) -> AnalysisOut | Response:
    a = get_analysis_or_404(repo, analysis_id)
    tag = caching.etag(a)
    unchanged = caching.not_modified(tag, if_none_match)
    if unchanged is not None:
        return unchanged
    def answer() -> AnalysisOut:
        # the summary column only: the result row also holds the per-window records and the fields' npz (MBs)
        summary = repo.summaries([a.id]).get(a.id) if a.status == AnalysisStatus.SUCCEEDED else None
        return analysis_out(a, summary)

    if tag is None:  # queued or running: it changes as it runs
        response.headers.update(caching.headers(tag))
        return answer()
    body = caching.ended_answer(tag, lambda: answer().model_dump_json().encode())
    return Response(body, media_type="application/json", headers=caching.headers(tag))


@router.post(
    "/analyses/{analysis_id}/cancel",
    response_model=AnalysisOut,
    responses={404: {"model": ErrorOut}, 409: {"model": ErrorOut}},
    summary="Cancel: a queued analysis ends cancelled at once, a running one at its next window",
)
def cancel_analysis(analysis_id: str, repo: RepoDep) -> AnalysisOut:
    a = get_analysis_or_404(repo, analysis_id)
    if a.status in TERMINAL:
        raise ApiError(409, f"analysis '{analysis_id}' already ended ({a.status}); there is nothing to cancel",
                       "analysis_id")
    a2 = repo.request_cancel(analysis_id)
    repo.s.commit()
    if a2 is None:
        raise not_found("analysis", analysis_id)
    return analysis_out(a2, None)


@router.get(
    "/analyses/{analysis_id}/figures/{name}",
    response_model=dict[str, Any],
    responses={404: {"model": ErrorOut}, 409: {"model": ErrorOut}},
    summary="Plotly figure JSON: time-space, speed-limits, control-fields (every control kind), ramp-queues "
            "(and delay-bars for an analysis of a sweep)",
)
def get_figure(analysis_id: str, name: AnalysisFigure, repo: RepoDep, response: Response, units: Units = "metric",
               if_none_match: caching.IfNoneMatch = None) -> dict[str, Any] | Response:
    a = repo.get_analysis(analysis_id)
    if a is None:
        raise not_found("analysis", analysis_id)
    # a sweep's bars change while its other analyses run; the analysis's own figures never do once it ended
    tag = caching.etag(a, name, str(units)) if name != "delay-bars" and a.status == AnalysisStatus.SUCCEEDED else None
    unchanged = caching.not_modified(tag, if_none_match)
    if unchanged is not None:
        return unchanged
    return FigureJson(analysis_figure(repo, a, name, units), headers=caching.headers(tag))
