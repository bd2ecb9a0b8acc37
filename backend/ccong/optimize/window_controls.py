"""How each selected control enters one window NLP under a formulation: its decision variables and
their bounds, the rows that make a decision a plan of the exact model, its start values and the plan
it posts. Both backends loop over these, so a control's NLP side is written once.

Each kind names its way in (``ControlKind.entry``, one of ``ENTRIES``). Speed limits ("speed-cap")
follow ``optimize.formulation`` (smooth, cap-inequality, binding-set). Ramp rates ("metered-rate") enter
as the decided served flow with rows (``formulation.meter_rows``) under cap-inequality when no hold bounds
the rates, and otherwise as the rate itself inside the smoothed minimum (``ops.meter``). Any other kind
("bounded") is its values within its bounds."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ccong.analysis.options import AnalysisOptions
from ccong.interventions import ControlKind, interventions_of
from ccong.interventions.base import DifferenceRules
from ccong.model.metanet import Params
from ccong.model.ops import SymbolicOps
from ccong.model.simulate import Trajectory
from ccong.optimize.formulation import (
    cap_rows,
    decision_bounds,
    decision_steps,
    expand_decisions,
    meter_mode,
    meter_rows,
    plan_from_decision,
    start_decision,
    start_pattern,
)


class Entry:
    """How a control kind enters the window NLP (``ControlKind.entry`` names one of ``ENTRIES``). This
    base is "bounded": the kind's values are the decision variables, within the kind's bounds, and enter
    the model as they are; a new kind whose model equation reads its input directly needs nothing more."""

    def meter_mode(self, c: WindowControl) -> str | None:
        return None

    def rows(self, c: WindowControl, ops: SymbolicOps) -> list[tuple[Any, float, float]]:
        return []

    def decision_bounds(self, c: WindowControl) -> tuple[np.ndarray, np.ndarray]:
        return c.posted_bounds

    def start_decision(self, c: WindowControl, traj: Trajectory, values: np.ndarray, pattern: np.ndarray) -> np.ndarray:
        return values

    def plan_from_decision(self, c: WindowControl, full: np.ndarray) -> np.ndarray:
        lo, hi = c.posted_bounds
        return np.clip(full, lo, hi)


class SpeedCap(Entry):
    """A cap on the desired speed, under ``optimize.formulation`` (smooth, cap-inequality, binding-set),
    with the kind's operational constraints (``ConstraintOptions``)."""

    def rows(self, c: WindowControl, ops: SymbolicOps) -> list[tuple[Any, float, float]]:
        return cap_rows(ops, c.settings)

    def decision_bounds(self, c: WindowControl) -> tuple[np.ndarray, np.ndarray]:
        d_lo, d_hi = decision_bounds(c.formulation, c.settings)
        return np.full(c.size, d_lo), np.full(c.size, d_hi)

    def start_decision(self, c: WindowControl, traj: Trajectory, values: np.ndarray, pattern: np.ndarray) -> np.ndarray:
        kd = decision_steps(len(traj.rho) - 1)
        return start_decision(c.formulation, c.params, traj.rho[:kd], values, pattern)

    def plan_from_decision(self, c: WindowControl, full: np.ndarray) -> np.ndarray:
        return plan_from_decision(c.settings, full)


class MeteredRate(Entry):
    """A metered ramp's rate: the decided served flow with rows (``formulation.meter_rows``) under
    cap-inequality when no hold bounds the rates, otherwise the rate inside the smoothed minimum."""

    def meter_mode(self, c: WindowControl) -> str | None:
        return meter_mode(c.formulation, c.rules)

    def rows(self, c: WindowControl, ops: SymbolicOps) -> list[tuple[Any, float, float]]:
        if c.meter_mode == "cap-inequality":
            return meter_rows(ops, c.settings.min_rate_veh_h)
        return []

    def decision_bounds(self, c: WindowControl) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = c.posted_bounds
        return (np.zeros(c.size), hi) if c.meter_mode == "cap-inequality" else (lo, hi)

    def start_decision(self, c: WindowControl, traj: Trajectory, values: np.ndarray, pattern: np.ndarray) -> np.ndarray:
        if c.meter_mode == "cap-inequality":
            kd = decision_steps(len(traj.rho) - 1)
            return traj.q_ramp[:kd][:, np.asarray(c.params.ramp_metered, dtype=bool)]
        return values


#: the ways a control kind enters the window NLP, by ``ControlKind.entry``
ENTRIES: dict[str, Entry] = {"bounded": Entry(), "speed-cap": SpeedCap(), "metered-rate": MeteredRate()}


@dataclass
class WindowControl:
    kind: ControlKind
    params: Params
    options: AnalysisOptions
    formulation: str

    @property
    def entry(self) -> Entry:
        return ENTRIES[self.kind.entry]

    @property
    def caps_speed(self) -> bool:
        return self.kind.caps_speed

    @property
    def settings(self) -> Any:
        """The kind's own options (``ConstraintOptions`` for speed limits, ...)."""
        return self.kind.options_of(self.options)

    @property
    def size(self) -> int:
        return self.kind.size(self.params)

    @property
    def rules(self) -> DifferenceRules:
        return self.kind.rules(self.options)

    @property
    def meter_mode(self) -> str | None:
        return self.entry.meter_mode(self)

    @property
    def posted_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.kind.bounds(self.params, self.options)

    def rows(self, ops: SymbolicOps) -> list[tuple[Any, float, float]]:
        return self.entry.rows(self, ops)

    def decision_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.entry.decision_bounds(self)

    def start_pattern(self, traj: Trajectory, plan: dict[str, np.ndarray]) -> np.ndarray:
        kd = decision_steps(len(traj.rho) - 1)
        return start_pattern(self.params, traj.rho[:kd], plan[self.kind.input][:kd])

    def start_decision(self, traj: Trajectory, plan: dict[str, np.ndarray], pattern: np.ndarray) -> np.ndarray:
        kd = decision_steps(len(traj.rho) - 1)
        return self.entry.start_decision(self, traj, plan[self.kind.input][:kd], pattern)

    def plan_from_decision(self, decided: np.ndarray, k_steps: int) -> np.ndarray:
        return self.entry.plan_from_decision(self, expand_decisions(decided, k_steps))


def window_controls(kinds: list[ControlKind], p: Params, options: AnalysisOptions, formulation: str) -> list[WindowControl]:
    return [WindowControl(k, p, options, formulation) for k in kinds if k.size(p) > 0]


def max_ramp_queue(p: Params, options: AnalysisOptions) -> np.ndarray:
    """(r,) the longest queue each queued ramp may hold, veh: a rule of ramp metering, so inf unless it is
    an intervention; the option, when given, sets it for every ramp (the scenario's ``max_queue_veh``
    otherwise)."""
    metering = [c for c in interventions_of(options.interventions) if c.entry == "metered-rate"]
    if not metering:
        return np.full(p.n_ramps, np.inf)
    given = metering[0].options_of(options).max_queue_veh
    if given is not None:
        return np.full(p.n_ramps, float(given))
    return np.asarray(p.ramp_max_queue_veh, dtype=float).copy()
