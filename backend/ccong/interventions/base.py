"""What every control kind declares (see the package doc)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel

from ccong.model.metanet import Params


@dataclass(frozen=True)
class DifferenceRules:
    """Operational rules that bound differences of one control's posted values (None = inactive):
    a hold (values change only at multiples of ``hold_steps``), a largest change per step, and a largest
    difference between adjacent controlled elements (segments)."""

    hold_steps: int | None = None
    max_temporal_step: float | None = None
    max_spatial_step: float | None = None

    @property
    def temporal_rows(self) -> bool:
        return self.hold_steps is not None or self.max_temporal_step is not None

    @property
    def spatial_rows(self) -> bool:
        return self.max_spatial_step is not None

    @property
    def any(self) -> bool:
        return self.temporal_rows or self.spatial_rows


@dataclass(frozen=True)
class ControlOption:
    """One operational rule of a control that a planner sets: a field of the kind's options model, the
    CLI flag and sweep name that set it, and how an axis or a form shows it."""

    field: str  # in the kind's options model
    flag: str  # the CLI flag, without the dashes ("hold-steps")
    sweep: str  # its name for ``ccong sensitivity --constraint`` ("hold")
    label: str  # form label
    axis: str  # axis label of a sensitivity chart; "{speed}" = the display unit of speeds
    unit: str  # metric unit ("km/h" converts for display; "" = none)
    type: type = float  # int or float
    help: str = ""  # the CLI's and the form's hint


@dataclass(frozen=True)
class ControlKind:
    """One intervention. ``options`` below is the analysis's ``AnalysisOptions``; everything that differs
    between kinds is declared here, so the engine, the CLI, the API, the figures, the sweeps and the
    solver loop over kinds instead of naming them."""

    key: str  # the name in ``interventions`` ("vsl", "rm")
    label: str  # for tables and figure titles
    unit: str  # of its values (metric; figures convert)
    input: str  # the model input it feeds (``model.metanet.SPEED_LIMIT`` / ``RAMP_RATE``)
    enters: str  # which equation, in words (docs and the API)
    field: str  # the result field holding the applied plan (T, size)
    size: Callable[[Params], int]  # variables per step
    bounds: Callable[[Params, Any], tuple[np.ndarray, np.ndarray]]  # (size,) lower and upper
    neutral: Callable[[Params], np.ndarray]  # (size,) the values that mean "no control"
    start_levels: Callable[[Params, Any], list[tuple[str, np.ndarray]]]  # constant plans of the cascade
    rules: Callable[[Any], DifferenceRules]  # its operational difference rules under the options
    colorscale: str  # how its field is drawn
    #: the key of its options in ``AnalysisOptions`` and their model (``AnalysisOptions`` gains one field
    #: per kind); the solver's cache key includes them
    options_key: str
    options_model: type[BaseModel]
    #: what one value is posted on: "zone" (one per controlled segment) or "ramps" (one per metered ramp)
    axis: Literal["zone", "ramps"]
    short: str  # its abbreviation on the decision chart ("VSL")
    phrase: str  # in running text ("speed limits")
    choice: str  # the form's checkbox label
    #: whether a corridor can carry it, and what to set when it cannot ("the control zone is empty; ...")
    available: Callable[[Params], bool]
    unavailable: str
    #: how it enters a window NLP (``optimize.window_controls.ENTRIES``): "speed-cap" (caps the desired
    #: speed, with the formulations of ``optimize.formulation``), "metered-rate" (a ramp's served flow),
    #: or "bounded" (its values enter the model as they are, within their bounds)
    entry: str = "bounded"
    #: its own figure in ``ccong.figures`` (beside the control-fields figure every kind appears in)
    figure: str | None = None
    #: the rules a planner sets (CLI flags, sweeps, form fields, axes)
    settings: tuple[ControlOption, ...] = ()
    #: aliases users write for its key
    aliases: tuple[str, ...] = ()

    def no_control(self, p: Params, steps: int) -> np.ndarray:
        return np.tile(self.neutral(p), (steps, 1))

    @property
    def caps_speed(self) -> bool:
        """Whether it caps the desired speed (its plan obeys the operational constraints of speed limits)."""
        return self.entry == "speed-cap"

    def options_of(self, options: Any) -> Any:
        """Its options in the analysis's options."""
        return getattr(options, self.options_key)

    def option_path(self, setting: ControlOption) -> str:
        """The name of a setting in sweeps and stored rows: bare for the paper's operational constraints
        (``constraints``), ``<options_key>.<field>`` otherwise."""
        return setting.field if self.options_key == "constraints" else f"{self.options_key}.{setting.field}"


def may_change(t_global: int, hold: int | None) -> bool:
    """Whether the limit may differ between steps t-1 and t (with a hold, only at multiples of H)."""
    return hold is None or t_global % hold == 0


def rule_violations(
    values: np.ndarray, lo: np.ndarray, hi: np.ndarray, rules: DifferenceRules, tol: float = 1e-4,
    t_offset: int = 0, names: tuple[str, str] = ("min", "max"),
) -> dict[str, float]:
    """Largest violation of each bound and rule by a field of one control (rows = steps), in its unit."""
    out: dict[str, float] = {}
    below = float(np.max(lo - values, initial=0.0))
    above = float(np.max(values - hi, initial=0.0))
    if below > tol:
        out[names[0]] = below
    if above > tol:
        out[names[1]] = above
    dt = np.abs(np.diff(values, axis=0))
    if rules.hold_steps is not None and len(values) > 1:
        frozen = np.array([not may_change(t_offset + t, rules.hold_steps) for t in range(1, len(values))])
        worst = float(np.max(dt[frozen], initial=0.0))
        if worst > tol:
            out["hold"] = worst
    if rules.max_temporal_step is not None and len(values) > 1:
        worst = float(np.max(dt, initial=0.0)) - rules.max_temporal_step
        if worst > tol:
            out["temporal"] = worst
    if rules.max_spatial_step is not None and values.shape[1] > 1:
        worst = float(np.max(np.abs(np.diff(values, axis=1)), initial=0.0)) - rules.max_spatial_step
        if worst > tol:
            out["spatial"] = worst
    return out
