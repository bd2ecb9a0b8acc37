"""Options of one controllable-congestion analysis (MPC horizons, solver limits, operational constraints,
what the deployable controllers post). Below the optimizer and the controllers: they import these, never
the other way round (``tests/unit/test_import_graph.py`` keeps it).

Posting rules (:class:`PostingRules`): a deployable controller computes a wish (a speed in km/h per
controlled segment, or "no limit"); the signs show only values of the display grid (10 km/h, or 5 mph
with ``units = "us"``), never below the minimum limit, and the posted field changes only at multiples of
the hold H (the same rule as the MPC's ``optimize.constraints.may_change``). "No limit" is posted as
``SPEED_LIMIT_MAX_KMH`` (150 km/h, above every free-flow speed: the signs are blank), which is exempt from
the display grid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, create_model, field_validator, model_validator

from ccong.interventions import CONTROLS, interventions_of
from ccong.interventions.base import DifferenceRules, rule_violations
from ccong.interventions.ramp_metering import RampMeteringOptions
from ccong.interventions.speed_limits import SPEED_LIMIT_MAX_KMH, ConstraintOptions
from ccong.units import KM_PER_MI

#: the longest prediction horizon a temporal bound raises the default to, steps (20 min of 10 s steps)
TEMPORAL_NP_MAX = 120


def temporal_ramp_steps(c: ConstraintOptions) -> int | None:
    """Steps a limit needs under the temporal bound (``max_temporal_step_kmh`` per step) to come down from no
    limit to the minimum limit; None without a temporal bound. A window shorter than this cannot see the gain
    of starting the ramp: at 2 km/h per step the full MPC with the paper's Np 40 left the synthetic bottleneck
    at peak 5500 uncontrolled (CC 0.07 %), with Np 60 it reached 54.59 % (docs/results/screen.md)."""
    step = c.max_temporal_step_kmh
    if not step:
        return None
    return int(np.ceil((SPEED_LIMIT_MAX_KMH - c.min_speed_limit_kmh) / step - 1e-9))


#: IPOPT iterations per window (the paper's limit)
MAX_ITER = 40_000
#: IPOPT CPU seconds per window
MAX_CPU_S = 180.0


@dataclass
class SolverLimits:
    """What one IPOPT solve may spend (``optimize.ipopt.ipopt_options`` turns it into IPOPT's options)."""

    max_iter: int = MAX_ITER
    max_cpu_s: float = MAX_CPU_S


#: the controllers ``--controllers`` and the API take (``ccong.controllers.CONTROLLERS`` maps them to code)
CONTROLLER_NAMES = ("mtfc", "thresholds")
#: other names users write for the same controllers
CONTROLLER_ALIASES = {"specialist": "thresholds", "threshold": "thresholds", "mcs": "thresholds"}


def controller_names(names: list[str] | str) -> list[str]:
    """Known controller names, in the order given, without repeats; ValueError names the known ones."""
    items = names.split(",") if isinstance(names, str) else list(names)
    out: list[str] = []
    for raw in items:
        key = CONTROLLER_ALIASES.get(raw.strip().lower(), raw.strip().lower())
        if not key:
            continue
        if key not in CONTROLLER_NAMES:
            raise ValueError(f"controller {raw!r} is unknown; use one of {', '.join(CONTROLLER_NAMES)} (e.g. mtfc,thresholds)")
        if key not in out:
            out.append(key)
    return out


#: the value that means "signs blank" (no limit), km/h
BLANK_KMH = SPEED_LIMIT_MAX_KMH


class PostingRules(BaseModel):
    """The operational constraints every controller posts under (defaults stated in docs/results/controllers.md)."""

    model_config = ConfigDict(extra="forbid")

    units: Literal["metric", "us"] = Field(default="metric", description="display grid: km/h (metric) or mph (us)")
    display_step: float | None = Field(
        default=None, gt=0, le=50, description="display step in the display unit (default 10 km/h, or 5 mph)")
    min_speed_limit_kmh: float = Field(default=20.0, ge=0, le=130, description="lowest limit a sign shows, km/h")
    hold_steps: int = Field(default=6, ge=1, le=1000, description="posted limits change only every H steps")

    @model_validator(mode="after")
    def _grid_has_a_value(self) -> PostingRules:
        if self.lowest_kmh >= BLANK_KMH:
            raise ValueError(f"min_speed_limit_kmh = {self.min_speed_limit_kmh:g} leaves no postable limit below "
                             f"{BLANK_KMH:g} km/h on the {self.step_kmh:g} km/h grid; lower it")
        return self

    @property
    def step_kmh(self) -> float:
        step = self.display_step if self.display_step is not None else (10.0 if self.units == "metric" else 5.0)
        return step * (KM_PER_MI if self.units == "us" else 1.0)

    @property
    def lowest_kmh(self) -> float:
        """The smallest grid value at or above the minimum limit, km/h."""
        return float(np.ceil(self.min_speed_limit_kmh / self.step_kmh - 1e-9) * self.step_kmh)

    def post(self, wish_kmh: np.ndarray) -> np.ndarray:
        """Wishes (km/h; >= BLANK_KMH or NaN = no limit) -> postable values: the nearest grid value,
        not below the lowest postable one; "no limit" stays blank."""
        wish = np.asarray(wish_kmh, dtype=float)
        blank = ~np.isfinite(wish) | (wish >= BLANK_KMH - 1e-9)
        on_grid = np.maximum(np.round(np.where(blank, 0.0, wish) / self.step_kmh) * self.step_kmh, self.lowest_kmh)
        posted = np.where(blank | (on_grid >= BLANK_KMH - 1e-9), BLANK_KMH, on_grid)
        return np.asarray(posted, dtype=float)

    def off_grid(self, limits: np.ndarray, tol: float = 1e-6) -> float:
        """Largest distance of a posted (non-blank) value from the display grid, km/h (0 = all on it)."""
        lim = np.asarray(limits, dtype=float)
        shown = lim[lim < BLANK_KMH - 1e-9]
        if shown.size == 0:
            return 0.0
        dist = np.abs(shown - np.round(shown / self.step_kmh) * self.step_kmh)
        return float(dist.max()) if dist.max() > tol else 0.0

    def broken(self, limits: np.ndarray) -> dict[str, float]:
        """Every posted rule the field breaks (hold, minimum, display grid), {} when it obeys all."""
        lim = np.asarray(limits, dtype=float)
        out = rule_violations(lim, np.full(lim.shape[1:], self.min_speed_limit_kmh),
                              np.full(lim.shape[1:], SPEED_LIMIT_MAX_KMH), DifferenceRules(hold_steps=self.hold_steps),
                              names=("min_speed_limit", "max_speed_limit"))
        grid = self.off_grid(limits)
        if grid:
            out["display_step"] = grid
        return out


class _AnalysisOptions(BaseModel):
    """How the receding-horizon MPC runs. Defaults are the paper's. Each control kind adds its options
    under its ``options_key`` (``AnalysisOptions`` below): ``constraints`` (speed limits),
    ``ramp_metering``, ..."""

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
    if TYPE_CHECKING:  # the fields of the kinds' options (added from the registry below), typed for mypy
        constraints: ConstraintOptions = Field(default_factory=ConstraintOptions)
        ramp_metering: RampMeteringOptions = Field(default_factory=RampMeteringOptions)
    interventions: list[str] = Field(
        default_factory=lambda: ["vsl"], min_length=1, max_length=4,
        description="what the optimizer may control: vsl (variable speed limits), rm (ramp metering), or both",
    )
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
        description="full: the MPC as set; screen: a faster estimate (issue 30, ccong.analysis.screen: the MPC with "
        "Np x 1.5 and Nc = Np / 2: Np 60, Nc 30, a sixth of the windows, each window a condensed problem over "
        "100 s control blocks for the delay measure), its plan re-simulated on the exact "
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
        """(Np, Nc): explicit values win; with a hold length H they default to (2H, H) as in the paper; under a
        temporal bound the default Np covers the limits' ramp (``temporal_ramp_steps``, at most
        ``TEMPORAL_NP_MAX``), Nc keeps its default."""
        n_p, n_c = self.paper_horizons
        if self.np is None:
            ramp = temporal_ramp_steps(self.constraints)
            if ramp is not None and ramp > n_p:
                n_p = min(TEMPORAL_NP_MAX, ramp)
                if hold := self.constraints.hold_steps:  # whole hold blocks, as 2H is
                    n_p = max(2 * hold, -(-n_p // hold) * hold)
        return n_p, n_c

    @property
    def paper_horizons(self) -> tuple[int, int]:
        """(Np, Nc) before a temporal bound's ramp raises Np: explicit values, else (2H, H) with a hold length
        H, else the paper's (40, 5)."""
        hold = self.constraints.hold_steps
        np_default, nc_default = (2 * hold, hold) if hold else (40, 5)
        n_p = self.np if self.np is not None else np_default
        n_c = self.nc if self.nc is not None else min(nc_default, n_p)
        return n_p, n_c

    def horizon_notes(self) -> list[str]:
        """What a result says about its prediction horizon under a temporal bound."""
        ramp = temporal_ramp_steps(self.constraints)
        n_p = self.horizons[0]
        if ramp is None or ramp <= self.paper_horizons[0]:
            return []
        if self.np is None:
            capped = f" (capped at {TEMPORAL_NP_MAX})" if ramp > TEMPORAL_NP_MAX else ""
            return [f"the prediction horizon is {n_p} steps, not {self.paper_horizons[0]}: a limit needs {ramp} steps "
                    f"to ramp from {SPEED_LIMIT_MAX_KMH:g} km/h down to the minimum limit under the temporal bound, "
                    f"and a shorter horizon cannot see the gain of starting that ramp{capped}"]
        return [f"np = {n_p} is shorter than the {ramp} steps a limit needs to ramp from {SPEED_LIMIT_MAX_KMH:g} km/h "
                "down to the minimum limit under the temporal bound: the MPC may not see the gain of starting that "
                "ramp (leave np unset for a horizon that covers it)"]

    @model_validator(mode="after")
    def _horizons(self) -> _AnalysisOptions:
        n_p, n_c = self.horizons
        if n_c > n_p:
            raise ValueError(f"nc = {n_c} exceeds np = {n_p}; the control horizon must be <= the prediction horizon")
        return self


def _control_fields() -> dict[str, Any]:
    return {c.options_key: (c.options_model, Field(default_factory=c.options_model, description=f"options of {c.key} ({c.phrase})"))
            for c in CONTROLS.values()}


if TYPE_CHECKING:
    AnalysisOptions = _AnalysisOptions
else:
    #: the analysis options: the common fields and one field per registered control kind
    AnalysisOptions = create_model("AnalysisOptions", __base__=_AnalysisOptions, __module__=__name__,
                                   __doc__=_AnalysisOptions.__doc__, **_control_fields())

__all__ = ["AnalysisOptions", "ConstraintOptions", "RampMeteringOptions"]
