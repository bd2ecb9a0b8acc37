"""Variable speed limits on the control zone: one limit per controlled segment and step, km/h, capping
the desired speed of METANET's speed equation (paper, eqs. V, V-smooth)."""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ccong.interventions.base import ControlKind, ControlOption, DifferenceRules
from ccong.model.metanet import SPEED_LIMIT, Params

#: speed limits at or above this value are "no limit" (above every free-flow speed), km/h
SPEED_LIMIT_MAX_KMH = 150.0
#: constant-limit starts of the paper's cascade, after the measured mean speed, km/h
CONSTANT_STARTS_KMH = (SPEED_LIMIT_MAX_KMH, 130.0, 100.0, 70.0, 50.0)


class ConstraintOptions(BaseModel):
    """Operational constraints of the paper's section "Operational Constraints"; None = inactive."""

    model_config = ConfigDict(extra="forbid")

    hold_steps: int | None = Field(default=None, ge=1, le=1000, description="H: a limit stays constant for H steps")
    min_speed_limit_kmh: float = Field(default=0.0, ge=0, description="U_min, km/h")
    max_spatial_step_kmh: float | None = Field(
        default=None, ge=0, description="S_spat: |u(l) - u(l+1)| bound between adjacent segments, km/h"
    )
    max_temporal_step_kmh: float | None = Field(
        default=None, ge=0, description="S_temp: |u_t - u_t+1| bound per step, km/h"
    )

    @model_validator(mode="after")
    def _feasible(self) -> ConstraintOptions:
        if self.min_speed_limit_kmh > SPEED_LIMIT_MAX_KMH:
            raise ValueError(
                f"min_speed_limit_kmh = {self.min_speed_limit_kmh:g} is above the upper bound of every limit "
                f"({SPEED_LIMIT_MAX_KMH:g} km/h); choose a value in 0..{SPEED_LIMIT_MAX_KMH:g}"
            )
        return self


def _bounds(p: Params, options: Any) -> tuple[np.ndarray, np.ndarray]:
    m = max(p.n_controlled, 0)
    return np.full(m, options.constraints.min_speed_limit_kmh), np.full(m, SPEED_LIMIT_MAX_KMH)


def _levels(p: Params, v0: Any) -> list[tuple[str, np.ndarray]]:
    m = max(p.n_controlled, 0)
    out = [("mean-speed", np.full(m, float(np.mean(v0))))]
    return out + [(f"const-{value:g}", np.full(m, value)) for value in CONSTANT_STARTS_KMH]


def _rules(options: Any) -> DifferenceRules:
    c = options.constraints
    return DifferenceRules(c.hold_steps, c.max_temporal_step_kmh, c.max_spatial_step_kmh)


SPEED_LIMITS = ControlKind(
    key="vsl",
    label="Speed limits",
    unit="km/h",
    input=SPEED_LIMIT,
    enters="speed equation: the desired speed is min(V(rho), limit) on the control zone",
    field="speed_limits",
    size=lambda p: max(p.n_controlled, 0),
    bounds=_bounds,
    neutral=lambda p: np.full(max(p.n_controlled, 0), SPEED_LIMIT_MAX_KMH),
    start_levels=_levels,
    rules=_rules,
    colorscale="RdYlGn",
    options_key="constraints",
    options_model=ConstraintOptions,
    axis="zone",
    short="VSL",
    phrase="speed limits",
    choice="Variable speed limits (VSL)",
    available=lambda p: p.n_controlled > 0,
    unavailable="the control zone is empty; set control_zone",
    entry="speed-cap",
    figure="speed-limits",
    settings=(
        ControlOption("hold_steps", "hold-steps", "hold", "Hold length H", "hold length H (steps)", "steps", int,
                      "H: limits stay constant for H steps"),
        ControlOption("min_speed_limit_kmh", "min-speed-limit", "min-speed", "Lowest speed limit",
                      "minimum speed limit ({speed})", "km/h", float, "U_min, km/h"),
        ControlOption("max_spatial_step_kmh", "max-spatial-step", "spatial", "Largest change between adjacent segments",
                      "spatial smoothness bound ({speed} per segment)", "km/h", float,
                      "S_spat, km/h between adjacent segments"),
        ControlOption("max_temporal_step_kmh", "max-temporal-step", "temporal", "Largest change per step",
                      "temporal smoothness bound ({speed} per step)", "km/h", float, "S_temp, km/h per step"),
    ),
    aliases=("speed_limits", "speed-limits"),
)
