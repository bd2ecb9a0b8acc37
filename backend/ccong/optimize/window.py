"""One MPC window as a plain NLP: its data, a start point, a solution, and the backend interface."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ccong.analysis.options import AnalysisOptions, ConstraintOptions, SolverLimits
from ccong.interventions import ControlKind, interventions_of
from ccong.measures import Measure, measure_of
from ccong.model.metanet import SPEED_LIMIT, Params, State
from ccong.model.ops import EXACT, SMOOTH
from ccong.model.simulate import Exogenous, Trajectory, simulate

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
    start: State  # the measured plant state at t_start
    exo: Exogenous  # K steps
    t_start: int  # global index of the window's first step
    previous: dict[str, np.ndarray] | None  # values of each control input applied at t_start - 1
    options: AnalysisOptions

    @property
    def steps(self) -> int:
        return self.exo.steps

    @property
    def controls(self) -> list[ControlKind]:
        return interventions_of(self.options.interventions)

    @property
    def constraints(self) -> ConstraintOptions:
        """The speed limits' operational constraints."""
        return self.options.constraints

    def previous_of(self, kind: ControlKind) -> np.ndarray | None:
        return None if self.previous is None else self.previous.get(kind.input)

    @property
    def u_prev(self) -> np.ndarray | None:
        """The speed limits applied just before the window (None at the first window)."""
        return None if self.previous is None else self.previous.get(SPEED_LIMIT)

    def no_control(self, steps: int | None = None) -> dict[str, np.ndarray]:
        k = self.steps if steps is None else steps
        return {c.input: c.no_control(self.params, k) for c in self.controls}


class WindowStart:
    """A consistent initial point: a plan and the smoothed-model states it produces, simulated when first
    read (``traj``): a single-shooting solver (the screen's condensed windows) reads the plan only, and the
    driver tries one or two of a window's six or seven starts."""

    def __init__(self, name: str, plan: dict[str, np.ndarray], traj: Trajectory | None = None,
                 simulate_states: Callable[[], Trajectory] | None = None) -> None:
        self.name = name
        self.plan = plan  # control input -> (K, size)
        self._traj = traj
        self._simulate_states = simulate_states

    @property
    def traj(self) -> Trajectory | None:
        """The plan's smoothed-model states; None = a cold start (the solver's default point)."""
        if self._traj is None and self._simulate_states is not None:
            self._traj, self._simulate_states = self._simulate_states(), None
        return self._traj

    def __repr__(self) -> str:
        return f"WindowStart(name={self.name!r}, inputs={sorted(self.plan)})"

    @property
    def u(self) -> np.ndarray:
        """The speed limits of the plan (K, m); (K, 0) when speed limits are not an intervention."""
        return self.plan.get(SPEED_LIMIT, np.zeros((len(next(iter(self.plan.values()))), 0)))


@dataclass
class WindowSolution:
    outcome: str  # one of OUTCOMES
    status: str  # the solver's own words
    iterations: int
    seconds: float
    objective: float  # smoothed-model window objective (the measure), in its unit
    plan: dict[str, np.ndarray]  # control input -> (K, size)
    rho: np.ndarray | None = None  # (K+1, n)
    v: np.ndarray | None = None
    w: np.ndarray | None = None
    ramp_queue: np.ndarray | None = None  # (K+1, r)
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return self.outcome in ("optimal", "acceptable")

    @property
    def u(self) -> np.ndarray:
        return self.plan.get(SPEED_LIMIT, np.zeros((0, 0)))

    @property
    def finite(self) -> bool:
        return all(np.all(np.isfinite(x)) for x in self.plan.values())


class WindowSolver(Protocol):
    """What the receding-horizon driver needs from an optimizer backend."""

    name: str

    def solve(self, problem: WindowProblem, start: WindowStart, limits: SolverLimits) -> WindowSolution: ...


def make_start(problem: WindowProblem, name: str, plan: dict[str, np.ndarray]) -> WindowStart:
    """A start whose states are the plan forward-simulated on the smoothed model (when first read), so every
    variable starts consistent."""
    return WindowStart(name=name, plan=plan,
                       simulate_states=lambda: simulate(problem.params, problem.start, plan, problem.exo, ops=SMOOTH))


def window_objective_exact(problem: WindowProblem, plan: dict[str, np.ndarray]) -> float:
    """The window's objective measure when ``plan`` is applied to the exact model."""
    traj = simulate(problem.params, problem.start, plan, problem.exo)
    return float(objective_of(problem).value(EXACT, problem.params, traj))


def objective_of(problem: WindowProblem) -> Measure:
    return measure_of(problem.options.measure)


def ipopt_solution(
    problem: WindowProblem, stats: dict[str, Any], objective: float, seconds: float,
    states: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], plan: dict[str, np.ndarray],
) -> Any:
    """A WindowSolution from IPOPT's stats, the (K, .) states (rho, v, w, ramp queues) of steps 1..K and the
    plan to apply, either backend."""
    status = str(stats.get("return_status", "unknown"))
    rho, v, w, wr = states
    s0 = problem.start
    return WindowSolution(
        outcome=outcome_of(status), status=status, iterations=int(stats.get("iter_count", 0)),
        seconds=seconds, objective=float(objective), plan=plan,
        rho=np.vstack([s0.rho, rho]), v=np.vstack([s0.v, v]), w=np.concatenate([[s0.w], w]),
        ramp_queue=np.vstack([np.asarray(s0.ramp_queue, dtype=float).reshape(1, -1), wr]),
    )
