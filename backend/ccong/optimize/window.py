"""One MPC window as a plain NLP: its data, a start point, a solution, and the backend interface."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ccong.model.metanet import Params
from ccong.model.ops import SMOOTH
from ccong.model.simulate import Exogenous, Trajectory, simulate
from ccong.options import ConstraintOptions

#: a mapping of IPOPT's return statuses onto the few outcomes the driver acts on
OUTCOMES = ("optimal", "acceptable", "infeasible", "limit", "error")


def outcome_of(ipopt_status: str) -> str:
    s = ipopt_status.lower()
    if s in ("solve_succeeded", "solved to optimal", "optimal"):
        return "optimal"
    if "acceptable" in s:
        return "acceptable"
    if "infeasib" in s:
        return "infeasible"
    if "maximum" in s or "exceeded" in s or "cpu" in s or "wall" in s:
        return "limit"
    return "error"


@dataclass
class WindowProblem:
    """Everything that changes from window to window: the measured state and the window's series."""

    params: Params
    rho0: np.ndarray
    v0: np.ndarray
    w0: float
    exo: Exogenous  # K steps
    t_start: int  # global index of the window's first step
    u_prev: np.ndarray | None  # limits applied at t_start - 1
    constraints: ConstraintOptions

    @property
    def steps(self) -> int:
        return self.exo.steps


@dataclass
class WindowStart:
    """A consistent initial point: limits and the smoothed-model states they produce."""

    name: str
    u: np.ndarray  # (K, m) km/h
    traj: Trajectory | None  # None = cold start (solver's default point)


@dataclass
class SolverLimits:
    max_iter: int = 40_000
    max_cpu_s: float = 180.0


@dataclass
class WindowSolution:
    outcome: str  # one of OUTCOMES
    status: str  # the solver's own words
    iterations: int
    seconds: float
    objective: float  # smoothed-model window TTS, veh-h
    u: np.ndarray  # (K, m)
    rho: np.ndarray | None = None  # (K+1, n)
    v: np.ndarray | None = None
    w: np.ndarray | None = None
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return self.outcome in ("optimal", "acceptable")


class WindowSolver(Protocol):
    """What the receding-horizon driver needs from an optimizer backend."""

    name: str

    def solve(self, problem: WindowProblem, start: WindowStart, limits: SolverLimits) -> WindowSolution: ...


def make_start(problem: WindowProblem, name: str, u: np.ndarray) -> WindowStart:
    """Forward-simulate a limit plan on the smoothed model so every variable starts consistent."""
    traj = simulate(problem.params, problem.rho0, problem.v0, problem.w0, u, problem.exo, ops=SMOOTH)
    return WindowStart(name=name, u=u, traj=traj)


def window_tts_exact(problem: WindowProblem, u: np.ndarray) -> float:
    """The window's TTS (veh-h) when the plan ``u`` is applied to the exact model."""
    traj = simulate(problem.params, problem.rho0, problem.v0, problem.w0, u, problem.exo)
    return traj.tts_veh_h(problem.params)
