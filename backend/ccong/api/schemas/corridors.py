"""Request and response bodies of /api/v1 (apart from the ORM models). Request bodies forbid unknown
fields, so a misspelt field answers 422 naming it."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    field_validator,
)

from ccong.api.schemas.common import Out, Page, Strict
from ccong.scenario import ControlZone, InitialState, OffRamp, OnRamp, Segment

# ---- corridors and scenarios ----


class SegmentIn(Segment):
    """A segment as the service takes it: the engine's bounds narrowed to physical ranges, so that values
    such as v_free_kmh = 5e-324 or tau_s = 1e-300 are refused here instead of diverging at step 1."""

    v_free_kmh: float = Field(ge=5, le=200, description="free-flow speed, km/h (5..200)")
    rho_cr_veh_km_lane: float = Field(ge=1, le=150, description="critical density, veh/km/lane (1..150)")
    alpha: float = Field(ge=0.1, le=10, description="exponent of the fundamental diagram (0.1..10)")
    tau_s: float = Field(ge=1, le=600, description="relaxation time, s (1..600; the paper's is 18)")
    nu_km2_h: float = Field(ge=0, le=500, description="anticipation constant, km^2/h (0..500)")
    kappa_veh_km_lane: float = Field(ge=0.1, le=500, description="anticipation offset, veh/km/lane (0.1..500)")
    length_km: float = Field(ge=0.01, le=10, description="segment length, km (0.01..10)")
    lanes: float = Field(ge=1, le=12, description="lanes (1..12); fractional where the count changes inside the segment")


class CorridorIn(Strict):
    """Geometry and METANET parameters of a corridor: a Scenario without its series."""

    name: str = Field(default="corridor", min_length=1, max_length=200)
    segments: list[SegmentIn] = Field(min_length=1, max_length=400)
    capacity_veh_h_lane: float = Field(default=2400.0, ge=100, le=4000, description="Q, veh/h/lane (100..4000)")
    rho_max_veh_km_lane: float = Field(default=180.0, ge=10, le=400, description="jam density, veh/km/lane (10..400)")
    step_s: float = Field(default=10.0, ge=0.1, le=600, description="time step, s (0.1..600)")
    control_zone: ControlZone
    posted_speed_limit_kmh: float | None = Field(default=None, ge=5, le=200, description="km/h (5..200)")

    @field_validator("segments", mode="before")
    @classmethod
    def _segments_as_data(cls, v: Any) -> Any:
        """The engine's Segment objects (from a CSV table or an observed day) are checked as data."""
        if isinstance(v, list):
            return [s.model_dump() if isinstance(s, BaseModel) else s for s in v]
        return v


CORRIDOR_FIELDS = tuple(CorridorIn.model_fields)


class CorridorOut(Out):
    id: str
    name: str
    n_segments: int
    length_km: float
    definition: dict[str, Any]
    created_at: datetime
    scenario_id: str | None = Field(default=None, description="set when the upload was a full scenario")


class ScenarioIn(Strict):
    """The series of one analysis period on a corridor (demand and boundary)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"name": "am peak", "steps": 6, "demand_veh_h": [3000, 3500, 4000, 4500, 4000, 3500]},
    ]})

    name: str | None = Field(default=None, max_length=200)
    steps: int = Field(ge=1, le=100_000)
    demand_veh_h: list[float]
    downstream: Literal["free"] | list[float] = "free"
    on_ramps: list[OnRamp] = Field(default_factory=list)
    off_ramps: list[OffRamp] = Field(default_factory=list)
    initial_state: InitialState | None = None


class ScenarioFullIn(CorridorIn):
    """A full scenario (corridor and series in one JSON, as ``ccong run`` reads it): POST /corridors stores
    the corridor and the scenario (``scenario_id`` in the answer)."""

    name: str = Field(default="scenario", min_length=1, max_length=200)
    steps: int = Field(ge=1, le=100_000)
    demand_veh_h: list[float]
    downstream: Literal["free"] | list[float] = "free"
    on_ramps: list[OnRamp] = Field(default_factory=list)
    off_ramps: list[OffRamp] = Field(default_factory=list)
    initial_state: InitialState | None = None


class ScenarioOut(Out):
    id: str
    corridor_id: str | None
    name: str
    source: str
    steps: int
    step_s: float
    n_segments: int
    created_at: datetime
    warnings: list[str] = Field(default_factory=list)


class StabilityOut(BaseModel):
    """A fit's stability check (``ccong.calibration.stability``): each fitted parameter of each segment and
    each ramp series moved by -+``perturbation``, the exact model re-run on the observed day."""

    model_config = ConfigDict(extra="allow")

    perturbation: float = Field(description="the change tried, as a share of each value (0.02 = 2 %)")
    tried: int = Field(description="runs tried: 2 per parameter per segment and 2 per ramp series")
    diverged: int = Field(description="runs whose density left [0, rho_max] or turned non-finite")
    stable: bool = Field(description="false flags a fit on a stability edge: some change diverged")
    worst: dict[str, Any] | None = Field(
        default=None, description="the change that broke first (segment, parameter, sign, step, at_segment), or "
        "when none diverged the one that moved the model's TTS most (tts_change)")
    diverged_by_parameter: dict[str, int] = Field(default_factory=dict)
    diverging: list[dict[str, Any]] = Field(default_factory=list, description="each diverging change")


class FitReportOut(BaseModel):
    """The uncontrolled model against the uploaded observed day, as ``ccong simulate --observed`` reports it."""

    model_config = ConfigDict(extra="allow")

    tts_error: float = Field(description="|TTS model - TTS observed| / TTS observed")
    mape_speed: float
    mape_density: float
    tts_observed_veh_h: float
    tts_simulated_veh_h: float
    segment_mape_speed: list[float] = Field(default_factory=list)
    segment_mape_density: list[float] = Field(default_factory=list)
    stability: StabilityOut | None = Field(default=None, description="the fit's stability check")


class ObservedOut(BaseModel):
    """What an observed scenario came from: its observed rows, segments, files and the fit report."""

    model_config = ConfigDict(extra="allow")

    fit_report: FitReportOut | None = Field(default=None, description="None when the model could not run")


class ScenarioDetail(ScenarioOut):
    scenario: dict[str, Any]
    observed: ObservedOut | None = Field(
        default=None, description="an observed scenario: steps (its observed rows, one more than the scenario's steps), segments, the files its observed fields came from and its fit report")


# ---- analyses ----






















class CorridorList(Page):
    items: list[CorridorOut]


class ScenarioList(Page):
    items: list[ScenarioOut]


# ---- sweeps ----
























