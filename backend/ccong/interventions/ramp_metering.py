"""Ramp metering: one metering rate per metered on-ramp and step, veh/h, capping the ramp's served flow
min(d + w/delta, rate, C (rho_max - rho)/(rho_max - rho_cr)), which enters the density equation of its
merge segment (``model.metanet.ramp_outflow``). Only on-ramps with a capacity (queued ramps) can be
metered; the rate ranges over [minimum rate, capacity], and the capacity means no metering."""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ccong.interventions.base import ControlKind, ControlOption, DifferenceRules
from ccong.model.metanet import RAMP_RATE, Params


class RampMeteringOptions(BaseModel):
    """Operational constraints of ramp metering (the intervention ``rm``)."""

    model_config = ConfigDict(extra="forbid")

    min_rate_veh_h: float = Field(default=0.0, ge=0, le=6000, description="lowest metering rate, veh/h")
    hold_steps: int | None = Field(default=None, ge=1, le=1000, description="a rate stays constant for H steps")
    max_queue_veh: float | None = Field(
        default=None, gt=0, le=10_000,
        description="longest queue at every queued ramp, veh (a spill-back limit); overrides the scenario's max_queue_veh",
    )


def metered_capacity(p: Params) -> np.ndarray:
    return np.asarray(p.ramp_capacity_veh_h, dtype=float)[np.asarray(p.ramp_metered, dtype=bool)]


def _bounds(p: Params, options: Any) -> tuple[np.ndarray, np.ndarray]:
    cap = metered_capacity(p)
    return np.minimum(options.ramp_metering.min_rate_veh_h, cap), cap


def _levels(p: Params, v0: Any) -> list[tuple[str, np.ndarray]]:
    # the speed-limit levels of the cascade pair with no metering; metering enters from the solves
    return []


def _rules(options: Any) -> DifferenceRules:
    return DifferenceRules(options.ramp_metering.hold_steps, None, None)


RAMP_METERING = ControlKind(
    key="rm",
    label="Ramp metering rates",
    unit="veh/h",
    input=RAMP_RATE,
    enters="density equation: a metered on-ramp serves min(demand + queue/delta, rate, merge supply)",
    field="ramp_rates",
    size=lambda p: p.n_metered,
    bounds=_bounds,
    neutral=metered_capacity,
    start_levels=_levels,
    rules=_rules,
    colorscale="Blues",
    options_key="ramp_metering",
    options_model=RampMeteringOptions,
    axis="ramps",
    short="RM",
    phrase="ramp metering",
    choice="Ramp metering",
    available=lambda p: p.n_metered > 0,
    unavailable="the scenario has no on-ramp with a capacity, so no queue to meter: give on_ramps[j].capacity_veh_h "
                "(veh/h, e.g. 1800 per ramp lane) to the ramps to meter (and metered: true), or --ramp-capacity on the "
                "command line",
    entry="metered-rate",
    figure="ramp-queues",
    settings=(
        ControlOption("hold_steps", "ramp-hold-steps", "ramp-hold", "Rate held for", "metering-rate hold (steps)",
                      "steps", int, "metering rates stay constant for H steps"),
        ControlOption("min_rate_veh_h", "min-ramp-rate", "min-ramp-rate", "Lowest metering rate",
                      "minimum metering rate (veh/h)", "veh/h", float, "lowest metering rate, veh/h"),
        ControlOption("max_queue_veh", "max-ramp-queue", "max-ramp-queue", "Longest ramp queue",
                      "maximum ramp queue (veh)", "veh", float, "longest queue at each metered ramp, veh"),
    ),
    aliases=("ramp_metering", "ramp-metering"),
)
