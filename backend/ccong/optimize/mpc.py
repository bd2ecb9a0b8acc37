"""The receding-horizon driver (paper, section "Model Predictive Control").

At control step k (t_k = k Nc) the window {t_k, ..., t_k + Np} is solved from the measured plant state;
the first Nc limits are applied to the exact (unsmoothed) plant, the window shifts by Nc, and the last
window is truncated to the remaining horizon. Each window is tried from an ordered cascade of starts;
candidates are judged by the window's TTS re-simulated on the exact model, never by solver status
alone, so a solver that stops in the flat no-control region cannot beat a start that controls.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ccong.model.metanet import Params
from ccong.model.simulate import Exogenous, simulate
from ccong.optimize.constraints import violations
from ccong.optimize.formulation import free_speed
from ccong.optimize.relaxed_start import make_feasible, needs_relaxed_start, relaxed_start
from ccong.optimize.window import (
    SolverLimits,
    WindowProblem,
    WindowSolution,
    WindowSolver,
    WindowStart,
    make_start,
    window_tts_exact,
)
from ccong.options import ConstraintOptions
from ccong.result import BudgetExceeded, Cancelled, Progress
from ccong.scenario import SPEED_LIMIT_MAX_KMH

#: constant-limit starts after the measured mean speed (paper's cascade), km/h
CONSTANT_STARTS_KMH = (SPEED_LIMIT_MAX_KMH, 130.0, 100.0, 70.0, 50.0)
#: a solved plan counts as a success when its exact window TTS is within this share of the best start
#: plan's: the NLP optimizes the smoothed model, so a plan optimal there can re-simulate a hair worse
#: than an equally good start plan (measured differences are ~1e-6 relative)
TTS_RELATIVE_TOLERANCE = 1e-5
#: a plan with control is applied only if it beats the least-control start (const-150 made feasible) by
#: this share of the window's TTS; below it the two tie within the horizon, and with a myopic horizon
#: (hold H = 1: Np = 2) picking the tie's controlled side window after window built a jam no window saw
#: (measured: CC -383 % at peak 5500)
CONTROL_GAIN_MIN = 1e-6
LEAST_CONTROL_START = f"const-{SPEED_LIMIT_MAX_KMH:g}"


@dataclass
class WindowRecord:
    index: int
    t_start: int
    steps: int
    status: str
    outcome: str
    iterations: int
    seconds: float
    start: str  # the start whose plan was applied
    starts_tried: int
    succeeded: bool  # some start converged to a plan at least as good as its own start
    window_tts_veh_h: float
    active_share: float  # share of applied segment-steps where the limit binds
    attempts: list[dict[str, Any]] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class MpcRun:
    limits: np.ndarray  # (T, m) applied limits, km/h
    windows: list[WindowRecord]

    @property
    def windows_failed(self) -> int:
        return sum(not w.succeeded for w in self.windows)


def _cascade(
    problem: WindowProblem, previous: np.ndarray | None, nc: int
) -> Iterator[WindowStart]:
    """The paper's ordered starts, each forward-simulated on the smoothed model; last a cold start.
    Every start plan is first made to obey the operational constraints, so that it is a plan the plant
    could follow and (binding-set) its binding pattern admits a feasible point."""
    k, m = problem.steps, problem.params.n_controlled

    def fit(u: np.ndarray) -> np.ndarray:
        return make_feasible(problem.constraints, u, problem.t_start, problem.u_prev)

    if previous is not None:
        shifted = previous[nc:]
        pad = np.repeat(previous[-1:], k - len(shifted), axis=0) if len(shifted) < k else shifted[:0]
        yield make_start(problem, "previous", fit(np.vstack([shifted, pad])[:k]))
    mean_v = float(np.mean(problem.v0))
    yield make_start(problem, "mean-speed", fit(np.full((k, m), mean_v)))
    for value in CONSTANT_STARTS_KMH:
        yield make_start(problem, f"const-{value:g}", fit(np.full((k, m), value)))
    yield WindowStart(name="cold", u=fit(np.full((k, m), SPEED_LIMIT_MAX_KMH)), traj=None)


def _active_share(p: Params, rho: np.ndarray, u: np.ndarray, tol_kmh: float = 1.0) -> float:
    """Share of segment-steps whose limit is below the uncapped desired speed (the limit binds)."""
    return float(np.mean(u < free_speed(p, rho) - tol_kmh)) if u.size else 0.0


def run_mpc(
    p: Params,
    rho0: np.ndarray,
    v0: np.ndarray,
    w0: float,
    exo: Exogenous,
    solver: WindowSolver,
    constraints: ConstraintOptions,
    n_p: int,
    n_c: int,
    starts: int = 1,
    limits: SolverLimits | None = None,
    progress: Callable[[Progress], None] | None = None,
    should_cancel: Callable[[], bool] | None = None,
    deadline: float | None = None,
    first_start_hook: Callable[[WindowStart], WindowStart] | None = None,
    relaxed_solver: WindowSolver | None = None,
) -> MpcRun:
    """Run the receding-horizon MPC over ``exo.steps`` steps and return the applied limits.

    With ``relaxed_solver`` (a cap-inequality solver) and hold, spatial or temporal constraints, each
    window's cascade begins with the relaxed optimum made feasible (``optimize.relaxed_start``)."""
    if relaxed_solver is not None and not needs_relaxed_start(constraints):
        relaxed_solver = None
    limits = limits or SolverLimits()
    steps, m = exo.steps, p.n_controlled
    applied = np.empty((steps, m))
    rho, v, w = rho0.copy(), v0.copy(), float(w0)
    previous: np.ndarray | None = None
    u_prev: np.ndarray | None = None
    records: list[WindowRecord] = []
    schedule = [(t, min(n_p, steps - t)) for t in range(0, steps, n_c)]
    started = time.perf_counter()
    for index, (t_k, k) in enumerate(schedule):
        if should_cancel is not None and should_cancel():
            raise Cancelled(f"cancelled before window {index + 1} of {len(schedule)}")
        if deadline is not None and time.monotonic() > deadline:
            raise BudgetExceeded(
                f"stopped after {index} of {len(schedule)} windows: the time budget (max_total_s) is spent; "
                "raise max_total_s, or shorten the period or the prediction horizon")
        problem = WindowProblem(p, rho, v, w, exo.window(t_k, k), t_k, u_prev, constraints)
        plan, record = _solve_window(problem, solver, previous, n_c, starts, limits, index, first_start_hook,
                                     deadline, relaxed_solver)
        n_apply = min(n_c, k)
        applied[t_k : t_k + n_apply] = plan[:n_apply]
        plant = simulate(p, rho, v, w, plan[:n_apply], exo.window(t_k, n_apply))
        record.active_share = _active_share(p, plant.rho[:-1], plan[:n_apply])
        rho, v, w = plant.rho[-1], plant.v[-1], float(plant.w[-1])
        previous, u_prev = plan, plan[n_apply - 1]
        records.append(record)
        if progress is not None:
            progress(Progress(index + 1, len(schedule), time.perf_counter() - started))
    return MpcRun(limits=applied, windows=records)


