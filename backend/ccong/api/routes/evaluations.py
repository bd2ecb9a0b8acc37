"""Evaluations: an agency's own speed-limit plan on the exact model of a stored scenario.

``POST /api/v1/scenarios/{scenario_id}/evaluations`` with the plan CSV (multipart field ``file``, or the
CSV as a ``text/csv`` body), or the same numbers as JSON (``{"speed_limits_kmh": [[...], ...]}``: the form a
generated client calls, which cannot send a text/csv body) answers at once (the plant runs in well under a second; nothing is stored):
the plan's TTS, delay, controllable congestion, its realizable share of the MPC's reduction (against
``?analysis_id=``, else the scenario's latest succeeded analysis), and the time-space figure of the plan
beside the uncontrolled run and the MPC's. The CSV is the one ``ccong simulate --speed-limits`` reads.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from fastapi import APIRouter, Request
from starlette.concurrency import run_in_threadpool

from ccong.api.deps import RepoDep, SettingsDep
from ccong.api.http.errors import ApiError, not_found
from ccong.api.http.uploads import parse_json_bytes, read_upload
from ccong.api.schemas.common import ErrorOut, Units
from ccong.api.schemas.evaluations import EvaluationOut, PlanIn
from ccong.api.services.limits import check_scenario
from ccong.db.models import Analysis, AnalysisStatus
from ccong.db.repo import Repo
from ccong.scenario import Scenario, ScenarioError

router = APIRouter(tags=["evaluations"])

_PLAN_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/PlanIn"}},
            "multipart/form-data": {"schema": {"type": "object", "required": ["file"], "properties": {
                "file": {"type": "string", "format": "binary", "description": "the plan CSV"}}}},
            "text/csv": {"schema": {"type": "string", "description": "the plan: rows = steps, columns = the "
                                    "controlled segments (or every segment), km/h; 150 or more = no limit"}},
        },
    }
}
#: a plan: (file name, CSV bytes) or the JSON form's rows
Plan = tuple[str, bytes] | list[list[float]]


async def _plan(request: Request, max_bytes: int) -> Plan:
    """The plan of the request: a JSON body (PlanIn; parsed strictly, the route guard has checked its
    syntax), or the CSV as text/csv or multipart field 'file'."""
    if request.headers.get("content-type", "").lower().startswith("application/json"):
        body = await request.body()
        plan = await run_in_threadpool(lambda: PlanIn.model_validate(parse_json_bytes(body, "body"), strict=True))
        return plan.speed_limits_kmh
    return await read_upload(
        request, max_bytes, ("text/csv", "text/plain"), "plan.csv",
        "multipart upload without a file: send the plan CSV as the form field 'file' (curl -F file=@plan.csv)",
        "unsupported content type '{ctype}': send the plan CSV as text/csv, or as multipart/form-data with a "
        "field 'file', or the plan as JSON ({{\"speed_limits_kmh\": [[...], ...]}})")


def _analysis_for(repo: Repo, scenario_id: str, analysis_id: str | None) -> Analysis | None:
    """The named analysis (it must be of this scenario and have succeeded), or the latest succeeded one."""
    if analysis_id is not None:
        a = repo.get_analysis(analysis_id)
        if a is None:
            raise not_found("analysis", analysis_id)
        if a.scenario_id != scenario_id:
            raise ApiError(422, f"analysis '{analysis_id}' is of scenario '{a.scenario_id}', not of '{scenario_id}'; "
                           "name an analysis of this scenario, or leave analysis_id out", "analysis_id")
        if a.status != AnalysisStatus.SUCCEEDED:
            raise ApiError(409, f"analysis '{analysis_id}' is {a.status}, not succeeded; wait for it or leave "
                           "analysis_id out", "analysis_id")
        return a
    return repo.latest_succeeded(scenario_id)


def _evaluate(repo: Repo, scenario: Scenario, scenario_id: str, plan: Plan,
              analysis: Analysis | None, units: str) -> EvaluationOut:
    from ccong import figures
    from ccong.analysis.engine import geometry_of, simulate_plan
    from ccong.analysis.result import arrays_from_npz
    from ccong.controllers.plans import evaluate_plan, parse_speed_limits_csv, speed_limits_matrix

    try:
        if isinstance(plan, tuple):
            limits_kmh = parse_speed_limits_csv(plan[1], scenario, plan[0])
        else:
            limits_kmh = speed_limits_matrix(plan, scenario, "speed_limits_kmh")
    except ValueError as exc:
        raise ApiError(422, str(exc), "file" if isinstance(plan, tuple) else "speed_limits_kmh") from None
    try:
        uncontrolled = simulate_plan(scenario, None)
        ev = evaluate_plan(scenario, limits_kmh, uncontrolled)
    except ScenarioError as exc:
        raise ApiError(422, str(exc), "file") from None
    mpc_delay = mpc_cc = bound = None
    mpc_speed = full_speed = None
    warnings = scenario.stability_warnings()
    stored = repo.get_result(analysis.id) if analysis is not None else None
    if stored is not None:
        s = stored.summary
        mpc_delay, mpc_cc, bound = s.get("controlled_delay_veh_h"), s.get("controllable_congestion"), s.get("bound")
        arrays = arrays_from_npz(stored.fields_npz)
        speed = arrays.get("speed_controlled")
        mpc_speed = speed if speed is not None and speed.shape == ev.trajectory.v.shape else None
        best = arrays.get("speed_full_horizon")  # the lead's full-horizon optimum, when the analysis has one
        full_speed = best if best is not None and best.shape == ev.trajectory.v.shape else None
    elif analysis is None:
        warnings.append("no succeeded analysis of this scenario yet: run one to see the plan's share of the "
                        "controllable congestion and the optimal time-space diagram beside it")
    summary = ev.summary(float(mpc_delay) if mpc_delay is not None else None)
    panels: list[tuple[str, np.ndarray]] = [("without control", uncontrolled.v),
                                            ("agency plan", ev.trajectory.v)]
    if mpc_speed is not None:
        panels.append(("MPC (controllable congestion)", mpc_speed))
    if full_speed is not None:
        panels.append(("full-horizon optimum", full_speed))
    title = (f"Speed, {scenario.name}: agency plan delay {summary['delay_veh_h']:.1f} veh-h "
             f"(uncontrolled {summary['uncontrolled_delay_veh_h']:.1f})")
    fig = figures.plan_time_space(panels, geometry_of(scenario), title, units)
    cz = scenario.control_zone
    return EvaluationOut(
        scenario_id=scenario_id, analysis_id=analysis.id if analysis is not None else None, steps=scenario.steps,
        segments=list(range(cz.first_segment, cz.last_segment + 1)),
        tts_veh_h=summary["tts_veh_h"], delay_veh_h=summary["delay_veh_h"],
        uncontrolled_delay_veh_h=summary["uncontrolled_delay_veh_h"], freeflow_tts_veh_h=summary["freeflow_tts_veh_h"],
        controllable_congestion=summary["controllable_congestion"],
        delay_per_vehicle_min=summary["delay_per_vehicle_min"], realizable_share=summary["realizable_share"],
        mpc_delay_veh_h=mpc_delay, mpc_controllable_congestion=mpc_cc, bound=bound, warnings=warnings,
        figure=json.loads(fig.to_json()),
    )


@router.post(
    "/scenarios/{scenario_id}/evaluations",
    response_model=EvaluationOut,
    responses={404: {"model": ErrorOut}, 409: {"model": ErrorOut}, 413: {"model": ErrorOut},
               415: {"model": ErrorOut}, 422: {"model": ErrorOut}},
    summary="Evaluate an agency's own speed-limit plan (CSV) on a scenario: delay, CC, share of the MPC's",
    description="The plan CSV (rows = steps, columns = the controlled segments or every segment, km/h; a header "
    "row and '#' comments allowed; 150 or more = no limit) as text/csv or as multipart field 'file', or the "
    "same rows as JSON (PlanIn: {\"speed_limits_kmh\": [[...], ...]}). Answers "
    "at once; nothing is stored. The realizable share is against analysis_id, or the scenario's latest "
    "succeeded analysis. The same numbers as `ccong simulate SCENARIO --speed-limits plan.csv`.",
    openapi_extra=_PLAN_BODY,
)
async def evaluate_plan_route(scenario_id: str, request: Request, repo: RepoDep, settings: SettingsDep,
                              analysis_id: str | None = None, units: Units = "metric") -> EvaluationOut:
    row = await run_in_threadpool(repo.get_scenario, scenario_id)
    if row is None:
        raise not_found("scenario", scenario_id)
    plan = await _plan(request, settings.max_upload_bytes)
    scenario = Scenario.model_validate(row.body)
    check_scenario(settings, scenario, "scenario.")
    analysis = await run_in_threadpool(_analysis_for, repo, scenario_id, analysis_id)
    out: Any = await run_in_threadpool(_evaluate, repo, scenario, scenario_id, plan, analysis, units)
    return out  # type: ignore[no-any-return]
