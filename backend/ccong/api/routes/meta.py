"""GET /api/v1/meta: the lists the dashboard offers (control kinds with their settings, measures, file
formats, figures, the constraints a sweep can vary), read from the engine's registries so that a new
control or measure appears without a change to the frontend."""

from __future__ import annotations

from typing import Any, Literal

from annotated_types import Ge, Gt, Le, Lt
from fastapi import APIRouter
from pydantic import BaseModel, Field

from ccong import figures
from ccong.api.deps import AgencyDep
from ccong.controls import CONTROLS, ControlKind, ControlOption
from ccong.io.formats import ARRAY_FORMATS, CORRIDOR_FORMATS, SOURCE_FORMATS
from ccong.measures import MEASURES

router = APIRouter(tags=["meta"])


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


class MetaOut(BaseModel):
    controls: list[ControlOut]
    measures: list[MeasureOut]
    formats: FormatsOut
    figures: list[FigureOut]
    constraints: list[SettingOut] = Field(description="every control's settings: what a constraint sweep can vary")


def _limits(kind: ControlKind, o: ControlOption) -> tuple[float | None, float | None, float | None]:
    info = kind.options_model.model_fields[o.field]
    low = high = None
    for m in info.metadata:
        if isinstance(m, Ge | Gt):
            low = float(m.ge if isinstance(m, Ge) else m.gt)  # type: ignore[arg-type]
        if isinstance(m, Le | Lt):
            high = float(m.le if isinstance(m, Le) else m.lt)  # type: ignore[arg-type]
    default = info.default if isinstance(info.default, int | float) else None
    return default, low, high


def _setting(kind: ControlKind, o: ControlOption) -> SettingOut:
    default, low, high = _limits(kind, o)
    return SettingOut(path=kind.option_path(o), options_key=kind.options_key, field=o.field, sweep=o.sweep, flag=o.flag,
                      label=o.label, axis=o.axis, unit=o.unit, type="int" if o.type is int else "float", help=o.help,
                      default=default, minimum=low, maximum=high, control=kind.key)


def meta() -> MetaOut:
    """The registries as the dashboard reads them."""
    controls = [ControlOut(key=c.key, label=c.label, choice=c.choice, short=c.short, phrase=c.phrase, unit=c.unit,
                           axis=c.axis, field=c.field, figure=c.figure, enters=c.enters, options_key=c.options_key,
                           unavailable=c.unavailable, settings=[_setting(c, o) for o in c.settings])
                for c in CONTROLS.values()]
    measures = [MeasureOut(key=m.key, label=m.label, unit=m.unit, objective=m.objective, decimals=m.decimals,
                           controllable_key=m.controllable_key) for m in MEASURES.values()]
    formats = FormatsOut(
        corridor=[CorridorFormatOut(extension=f.extension, description=f.description, companion=f.companion)
                  for f in CORRIDOR_FORMATS.values()],
        array=[ArrayFormatOut(extension=f.extension, description=f.description) for f in ARRAY_FORMATS.values()],
        source=[SourceFormatOut(key=f.key, description=f.description, files=list(f.files), makes=f.makes)
                for f in SOURCE_FORMATS.values()])
    shown = [FigureOut(name=n, title=figures.TITLES.get(n, n), controls=[c.key for c in CONTROLS.values() if c.figure == n])
             for n in figures.NAMES]
    return MetaOut(controls=controls, measures=measures, formats=formats, figures=shown,
                   constraints=[s for c in controls for s in c.settings])


@router.get("/meta", response_model=MetaOut, summary="What the service offers: controls, measures, formats, figures, constraints",
            description="The engine's registries: each control kind with its settings (the form's fields), each "
            "measure (the objective's choices), the corridor, array and source file formats, the analysis "
            "figures, and every setting a constraint sweep can vary.")
def get_meta(agency_id: AgencyDep) -> dict[str, Any]:
    return meta().model_dump()
