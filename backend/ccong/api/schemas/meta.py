"""GET /api/v1/meta: what the service offers, as the dashboard reads it (the engine's registries)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field


class SettingOut(BaseModel):
    path: str = Field(description="the option's name in a sweep's parameter and in stored rows "
                                  "(bare for speed limits' constraints, else <options_key>.<field>)")
    options_key: str = Field(description="the key of its control's options in AnalysisOptions")
    field: str = Field(description="its field in those options")
    sweep: str = Field(description="its name for `ccong sensitivity --constraint`")
    flag: str = Field(description="its CLI flag, without the dashes")
    label: str
    axis: str = Field(description="axis label of a sensitivity chart ({speed}: the display unit of speeds)")
    unit: str = Field(description="metric unit; km/h converts for display")
    type: Literal["int", "float"]
    help: str
    default: float | None
    minimum: float | None
    maximum: float | None
    control: str = Field(description="the control kind it belongs to")


class ControlOut(BaseModel):
    key: str = Field(description="its name in options.interventions")
    label: str
    choice: str = Field(description="the form's checkbox label")
    short: str
    phrase: str
    unit: str
    axis: Literal["zone", "ramps"] = Field(description="one value per controlled segment (zone) or metered ramp (ramps)")
    field: str = Field(description="the result field holding its applied plan")
    figure: str | None = Field(description="its own figure, beside control-fields")
    enters: str
    options_key: str
    unavailable: str = Field(description="why a corridor cannot carry it, and what to set")
    settings: list[SettingOut]


class MeasureOut(BaseModel):
    key: str
    label: str
    unit: str
    objective: bool = Field(description="whether options.measure may name it")
    decimals: int
    controllable_key: str = Field(description="the summary field of its controllable share")


class CorridorFormatOut(BaseModel):
    extension: str
    description: str
    companion: str | None


class ArrayFormatOut(BaseModel):
    extension: str
    description: str


class SourceFormatOut(BaseModel):
    key: str
    description: str
    files: list[str]
    makes: str


class FormatsOut(BaseModel):
    corridor: list[CorridorFormatOut]
    array: list[ArrayFormatOut]
    source: list[SourceFormatOut]


class FigureOut(BaseModel):
    name: str = Field(description="GET /analyses/{id}/figures/{name}")
    title: str
    controls: list[str] = Field(description="the control kinds whose own figure it is")


class FidelityOut(BaseModel):
    key: str = Field(description="its value of options.fidelity")
    label: str
    description: str
    error_points: float | None = Field(description="its stated error of controllable congestion against the full "
                                       "MPC, percentage points (null: the full MPC itself)")
    error_basis: str | None = Field(description="where that error comes from")


class MetaOut(BaseModel):
    controls: list[ControlOut]
    measures: list[MeasureOut]
    formats: FormatsOut
    figures: list[FigureOut]
    constraints: list[SettingOut] = Field(description="every control's settings: what a constraint sweep can vary")
    fidelities: list[FidelityOut] = Field(description="the choices of options.fidelity (the default first): the "
                                          "full MPC and the screening estimate with its stated error")
