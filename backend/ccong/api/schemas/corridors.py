"""Bodies of /api/v1/corridors and /api/v1/scenarios: a corridor (its segments), a scenario's series, a full
scenario, and their answers. The request bodies are built from the engine's models (:mod:`ccong.scenario`),
with the service's narrower ranges."""

from __future__ import annotations

from copy import copy
from datetime import datetime
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ConfigDict, Field, create_model, field_validator
from pydantic.fields import FieldInfo

from ccong.api.schemas.common import Out, Page, Strict
from ccong.scenario import Scenario, Segment


def _from_engine(model: type[BaseModel], name: str, ranges: dict[str, tuple[float, float]] | None = None
                 ) -> tuple[Any, FieldInfo]:
    """The engine model's field ``name`` (its type, default and description, declared once there), with its
    range narrowed to ``ranges[name]`` where the service takes less than the engine (the range is appended to
    the description)."""
    field = model.model_fields[name]
    if ranges is None or name not in ranges:
        return field.annotation, copy(field)
    lo, hi = ranges[name]
    default = {} if field.is_required() else {"default": field.default}
    return field.annotation, Field(**default, ge=lo, le=hi, description=f"{field.description} ({lo:g}..{hi:g})")


#: the physical ranges the service takes of the engine's Segment fields
SEGMENT_RANGES: dict[str, tuple[float, float]] = {
    "v_free_kmh": (5, 200), "rho_cr_veh_km_lane": (1, 150), "alpha": (0.1, 10), "tau_s": (1, 600),
    "nu_km2_h": (0, 500), "kappa_veh_km_lane": (0.1, 500), "length_km": (0.01, 10), "lanes": (1, 12)}
#: the same of the Scenario's corridor-wide fields
CORRIDOR_RANGES: dict[str, tuple[float, float]] = {
    "capacity_veh_h_lane": (100, 4000), "rho_max_veh_km_lane": (10, 400), "step_s": (0.1, 600),
    "posted_speed_limit_kmh": (5, 200)}
#: the Scenario's fields of one analysis period (the rest is the corridor)
SERIES_FIELDS = ("steps", "demand_veh_h", "downstream", "on_ramps", "off_ramps", "initial_state")
_SERIES = {name: _from_engine(Scenario, name) for name in SERIES_FIELDS}


class _CorridorBase(Strict):
    name: str = Field(default="corridor", min_length=1, max_length=200)
    segments: list[SegmentIn] = Field(min_length=1, max_length=400)

    @field_validator("segments", mode="before")
    @classmethod
    def _segments_as_data(cls, v: Any) -> Any:
        """The engine's Segment objects (from a CSV table or an observed day) are checked as data."""
        if isinstance(v, list):
            return [s.model_dump() if isinstance(s, BaseModel) else s for s in v]
        return v


class _ScenarioInBase(Strict):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"name": "am peak", "steps": 6, "demand_veh_h": [3000, 3500, 4000, 4500, 4000, 3500]},
    ]})

    name: str | None = Field(default=None, max_length=200)


if TYPE_CHECKING:
    SegmentIn = Segment
    CorridorIn = _CorridorBase
    ScenarioIn = _ScenarioInBase
    ScenarioFullIn = _CorridorBase
else:  # built from the engine's models: each field, its type and its description declared once, in ccong.scenario
    SegmentIn = create_model(
        "SegmentIn", __base__=Segment, __module__=__name__,
        __doc__="A segment as the service takes it: the engine's bounds narrowed to physical ranges, so that values\n"
        "such as v_free_kmh = 5e-324 or tau_s = 1e-300 are refused here instead of diverging at step 1.",
        **{name: _from_engine(Segment, name, SEGMENT_RANGES) for name in SEGMENT_RANGES})
    _CorridorBase.model_rebuild()
    CorridorIn = create_model(
        "CorridorIn", __base__=_CorridorBase, __module__=__name__,
        __doc__="Geometry and METANET parameters of a corridor: a Scenario without its series.",
        **{name: _from_engine(Scenario, name, CORRIDOR_RANGES)
           for name in ("capacity_veh_h_lane", "rho_max_veh_km_lane", "step_s", "control_zone",
                        "posted_speed_limit_kmh")})
    ScenarioIn = create_model(
        "ScenarioIn", __base__=_ScenarioInBase, __module__=__name__,
        __doc__="The series of one analysis period on a corridor (demand and boundary).", **_SERIES)
    ScenarioFullIn = create_model(
        "ScenarioFullIn", __base__=CorridorIn, __module__=__name__,
        __doc__="A full scenario (corridor and series in one JSON, as ``ccong run`` reads it): POST /corridors "
        "stores\nthe corridor and the scenario (``scenario_id`` in the answer).",
        name=(str, Field(default="scenario", min_length=1, max_length=200)), **_SERIES)


CORRIDOR_FIELDS = tuple(CorridorIn.model_fields)


class CorridorOut(Out):
    id: str
    name: str
    n_segments: int
    length_km: float
    definition: dict[str, Any]
    created_at: datetime
    scenario_id: str | None = Field(default=None, description="set when the upload was a full scenario")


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


