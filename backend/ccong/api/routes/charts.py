"""Charts over all of an agency's finished analyses."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response

from ccong.api.deps import RepoDep
from ccong.api.http import caching
from ccong.api.schemas.common import Units
from ccong.api.services.figures import FigureJson, decision_chart, decision_chart_tag

router = APIRouter(tags=["charts"])


@router.get(
    "/decision-chart",
    response_model=dict[str, Any],
    summary="Congestion vs controllability over all finished analyses (plotly figure JSON)",
    description="x: delay per vehicle (min), y: controllable congestion; quadrants: no action needed / "
    "deploy ATM / consider capacity. The answer carries an ETag that changes whenever an analysis succeeds "
    "or is deleted: `If-None-Match` with it answers 304 while the chart is unchanged.",
    responses={304: {"description": "the chart is unchanged since the ETag sent"}},
)
def get_decision_chart(repo: RepoDep, units: Units = "metric",
                       if_none_match: caching.IfNoneMatch = None) -> dict[str, Any] | Response:
    key, tag = decision_chart_tag(repo, units)
    headers = caching.revalidated_headers(tag)
    if caching.matches(tag, if_none_match):
        return Response(status_code=304, headers=headers)
    return FigureJson(decision_chart(repo, units, key), headers=headers)
