"""Request options and response of ``POST /api/v1/scenarios/{id}/evaluations`` (an agency's own plan)."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field


class PlanIn(BaseModel):
    """A speed-limit plan as JSON (the same numbers as the plan CSV), for clients that send JSON."""

    model_config = ConfigDict(extra="forbid")

    speed_limits_kmh: list[list[Annotated[float, Field(allow_inf_nan=False)]]] = Field(
        min_length=1, description="rows = steps, columns = the controlled segments (or every segment), km/h; "
        "150 or more = no limit")


class EvaluationOut(BaseModel):
    """A speed-limit plan re-simulated on the exact model of a scenario (not stored)."""

    scenario_id: str
    analysis_id: str | None = Field(description="the analysis whose MPC the share is against (the scenario's "
                                    "latest succeeded one unless ?analysis_id= names one); null when none")
    steps: int
    segments: list[int] = Field(description="the controlled segments, one plan column each")
    tts_veh_h: float = Field(description="total time spent under the plan, veh-h")
    delay_veh_h: float = Field(description="TTS - free-flow TTS under the plan, veh-h")
    uncontrolled_delay_veh_h: float
    freeflow_tts_veh_h: float
    controllable_congestion: float = Field(description="1 - delay / uncontrolled delay (the paper's CC of this plan)")
    delay_per_vehicle_min: float
    realizable_share: float | None = Field(
        description="(D_uc - D_plan) / (D_uc - D_mpc): the share of the MPC's delay reduction this plan realizes; "
        "null without a succeeded analysis or when the MPC removed no delay")
    mpc_delay_veh_h: float | None
    mpc_controllable_congestion: float | None
    bound: dict[str, Any] | None = Field(default=None, description="the analysis's bound report, when it has one")
    warnings: list[str] = Field(default_factory=list)
    figure: dict[str, Any] = Field(description="plotly figure JSON: time-space without control | the plan | the MPC "
                                   "(| the full-horizon optimum, when the analysis has one)")
