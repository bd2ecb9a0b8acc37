"""Charts over all of an agency's finished analyses."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response

from ccong.api.deps import RepoDep
from ccong.api.schemas import Units
from ccong.api.stored_figures import FigureJson, decision_chart

router = APIRouter(tags=["charts"])


@router.get(
    "/decision-chart",
    response_model=dict[str, Any],
    summary="Congestion vs controllability over all finished analyses (plotly figure JSON)",
    description="x: delay per vehicle (min), y: controllable congestion; quadrants: no action needed / "
    "deploy ATM / consider capacity.",
)
def get_decision_chart(repo: RepoDep, units: Units = "metric") -> dict[str, Any] | Response:
    return FigureJson(decision_chart(repo, units))
