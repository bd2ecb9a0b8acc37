"""Run a deployable controller closed-loop on the exact plant.

Every H steps (the hold of :class:`~ccong.analysis.options.PostingRules`) the controller reads what
loop detectors would report over the last control period (the period's mean density, speed and flow of
every segment, and the state now), decides a wish per controlled segment, the wish is posted on the
display grid, and the plant (``model.simulate.simulate``, the exact ``min`` model) runs the next H steps
under the posted limits. The controller never sees the future demand.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ccong.analysis.options import BLANK_KMH, PostingRules
from ccong.model.metanet import SPEED_LIMIT, Params, State
from ccong.model.simulate import Trajectory, simulate
from ccong.scenario import Scenario


@dataclass(frozen=True)
class Measurement:
    """What detectors report at a decision step ``t``: means over the last control period (the initial
    state at t = 0) and the state at t."""

    t: int
    rho: np.ndarray  # (n,) veh/km/lane, period mean
    v: np.ndarray  # (n,) km/h, period mean
    q: np.ndarray  # (n,) veh/h, period mean
    state: State


class Controller(Protocol):
    """A feedback law: measurements in, a wish per controlled segment out (km/h, BLANK_KMH = no limit)."""

    name: str

    def reset(self, scenario: Scenario, rules: PostingRules) -> None: ...

    def decide(self, m: Measurement, posted: np.ndarray) -> np.ndarray: ...


@dataclass
class ControllerRun:
    limits: np.ndarray  # (T, n_controlled) posted, km/h
    trajectory: Trajectory


def run_closed_loop(scenario: Scenario, controller: Controller, rules: PostingRules) -> ControllerRun:
    """The plant under ``controller`` over the whole scenario, posting under ``rules``."""
    p, exo = scenario.params, scenario.exogenous
    m, steps, hold = max(p.n_controlled, 0), scenario.steps, rules.hold_steps
    controller.reset(scenario, rules)
    state = scenario.initial_model_state
    posted = np.full(m, BLANK_KMH)
    limits = np.empty((steps, m))
    pieces: list[Trajectory] = []
    last = _initial_measurement(p, state)
    for t in range(0, steps, hold):
        k = min(hold, steps - t)
        posted = rules.post(controller.decide(last, posted.copy())) if m else posted
        limits[t : t + k] = posted
        with np.errstate(invalid="ignore", over="ignore"):
            piece = simulate(p, state, {SPEED_LIMIT: np.tile(posted, (k, 1))}, exo.window(t, k))
        pieces.append(piece)
        state = piece.state(k)
        last = Measurement(t + k, piece.rho[1:].mean(axis=0), piece.v[1:].mean(axis=0), piece.q.mean(axis=0), state)
    return ControllerRun(limits, _joined(pieces))


def _initial_measurement(p: Params, s: State) -> Measurement:
    rho, v = np.asarray(s.rho, dtype=float), np.asarray(s.v, dtype=float)
    return Measurement(0, rho, v, rho * v * p.lanes, s)


def _joined(pieces: list[Trajectory]) -> Trajectory:
    first = pieces[0]
    return Trajectory(
        rho=np.vstack([first.rho[:1]] + [x.rho[1:] for x in pieces]),
        v=np.vstack([first.v[:1]] + [x.v[1:] for x in pieces]),
        w=np.concatenate([first.w[:1]] + [x.w[1:] for x in pieces]),
        q=np.vstack([x.q for x in pieces]),
        q_origin=np.concatenate([x.q_origin for x in pieces]),
        ramp_queue=np.vstack([first.ramp_queue[:1]] + [x.ramp_queue[1:] for x in pieces]),
        q_ramp=np.vstack([x.q_ramp for x in pieces]),
    )
