"""Options of one controllable-congestion analysis (MPC horizons, solver limits, operational constraints)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ccong.controllers.posting import PostingRules
from ccong.controls import interventions_of
from ccong.controls.speed_limits import SPEED_LIMIT_MAX_KMH
from ccong.optimize.ipopt import MAX_CPU_S, MAX_ITER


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


class RampMeteringOptions(BaseModel):
    """Operational constraints of ramp metering (the intervention ``rm``)."""

    model_config = ConfigDict(extra="forbid")

    min_rate_veh_h: float = Field(default=0.0, ge=0, le=6000, description="lowest metering rate, veh/h")
    hold_steps: int | None = Field(default=None, ge=1, le=1000, description="a rate stays constant for H steps")
    max_queue_veh: float | None = Field(
        default=None, gt=0, le=10_000,
        description="longest queue at every queued ramp, veh (a spill-back limit); overrides the scenario's max_queue_veh",
    )


class AnalysisOptions(BaseModel):
    """How the receding-horizon MPC runs. Defaults are the paper's."""

    model_config = ConfigDict(extra="forbid")

    backend: Literal["casadi", "pyomo"] = "casadi"
    formulation: Literal["auto", "cap-inequality", "smooth", "binding-set"] = Field(
        default="auto",
        description="speed cap as inequality rows on the decided speed (fast), the paper's sm equality, "
        "binding-set (posted limits with a binding pattern, for difference constraints), or auto: "
        "cap-inequality unless a hold, spatial or temporal constraint is set, then binding-set",
    )
    np: int | None = Field(default=None, ge=1, le=400, description="prediction horizon Np, steps (default 40, or 2H)")
    nc: int | None = Field(default=None, ge=1, le=400, description="control horizon Nc, steps (default 5, or H)")
    starts: int = Field(default=1, ge=1, le=10, description="solve each window from this many cascade starts, keep the best")
    max_iter: int = Field(default=MAX_ITER, ge=1, le=1_000_000, description="IPOPT iterations per window")
    max_cpu_s: float = Field(default=MAX_CPU_S, gt=0, le=3600, description="IPOPT CPU seconds per window")
    relaxed_start: bool = Field(
        default=True,
        description="with hold, spatial or temporal constraints, start each window from the optimum without "
        "them (cap-inequality) made feasible; false = the paper's cascade only",
    )
    max_total_s: float | None = Field(default=None, gt=0, description="wall budget of the whole analysis, s")
    constraints: ConstraintOptions = Field(default_factory=ConstraintOptions)
    interventions: list[str] = Field(
        default_factory=lambda: ["vsl"], min_length=1, max_length=4,
        description="what the optimizer may control: vsl (variable speed limits), rm (ramp metering), or both",
    )
    ramp_metering: RampMeteringOptions = Field(default_factory=RampMeteringOptions)
    measure: str = Field(default="tts", description="the measure the optimizer minimises (tts, co2, fuel, ...)")
    controllers: list[str] = Field(
        default_factory=list, max_length=4,
        description="deployable controllers to run beside the MPC (mtfc, thresholds); the result gains "
        "controllers: {name: {delay_veh_h, controllable_congestion, realizable_share, constraints}}",
    )
    posting: PostingRules = Field(default_factory=PostingRules,
                                  description="what the controllers post: display step, minimum limit, hold")
    candidate_plans: Literal["auto", "none"] = Field(
        default="auto",
        description="auto: also run the MPC of each single intervention (when several are asked for) and the "
        "delay-optimal MPCs of those (when the measure is not tts), and report the best plan by the measure, since each "
        "is a plan of this problem; none: this analysis's MPC only. Every run is listed in the result's "
        "candidates",
    )
    fidelity: Literal["full", "screen"] = Field(
        default="full",
        description="full: the MPC as set; screen: a faster estimate (issue 30, ccong.screen: the MPC with Np x 1.5 and "
        "Nc = Np / 2: Np 60, Nc 30, a sixth of the windows), its plan re-simulated on the exact "
        "model like every plan; the summary carries fidelity and screen_error_points (the stated error)",
    )
    bound: Literal["none", "full-horizon"] = Field(
        default="none",
        description="also solve the whole period as one NLP (perfect foresight), warm-started from the MPC's "
        "plan, and report the gap in the result's bound",
    )

    @field_validator("interventions")
    @classmethod
    def _known_interventions(cls, names: list[str]) -> list[str]:
        return [c.key for c in interventions_of(names)]

    @field_validator("controllers")
    @classmethod
    def _known_controllers(cls, names: list[str]) -> list[str]:
        from ccong.controllers.names import controller_names

        return controller_names(names)

    @field_validator("measure")
    @classmethod
    def _known_measure(cls, name: str) -> str:
        from ccong.measures import objective_measure

        return objective_measure(name).key

    @property
    def resolved_formulation(self) -> str:
        """Difference constraints (hold, spatial, temporal) bound the *posted* limits. The cap-inequality
        formulation posts the decided desired speed, which cannot exceed V(rho); bounding its differences
        would force limits onto free-flowing segments next to a jam (measured: CC 0 and infeasible windows
        at S_spat = 5 km/h). With such constraints the limits themselves must be the variables: binding-set,
        which is exact like cap-inequality (the paper's smooth formulation spent hundreds of iterations per
        window on these runs)."""
        if self.formulation != "auto":
            return self.formulation
        c = self.constraints
        differences = (c.hold_steps, c.max_spatial_step_kmh, c.max_temporal_step_kmh)
        return "binding-set" if any(x is not None for x in differences) else "cap-inequality"

    @property
    def horizons(self) -> tuple[int, int]:
        """(Np, Nc): explicit values win; with a hold length H they default to (2H, H) as in the paper."""
        hold = self.constraints.hold_steps
        np_default, nc_default = (2 * hold, hold) if hold else (40, 5)
        n_p = self.np if self.np is not None else np_default
        n_c = self.nc if self.nc is not None else min(nc_default, n_p)
        return n_p, n_c

    @model_validator(mode="after")
    def _horizons(self) -> AnalysisOptions:
        n_p, n_c = self.horizons
        if n_c > n_p:
            raise ValueError(f"nc = {n_c} exceeds np = {n_p}; the control horizon must be <= the prediction horizon")
        return self
