"""What the sweeps' routes do apart from HTTP: each value's scenario and options, a sweep's status and table (an
ensemble's range of controllable congestion)."""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from ccong.analysis.options import AnalysisOptions
from ccong.analysis.sweeps import SERVICE_COLUMNS, fidelity_of
from ccong.api.http.errors import ApiError
from ccong.api.schemas.sweeps import CONSTRAINT_PARAMETERS, SweepOut, SweepRow, SweepStatus
from ccong.db.models import TERMINAL, AnalysisStatus, Sweep
from ccong.db.repo import Repo
from ccong.scenario import Scenario


def scaled_peak(scenario: Scenario, peak: float) -> Scenario:
    """The scenario with its demand scaled so that its maximum is ``peak`` veh/h."""
    top = max(scenario.demand_veh_h)
    if top <= 0:
        raise ApiError(422, "the scenario's demand is zero at every step; a peak-demand sweep needs demand", "values")
    body = scenario.model_dump(mode="json")
    body["demand_veh_h"] = [d * peak / top for d in scenario.demand_veh_h]
    body["name"] = f"{scenario.name} peak {peak:g} veh/h"
    return Scenario.model_validate(body)


def sweep_options(options: AnalysisOptions, parameter: str, value: float, index: int) -> AnalysisOptions:
    assert parameter in CONSTRAINT_PARAMETERS
    data = options.model_dump(mode="json")
    data["constraints"][parameter] = value  # the options model makes a whole hold_steps an int
    try:
        return AnalysisOptions.model_validate(data)
    except ValidationError as e:
        first = e.errors()[0]
        msg = str(first.get("msg", "")).removeprefix("Value error, ")
        raise ApiError(422, f"values[{index}] = {value:g} is not a valid {parameter}: {msg}", f"values[{index}]") from e


def sweep_status(counts: dict[str, int]) -> SweepStatus:
    total = sum(counts.values())
    if counts.get(AnalysisStatus.QUEUED, 0) == total:
        return AnalysisStatus.QUEUED
    if counts.get(AnalysisStatus.QUEUED, 0) or counts.get(AnalysisStatus.RUNNING, 0):
        return AnalysisStatus.RUNNING
    for s in TERMINAL:
        if counts.get(s, 0) == total:
            return s
    return "partial"


def sweep_out(repo: Repo, sweep: Sweep) -> SweepOut:
    analyses = list(repo.sweep_analyses(sweep.id))
    summaries = repo.summaries([a.id for a in analyses])
    counts: dict[str, int] = {}
    rows: list[SweepRow] = []
    for a in analyses:
        counts[a.status] = counts.get(a.status, 0) + 1
        summ = summaries.get(a.id) if a.status == AnalysisStatus.SUCCEEDED else None
        value = float(a.sweep_value if a.sweep_value is not None else 0.0)
        row: dict[str, Any] = {"analysis_id": a.id, "value": value, "status": a.status,
                               "error": a.error if a.status == AnalysisStatus.FAILED else None}
        if sweep.parameter == "peak_demand_veh_h":
            row["peak_demand_veh_h"] = value
        if summ:
            row.update({k: summ.get(k) for k in SERVICE_COLUMNS}, **fidelity_of(summ))
        rows.append(SweepRow(**row))
    return SweepOut(
        id=sweep.id,
        parameter=sweep.parameter,
        values=list(sweep.values),
        builtin=sweep.builtin,
        scenario_id=sweep.scenario_id,
        options=sweep.options,
        status=sweep_status(counts),
        counts=counts,
        analyses=[a.id for a in analyses],
        table=rows,
        controllable_congestion_range=_member_range(rows) if sweep.parameter == "ensemble_member" else None,
        created_at=sweep.created_at,
    )


def _member_range(rows: list[SweepRow]) -> dict[str, Any] | None:
    """The range of an ensemble sweep's CC over its members' analyses that succeeded (None before any did)."""
    from ccong.analysis.ensemble_run import cc_range

    done = [{"member": int(r.value), "analysis_id": r.analysis_id, "controllable_congestion": cc}
            for r in rows if r.status == AnalysisStatus.SUCCEEDED
            and (cc := getattr(r, "controllable_congestion", None)) is not None]
    if not done:
        return None
    return {**cc_range(done), "complete": len(done) == len(rows)}
