"""Sweeps: one analysis per value of a peak demand or a constraint, and their table."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any, TypeVar

from fastapi import APIRouter, Depends, Query, Response

from ccong.api.deps import EgressDep, IdempotencyKey, QueueDep, RepoDep, SettingsDep, strict_body
from ccong.api.http.errors import ApiError, not_found
from ccong.api.schemas.common import ErrorOut, Units, error_responses
from ccong.api.schemas.sweeps import SweepCreate, SweepFigure, SweepList, SweepOut
from ccong.api.services import deletion
from ccong.api.services.analyses import enqueue_committed, new_analysis
from ccong.api.services.corridors import add_scenario
from ccong.api.services.figures import FigureJson, sweep_figure
from ccong.api.services.limits import check_options, check_scenario
from ccong.api.services.quota import check_active
from ccong.api.services.sweeps import scaled_peak, sweep_options, sweep_out
from ccong.api.services.webhooks import check_callback_url
from ccong.builtin import builtin_scenario
from ccong.scenario import Scenario
from ccong.webhooks.delivery import PENDING

router = APIRouter(tags=["sweeps"])
T = TypeVar("T")


@router.post(
    "/sweeps",
    status_code=202,
    response_model=SweepOut,
    responses={404: {"model": ErrorOut}, 413: {"model": ErrorOut}, 422: {"model": ErrorOut},
               429: {"model": ErrorOut}, 503: {"model": ErrorOut}},
    summary="Submit one analysis per value (peak demand or a constraint); they run in parallel across workers",
)
def create_sweep(body: SweepCreate, repo: RepoDep, settings: SettingsDep, queue: QueueDep, response: Response,
                 _strict: Annotated[None, Depends(strict_body(SweepCreate))],
                 egress: EgressDep, idempotency_key: IdempotencyKey = None) -> SweepOut:
    check_callback_url(egress, body.callback_url)
    if body.parameter == "ensemble_member":
        return _create_ensemble_sweep(body, repo, settings, queue, response)
    base_row = None
    if body.scenario_id is not None:
        base_row = repo.get_scenario(body.scenario_id)
        if base_row is None:
            raise not_found("scenario", body.scenario_id)
        base = Scenario.model_validate(base_row.body)
        check_scenario(settings, base, "scenario.")
    base_options = check_options(settings, body.options)
    quota = check_active(repo, settings, len(body.values))
    sweep = repo.add_sweep(body.scenario_id, body.builtin, body.parameter, list(body.values),
                           body.options.model_dump(mode="json"))
    if body.callback_url is not None:
        sweep.callback_url, sweep.webhook_state = body.callback_url, PENDING
    analyses = []
    for i, value in enumerate(body.values):
        if body.parameter == "peak_demand_veh_h":
            options = base_options
            if body.builtin is not None:
                scenario = builtin_scenario(body.builtin, value, body.steps)
                source = f"builtin:{body.builtin}"
            else:
                scenario = scaled_peak(base, value)
                source = "sweep"
            _at_value(i, value, check_scenario, settings, scenario)
            row = add_scenario(repo, scenario, source, base_row.corridor_id if base_row else None)
            label = scenario.name
        else:
            options = _at_value(i, value, check_options, settings,
                                sweep_options(body.options, body.parameter, value, i))
            if base_row is None:
                assert body.builtin is not None
                base_row = add_scenario(
                    repo, builtin_scenario(body.builtin, body.peak_demand_veh_h, body.steps),
                    f"builtin:{body.builtin}", None,
                )
            row = base_row
            label = f"{row.name}, {body.parameter} = {value:g}"
        analyses.append(new_analysis(repo, settings, row, options, label, sweep, value))
    if not analyses:
        raise ApiError(422, "values is empty; give at least one value", "values")
    enqueue_committed(repo, queue, analyses)
    response.headers["Location"] = f"/api/v1/sweeps/{sweep.id}"
    response.headers.update(quota)
    return sweep_out(repo, sweep)


def _create_ensemble_sweep(body: SweepCreate, repo: RepoDep, settings: SettingsDep, queue: QueueDep,
                           response: Response) -> SweepOut:
    """One analysis per ensemble member, each on the member's own observed scenario (separate jobs on the
    workers); the sweep reports their controllable_congestion_range."""
    assert body.scenario_ids is not None
    rows = []
    for i, scenario_id in enumerate(body.scenario_ids):
        row = repo.get_scenario(scenario_id)
        if row is None:
            raise ApiError(404, f"scenario_ids[{i}] = {scenario_id!r}: no such scenario of this agency; upload the day "
                           "with the member's parameters first (POST /api/v1/corridors)", f"scenario_ids[{i}]")
        _at_value(i, body.values[i], check_scenario, settings, Scenario.model_validate(row.body))
        rows.append(row)
    options = check_options(settings, body.options)
    quota = check_active(repo, settings, len(body.values))
    sweep = repo.add_sweep(rows[0].id, None, body.parameter, list(body.values), body.options.model_dump(mode="json"))
    if body.callback_url is not None:
        sweep.callback_url, sweep.webhook_state = body.callback_url, PENDING
    analyses = [new_analysis(repo, settings, row, options, f"{row.name}, ensemble member {value:g}", sweep,
                                      value) for row, value in zip(rows, body.values, strict=True)]
    enqueue_committed(repo, queue, analyses)
    response.headers["Location"] = f"/api/v1/sweeps/{sweep.id}"
    response.headers.update(quota)
    return sweep_out(repo, sweep)


def _at_value(i: int, value: float, check: Callable[..., T], *args: Any) -> T:
    """A limit broken by one value of the sweep names that value."""
    try:
        return check(*args)
    except ApiError as e:
        raise ApiError(e.status, f"values[{i}] = {value:g}: {e.message}", f"values[{i}]", e.headers) from e


@router.get("/sweeps", response_model=SweepList)
def list_sweeps(repo: RepoDep, limit: int = Query(100, ge=1, le=1000), offset: int = Query(0, ge=0, le=1_000_000)) -> SweepList:
    return SweepList(items=[sweep_out(repo, s) for s in repo.list_sweeps(limit, offset)],
                     total=repo.count_sweeps(), limit=limit, offset=offset)


@router.post("/sweeps/{sweep_id}/cancel", response_model=SweepOut,
             summary="Cancel every analysis of the sweep: queued ones at once, running ones at their next window")
def cancel_sweep(sweep_id: str, repo: RepoDep) -> SweepOut:
    deletion.cancel_sweep(repo, sweep_id)
    sweep = repo.get_sweep(sweep_id)
    assert sweep is not None
    return sweep_out(repo, sweep)


@router.delete("/sweeps/{sweep_id}", status_code=204, response_class=Response, responses=error_responses(409),
               summary="Delete a sweep with its analyses and results (running ones: cancelled first, 409 with "
               "Retry-After until they stop)")
def delete_sweep(sweep_id: str, repo: RepoDep) -> Response:
    deletion.delete_sweep(repo, sweep_id)
    return Response(status_code=204)


@router.get("/sweeps/{sweep_id}", response_model=SweepOut, responses={404: {"model": ErrorOut}})
def get_sweep(sweep_id: str, repo: RepoDep) -> SweepOut:
    sweep = repo.get_sweep(sweep_id)
    if sweep is None:
        raise not_found("sweep", sweep_id)
    return sweep_out(repo, sweep)


@router.get(
    "/sweeps/{sweep_id}/figures/{name}",
    response_model=dict[str, Any],
    responses={404: {"model": ErrorOut}},
    summary="Plotly figure JSON of a sweep: delay-bars",
)
def get_sweep_figure(sweep_id: str, name: SweepFigure, repo: RepoDep,
                     units: Units = Query("metric")) -> dict[str, Any] | Response:
    sweep = repo.get_sweep(sweep_id)
    if sweep is None:
        raise not_found("sweep", sweep_id)
    return FigureJson(sweep_figure(repo, sweep, name, units))