def _solve_window(
    problem: WindowProblem,
    solver: WindowSolver,
    previous: np.ndarray | None,
    n_c: int,
    starts: int,
    limits: SolverLimits,
    index: int,
    first_start_hook: Callable[[WindowStart], WindowStart] | None,
    deadline: float | None,
    relaxed_solver: WindowSolver | None = None,
) -> tuple[np.ndarray, WindowRecord]:
    """Solve one window down the cascade; return the plan to apply and the window's record."""
    best_plan: np.ndarray | None = None
    best_tts = np.inf
    best_name = ""
    best_sol: WindowSolution | None = None
    cascade = list(_cascade(problem, previous, n_c))
    if first_start_hook is not None:
        cascade[0] = first_start_hook(cascade[0])
    attempts: list[dict[str, Any]] = []
    total_iter, total_s = 0, 0.0
    if relaxed_solver is not None:
        start, relaxed_record = relaxed_start(problem, relaxed_solver, cascade[0], limits)
        attempts.append(relaxed_record)
        total_iter += int(relaxed_record["iterations"])  # type: ignore[call-overload]
        total_s += float(relaxed_record["seconds"])  # type: ignore[arg-type]
        if start is not None:
            cascade.insert(0, start)
    # every start is itself a plan the plant could follow (no limits among them): a solution counts as
    # a success only if it beats the best of them, so a solver resting in the flat no-control region
    # or in a worse local optimum never passes for an answer
    start_plans = {s.name: (window_tts_exact(problem, s.u), not _violates(problem, s.u)) for s in cascade}
    for start in cascade:
        tts, obeys = start_plans[start.name]
        if tts < best_tts and obeys:
            best_plan, best_tts, best_name = start.u, tts, f"{start.name} (start plan)"
    bar = best_tts
    successes = 0
    for start in cascade:
        sol = solver.solve(problem, start, limits)
        total_iter += sol.iterations
        total_s += sol.seconds
        sol_tts = window_tts_exact(problem, sol.u) if np.all(np.isfinite(sol.u)) else np.inf
        feasible = bool(np.isfinite(sol_tts)) and not _violates(problem, sol.u)
        success = sol.converged and feasible and sol_tts <= bar * (1 + TTS_RELATIVE_TOLERANCE)
        attempts.append({"start": start.name, "outcome": sol.outcome, "iterations": sol.iterations,
                         "seconds": round(sol.seconds, 4), "window_tts_veh_h": sol_tts, "success": success})
        if feasible and sol_tts < best_tts:
            best_plan, best_tts, best_name, best_sol = sol.u, sol_tts, start.name, sol
        if success:
            successes += 1
            if successes >= starts:
                break
        if deadline is not None and time.monotonic() > deadline:
            break
    least = next((s for s in cascade if s.name == LEAST_CONTROL_START), None)
    if least is not None and best_plan is not None and start_plans[least.name][1]:
        least_tts = start_plans[least.name][0]
        if best_tts > least_tts * (1 - CONTROL_GAIN_MIN):
            best_plan, best_tts, best_name = least.u, least_tts, f"{least.name} (control gains < {CONTROL_GAIN_MIN:g})"
    if best_plan is None:
        steps = f"steps {problem.t_start}-{problem.t_start + problem.steps - 1}"
        if not any(np.isfinite(tts) for tts, _ in start_plans.values()):
            raise RuntimeError(
                f"window {index + 1} ({steps}): the exact model diverges (density negative or NaN) under every "
                "start plan from the state the earlier windows left; METANET is unstable for these parameters "
                "here: check tau_s, nu_km2_h, kappa and the step against the segment length, or try a longer "
                "prediction horizon (np)")
        raise RuntimeError(f"window {index + 1} ({steps}): no start plan satisfies the operational constraints; "
                           "loosen the hold, spatial or temporal bounds")
    last = best_sol
    return best_plan, WindowRecord(
        index=index,
        t_start=problem.t_start,
        steps=problem.steps,
        status=last.status if last else attempts[-1]["outcome"],
        outcome=last.outcome if last else attempts[-1]["outcome"],
        iterations=total_iter,
        seconds=total_s,
        start=best_name,
        starts_tried=sum(1 for a in attempts if "success" in a),  # the relaxed solve is not a start
        succeeded=successes > 0,
        window_tts_veh_h=best_tts,
        active_share=0.0,
        attempts=attempts,
    )


def _violates(problem: WindowProblem, u: np.ndarray) -> bool:
    """Whether a plan breaks an operational constraint, the boundary with the applied past included."""
    if problem.u_prev is None:
        return bool(violations(problem.constraints, u, t_offset=problem.t_start))
    field = np.vstack([problem.u_prev, u])
    return bool(violations(problem.constraints, field, t_offset=problem.t_start - 1))
