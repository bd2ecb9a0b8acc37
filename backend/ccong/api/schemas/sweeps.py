"""Bodies of /api/v1/sweeps: a submission (one parameter, its values), a sweep with its table of analyses."""

from __future__ import annotations

from datetime import datetime
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model, model_validator

from ccong.analysis.options import AnalysisOptions
from ccong.analysis.sweeps import SWEEP_COLUMNS
from ccong.api.schemas.common import (
    CALLBACK_DESCRIPTION,
    ONE_SOURCE,
    BuiltinName,
    CallbackUrl,
    Out,
    Page,
    Strict,
    check_one_source,
)
from ccong.db.models import AnalysisStatus

SweepParameter = Literal[
    "peak_demand_veh_h", "hold_steps", "min_speed_limit_kmh", "max_spatial_step_kmh", "max_temporal_step_kmh",
    "ensemble_member",
]


CONSTRAINT_PARAMETERS = ("hold_steps", "min_speed_limit_kmh", "max_spatial_step_kmh", "max_temporal_step_kmh")


SweepFigure = Literal["delay-bars"]


#: a sweep's status: its analyses' one status, running while any is queued or running, else partial
SweepStatus = AnalysisStatus | Literal["partial"]


class SweepCreate(Strict):
    model_config = ConfigDict(extra="forbid", json_schema_extra={**ONE_SOURCE, "examples": [
        {"builtin": "synthetic-bottleneck", "steps": 120, "values": [5000, 5500, 6000], "options": {"np": 20, "nc": 5}},
        {"builtin": "synthetic-bottleneck", "parameter": "hold_steps", "values": [1, 3, 6]},
    ]})

    scenario_id: str | None = None
    builtin: BuiltinName | None = None
    steps: int | None = Field(default=None, ge=1, le=720, description="built-in only")
    peak_demand_veh_h: float | None = Field(
        default=None, ge=0, le=20_000, description="built-in only: the peak of a constraint sweep (default 5500)"
    )
    parameter: SweepParameter = Field(
        default="peak_demand_veh_h",
        description="peak_demand_veh_h (a stored scenario's demand is scaled so its maximum is the value), a "
        "constraint of options.constraints, or ensemble_member: the same analysis on each member of a calibration "
        "ensemble (scenario_ids), reported as controllable_congestion_range",
    )
    scenario_ids: list[str] | None = Field(
        default=None, min_length=1, max_length=50,
        description="parameter ensemble_member only: the observed scenarios of the ensemble's kept members (the day "
        "uploaded once per member-NN.json of `ccong calibrate --ensemble`), one per value (the member numbers)")
    values: list[Annotated[float, Field(allow_inf_nan=False)]] = Field(min_length=1, max_length=200)
    options: AnalysisOptions = Field(default_factory=AnalysisOptions)
    callback_url: CallbackUrl | None = Field(default=None, description=CALLBACK_DESCRIPTION.format(
        what="sweep (once every analysis of it has ended)"))

    @model_validator(mode="after")
    def _check(self) -> SweepCreate:
        if self.parameter == "ensemble_member":
            if self.scenario_ids is None or self.scenario_id is not None or self.builtin is not None:
                raise ValueError("an ensemble_member sweep runs on scenario_ids (one observed scenario per member), "
                                 "not on scenario_id or builtin")
            if len(self.scenario_ids) != len(self.values):
                raise ValueError(f"scenario_ids has {len(self.scenario_ids)} scenarios but values {len(self.values)} "
                                 "member numbers: give one member number per scenario")
            if any(v != int(v) or v < 0 for v in self.values):
                raise ValueError("values: ensemble member numbers are whole numbers >= 0")
            if self.steps is not None or self.peak_demand_veh_h is not None:
                raise ValueError("steps and peak_demand_veh_h apply to a builtin scenario only")
        elif self.scenario_ids is not None:
            raise ValueError("scenario_ids is for parameter ensemble_member only; give scenario_id or builtin")
        else:
            check_one_source(self.scenario_id, self.builtin, self.peak_demand_veh_h if self.scenario_id else None,
                          self.steps)
        if self.parameter == "peak_demand_veh_h" and self.peak_demand_veh_h is not None:
            raise ValueError("peak_demand_veh_h is the swept parameter; give the peaks in values")
        if self.parameter == "peak_demand_veh_h" and any(v < 0 for v in self.values):
            raise ValueError("values: peak demands are flows >= 0 veh/h")
        if self.parameter == "hold_steps" and any(v != int(v) or v < 1 for v in self.values):
            raise ValueError("values: hold_steps are whole numbers of steps >= 1")
        if len(set(self.values)) != len(self.values):
            raise ValueError("values contains duplicates; give each value once")
        return self


class _SweepRowBase(BaseModel):
    analysis_id: str
    value: float
    status: str
    peak_demand_veh_h: float | None = None
    error: str | None = None


if TYPE_CHECKING:
    SweepRow = _SweepRowBase
else:  # one analysis of a sweep and, once it succeeded, the service's columns of ccong.analysis.sweeps.SWEEP_COLUMNS
    SweepRow = create_model(
        "SweepRow", __base__=_SweepRowBase,
        **{c.key: (float | None, Field(default=None, description=f"{c.key} ({c.unit or 'count'})"))
           for c in SWEEP_COLUMNS if c.in_service_table},
        # issue 30: as a study's rows, which fidelity the value's analysis ran and a screen's stated error
        fidelity=(Literal["full", "screen"] | None, Field(
            default=None, description="full (the MPC) or screen (a screening estimate within screen_error_points "
            "of the full MPC's CC); null until the analysis succeeded")),
        screen_error_points=(float | None, Field(
            default=None, description="a screen's stated error of its CC (points); null for a full MPC's")),
    )


class SweepOut(Out):
    id: str
    parameter: str
    values: list[float]
    builtin: str | None
    scenario_id: str | None
    options: dict[str, Any]
    status: SweepStatus
    counts: dict[str, int]
    analyses: list[str]
    table: list[SweepRow]
    controllable_congestion_range: dict[str, Any] | None = Field(
        default=None, description="parameter ensemble_member: min, median, max and width of the members' "
        "controllable congestion (fractions) over the analyses that succeeded, members (member, analysis_id, "
        "controllable_congestion) and complete (every member's analysis succeeded)")
    created_at: datetime


class SweepList(Page):
    items: list[SweepOut]
