"""GET /api/v1/meta's answer, read from the engine's registries: control kinds with their settings,
measures, file formats, figures, the constraints a sweep can vary and the fidelities of an analysis, so that a new control or measure
appears without a change to the frontend."""

from __future__ import annotations

from annotated_types import Ge, Gt, Le, Lt

from ccong import figures
from ccong.analysis.screen import FIDELITY_CHOICES
from ccong.api.schemas.meta import (
    ArrayFormatOut,
    ControlOut,
    CorridorFormatOut,
    FidelityOut,
    FigureOut,
    FormatsOut,
    MeasureOut,
    MetaOut,
    SettingOut,
    SourceFormatOut,
)
from ccong.interventions import CONTROLS, ControlKind, ControlOption
from ccong.io.formats import ARRAY_FORMATS, CORRIDOR_FORMATS, SOURCE_FORMATS
from ccong.measures import MEASURES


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
                   constraints=[s for c in controls for s in c.settings],
                   fidelities=[FidelityOut(key=f.key, label=f.label, description=f.description,
                                           error_points=f.error_points, error_basis=f.error_basis)
                               for f in FIDELITY_CHOICES])
