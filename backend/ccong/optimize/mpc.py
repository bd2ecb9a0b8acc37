"""The receding-horizon driver (paper, section "Model Predictive Control").

At control step k (t_k = k Nc) the window {t_k, ..., t_k + Np} is solved from the measured plant state;
the first Nc limits are applied to the exact (unsmoothed) plant, the window shifts by Nc, and the last
window is truncated to the remaining horizon. Each window is tried from an ordered cascade of starts;
candidates are judged by the window's TTS re-simulated on the exact model, never by solver status
alone, so a solver that stops in the flat no-control region cannot beat a start that controls.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ccong.analysis.options import AnalysisOptions, SolverLimits
from ccong.analysis.result import BudgetExceeded, Cancelled, Progress
from ccong.interventions import interventions_of
from ccong.model.batch import simulate_runs
from ccong.model.metanet import SPEED_LIMIT, Params, State
from ccong.model.ops import EXACT
from ccong.model.simulate import Exogenous, Trajectory, simulate
from ccong.optimize.feasibility import Plan, feasible_plan, plan_violates
from ccong.optimize.formulation import free_speed
from ccong.optimize.ipopt import SCREENS_FREE_FLOW, solver_profile
from ccong.optimize.relaxed_start import needs_relaxed_start, relaxed_start
from ccong.optimize.starts import LEAST_CONTROL_START, NO_CONTROL_START, cascade
from ccong.optimize.window import (
    WindowProblem,
    WindowSolution,
    WindowSolver,
    WindowStart,
    objective_of,
)

#: a solved plan counts as a success when its exact window objective is within this share of the best
#: start plan's: the NLP optimizes the smoothed model, so a plan optimal there can re-simulate a hair worse
#: than an equally good start plan (measured differences are ~1e-6 relative)
TTS_RELATIVE_TOLERANCE = 1e-5
#: a window's start plans judged on the exact model at once (``_ExactValues.judge_all``, the same values);
#: False judges them one by one, the baseline ``bench/bench_batch.py`` measures against
RUNS_AT_ONCE = True
#: a plan with control is applied only if it beats the least-control start (no control, made feasible) by
#: this share of the window's objective; below it the two tie within the horizon, and with a myopic horizon
#: (hold H = 1: Np = 2) picking the tie's controlled side window after window built a jam no window saw
#: (measured: CC -383 % at peak 5500)
CONTROL_GAIN_MIN = 1e-6
#: a queue (veh) at or below this is none, for the free-flow screen
FREE_FLOW_QUEUE_VEH = 1e-6
FREE_FLOW_STATUS = "free flow under no control"
#: the label a window's record gets where the rollout check (``run_mpc(rollout=True)``) kept no control
ROLLOUT_KEPT = "the plan, then no control, lost to no control to the period's end"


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
    window_tts_veh_h: float  # the window's objective measure (TTS unless another measure is optimised)
    active_share: float  # share of applied segment-steps where the limit binds
    attempts: list[dict[str, Any]] = field(default_factory=list)
    #: where no start succeeded: how much worse than the best start plan the best converged solve's plan
    #: re-simulated (relative; None when no solve converged to a feasible plan, or when one succeeded)
    kept_start_gap: float | None = None

    @property
    def unconverged(self) -> bool:
        """No solve of this window converged to a plan of the exact model that obeys the rules."""
        return not self.succeeded and self.kept_start_gap is None

    @property
    def kept_start(self) -> bool:
        """Solves converged, but none re-simulated as good as the best start plan (the best feasible plan seen,
        as a rule that start, was applied)."""
        return not self.succeeded and self.kept_start_gap is not None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class MpcRun:
    plan: Plan  # control input -> (T, size), the values applied to the plant
    windows: list[WindowRecord]

    @property
    def limits(self) -> np.ndarray:
        """The applied speed limits (T, m), km/h; (T, 0) when speed limits were not an intervention."""
        steps = len(next(iter(self.plan.values()))) if self.plan else 0
        return self.plan.get(SPEED_LIMIT, np.zeros((steps, 0)))

    @property
    def windows_failed(self) -> int:
        """Windows where no start succeeded (``unconverged`` ones and ``kept_start`` ones)."""
        return sum(not w.succeeded for w in self.windows)

    @property
    def windows_unconverged(self) -> int:
        return sum(w.unconverged for w in self.windows)

    @property
    def windows_kept_start(self) -> int:
        return sum(w.kept_start for w in self.windows)

    @property
    def kept_start_gap_max(self) -> float | None:
        gaps = [w.kept_start_gap for w in self.windows if w.kept_start_gap is not None]
        return max(gaps) if gaps else None


def _active_share(p: Params, rho: np.ndarray, plan: Plan, tol_kmh: float = 1.0) -> float:
    """Share of segment-steps whose limit is below the uncapped desired speed (the limit binds)."""
    u = plan.get(SPEED_LIMIT)
    return float(np.mean(u < free_speed(p, rho) - tol_kmh)) if u is not None and u.size else 0.0


def run_mpc(
    p: Params,
    start: State,
    exo: Exogenous,
    solver: WindowSolver,
    options: AnalysisOptions,
    n_p: int,
    n_c: int,
    starts: int = 1,
    limits: SolverLimits | None = None,
    progress: Callable[[Progress], None] | None = None,
    should_cancel: Callable[[], bool] | None = None,
    deadline: float | None = None,
    first_start_hook: Callable[[WindowStart], WindowStart] | None = None,
    relaxed_solver: WindowSolver | None = None,
    rollout: bool = False,
) -> MpcRun:
    """Run the receding-horizon MPC over ``exo.steps`` steps and return the applied plan.

    With ``relaxed_solver`` (a cap-inequality solver) and hold, spatial or temporal constraints on the
    speed limits, each window's cascade begins with the relaxed optimum made feasible
    (``optimize.relaxed_start``).

    With ``rollout``, a window's controlled plan is applied only if its first Nc steps followed by no control
    to the end of the period spend no more (exact model, the window's measure) than the least-control plan's
    first Nc steps followed by no control: a rollout with no control as its base policy. For an additive
    measure (TTS) and windows whose least-control plan is no control (no rule holds a limit down), the
    closed loop then never spends more than no control, by induction over the windows (each window's cost
    to the end is at most that of no control from the state it measured). It costs two simulations of the
    rest of the period per solved window; ``analysis.candidate_plans`` runs it where the plain MPC lost to
    no control."""
    if relaxed_solver is not None and not needs_relaxed_start(options.constraints):
        relaxed_solver = None
    limits = limits or SolverLimits()
    steps = exo.steps
    kinds = interventions_of(options.interventions)
    applied: Plan = {c.input: np.empty((steps, c.size(p))) for c in kinds}
    state = State(start.rho.copy(), start.v.copy(), float(start.w), np.array(start.ramp_queue, dtype=float))
    previous: Plan | None = None
    before: Plan | None = None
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
        problem = WindowProblem(p, state, exo.window(t_k, k), t_k, before, options)
        rest = exo.window(t_k, steps - t_k) if rollout else None
        exact = _ExactValues(problem)
        plan, record = _solve_window(problem, solver, previous, n_c, starts, limits, index, first_start_hook,
                                     deadline, relaxed_solver, rest, exact)
        n_apply = min(n_c, k)
        now = {name: values[:n_apply] for name, values in plan.items()}
        for name, values in now.items():
            applied[name][t_k : t_k + n_apply] = values
        judged = exact.trajectory(plan)  # the plan's steps from this state, simulated when it was judged
        plant = _head(judged, n_apply) if judged is not None else simulate(p, state, now, exo.window(t_k, n_apply))
        record.active_share = _active_share(p, plant.rho[:-1], now)
        state = plant.state(n_apply)
        previous, before = plan, {name: values[n_apply - 1] for name, values in plan.items()}
        records.append(record)
        if progress is not None:
            progress(Progress(index + 1, len(schedule), time.perf_counter() - started))
    return MpcRun(plan=applied, windows=records)


def _solve_window(
    problem: WindowProblem,
    solver: WindowSolver,
    previous: Plan | None,
    n_c: int,
    starts: int,
    limits: SolverLimits,
    index: int,
    first_start_hook: Callable[[WindowStart], WindowStart] | None,
    deadline: float | None,
    relaxed_solver: WindowSolver | None = None,
    rest: Exogenous | None = None,
    exact: _ExactValues | None = None,
) -> tuple[Plan, WindowRecord]:
    """Solve one window down the cascade; return the plan to apply and the window's record. ``rest``: the
    series from the window's start to the period's end, for the rollout check (``run_mpc(rollout=True)``);
    ``exact``: where the window's plans are judged on the exact model (its trajectories kept)."""
    exact = exact if exact is not None else _ExactValues(problem)
    if screens_free_flow(solver, problem):
        screened = _free_flow_record(problem, index, exact)
        if screened is not None:
            return screened
    candidates = list(cascade(problem, previous, n_c))
    if first_start_hook is not None:
        candidates[0] = first_start_hook(candidates[0])
    attempts: list[dict[str, Any]] = []
    if relaxed_solver is not None:
        start, relaxed_record = relaxed_start(problem, relaxed_solver, candidates[0], limits)
        attempts.append(relaxed_record)
        if start is not None:
            candidates.insert(0, start)
    # every start is itself a plan the plant could follow (no limits among them): a solution counts as
    # a success only if it beats the best of them, so a solver resting in the flat no-control region
    # or in a worse local optimum never passes for an answer
    values = exact.judge_all([s.plan for s in candidates])
    start_plans = {s.name: (value, not plan_violates(problem, s.plan)) for s, value in zip(candidates, values,
                                                                                           strict=True)}
    best = _best_start(candidates, start_plans)
    bar = best.value
    if problem.options.fidelity == "screen":
        # the screen solves from one or two starts: the ones whose plans already spend least (exact model)
        candidates.sort(key=lambda s: (not start_plans[s.name][1], start_plans[s.name][0]))
    successes = 0
    best_converged = np.inf  # the exact value of the best plan a converged solve gave
    for start in candidates:
        sol = solver.solve(problem, start, limits)
        value = exact(sol.plan) if sol.finite else np.inf
        feasible = bool(np.isfinite(value)) and not plan_violates(problem, sol.plan)
        success = sol.converged and feasible and value <= bar * (1 + TTS_RELATIVE_TOLERANCE)
        if sol.converged and feasible:
            best_converged = min(best_converged, value)
        attempts.append({"start": start.name, "outcome": sol.outcome, "iterations": sol.iterations,
                         "seconds": round(sol.seconds, 4), "window_tts_veh_h": value, "success": success})
        if feasible and value < best.value:
            best = _Best(sol.plan, value, start.name, sol)
        if success:
            successes += 1
            if successes >= starts:
                break
        if deadline is not None and time.monotonic() > deadline:
            break
    best = _prefer_least_control(candidates, start_plans, best)
    if rest is not None:
        best = _rollout_check(problem, candidates, start_plans, best, rest, n_c)
    if best.plan is None:
        _no_plan(problem, index, start_plans)
    assert best.plan is not None
    last = best.solution
    return best.plan, WindowRecord(
        index=index,
        t_start=problem.t_start,
        steps=problem.steps,
        status=last.status if last else attempts[-1]["outcome"],
        outcome=last.outcome if last else attempts[-1]["outcome"],
        iterations=sum(int(a["iterations"]) for a in attempts),
        seconds=sum(float(a["seconds"]) for a in attempts),
        start=best.name,
        starts_tried=sum(1 for a in attempts if "success" in a),  # the relaxed solve is not a start
        succeeded=successes > 0,
        window_tts_veh_h=best.value,
        active_share=0.0,
        attempts=attempts,
        kept_start_gap=_kept_start_gap(successes, best_converged, bar),
    )


def _kept_start_gap(successes: int, best_converged: float, bar: float) -> float | None:
    if successes or not np.isfinite(best_converged) or not np.isfinite(bar) or bar <= 0:
        return None
    return float(best_converged / bar - 1.0)


def screens_free_flow(solver: WindowSolver, problem: WindowProblem) -> bool:
    """Whether this window may be screened (``free_flow_window``): the solver's profile screens and the
    measure is delay (TTS: slowing free traffic can lower an emission, never delay). Operational rules are
    judged per window by ``_free_flow_record``."""
    profile = getattr(solver, "profile", None) or solver_profile()
    return bool(SCREENS_FREE_FLOW.get(profile, False)) and problem.options.measure == "tts"


def rules_shape_least_control(problem: WindowProblem, plan: Plan) -> bool:
    """Whether the operational rules hold the least-control plan below the no-control values (a temporal
    bound still ramping a limit up from the past, a hold block begun under control). Where they do not, the
    no-control plan is feasible, so the constrained window has the unconstrained one's optimum whenever
    that is the no-control plan: its feasible set is smaller and still holds it."""
    neutral = problem.no_control()
    return any(not np.allclose(plan[name], neutral[name], rtol=0.0, atol=1e-9) for name in neutral)


def free_flow_window(problem: WindowProblem, plan: Plan) -> tuple[bool, float, float]:
    """Whether the window stays in free flow under ``plan`` (no control) on the exact model: every segment
    below its critical density at every step, the downstream boundary too (congestion entering from
    downstream), and no queue at the origin or at an on-ramp. Returns that, the largest density over
    critical density, and the window's TTS under the plan.

    Such a window has no delay that control could remove within its horizon: a limit or a metering rate
    in free flow only holds vehicles back. This is measured, not proved for every corridor: on the
    29-peak synthetic sweep and on I-24 11/30 every window that met it had the least-control plan applied
    after its solve, and no window whose solved plan was applied met it. On I-24 20 windows were below
    critical density on every segment and still gained from control: all had the downstream boundary at
    1.0-1.8 times critical (docs/engine.md, "Where the time goes")."""
    p = problem.params
    traj = simulate(p, problem.start, plan, problem.exo)
    rho_cr = np.broadcast_to(np.asarray(p.rho_cr, dtype=float), (p.n,))
    ratio = float(max(np.max(traj.rho / rho_cr), np.max(problem.exo.rho_downstream, initial=0.0) / rho_cr[-1]))
    queues = float(max(np.max(traj.w), np.max(traj.ramp_queue, initial=0.0)))
    tts = float(objective_of(problem).value(EXACT, p, traj))
    return ratio < 1.0 and queues <= FREE_FLOW_QUEUE_VEH and bool(np.isfinite(tts)), ratio, tts


def _head(traj: Trajectory, steps: int) -> Trajectory:
    """The first ``steps`` steps of a trajectory (states 0..steps)."""
    return Trajectory(rho=traj.rho[:steps + 1], v=traj.v[:steps + 1], w=traj.w[:steps + 1], q=traj.q[:steps],
                      q_origin=traj.q_origin[:steps], ramp_queue=traj.ramp_queue[:steps + 1], q_ramp=traj.q_ramp[:steps])


class _ExactValues:
    """A window's objective on the exact model per plan, each distinct plan simulated once: the cascade's cold
    start is its least-control start again, and the free-flow check has simulated that plan already."""

    def __init__(self, problem: WindowProblem) -> None:
        self.problem = problem
        self._seen: dict[tuple[Any, ...], tuple[float, Trajectory | None]] = {}

    @staticmethod
    def _key(plan: Plan) -> tuple[Any, ...]:
        return tuple((name, values.shape, np.ascontiguousarray(values, dtype=float).tobytes())
                     for name, values in sorted(plan.items()))

    def __call__(self, plan: Plan) -> float:
        """``window_objective_exact(problem, plan)``, simulated once per distinct plan."""
        key = self._key(plan)
        if key not in self._seen:
            p = self.problem
            self._keep(key, simulate(p.params, p.start, plan, p.exo))
        return self._seen[key][0]

    def _keep(self, key: tuple[Any, ...], traj: Trajectory) -> None:
        p = self.problem
        self._seen[key] = (float(objective_of(p).value(EXACT, p.params, traj)), traj)

    def judge_all(self, plans: list[Plan]) -> list[float]:
        """:meth:`__call__` of each plan, the ones not judged yet simulated at once (``ccong.model.batch``, each
        trajectory the lone run's to the last bit): a window's starts cost one simulation's Python work."""
        if RUNS_AT_ONCE:
            groups: dict[tuple[str, ...], dict[tuple[Any, ...], Plan]] = {}
            for plan in plans:  # runs at once control the same inputs
                key = self._key(plan)
                if key not in self._seen:
                    groups.setdefault(tuple(sorted(plan)), {}).setdefault(key, plan)
            p = self.problem
            for group in groups.values():
                if len(group) > 1:
                    trajs = simulate_runs([p.params] * len(group), p.start, [p.exo] * len(group), list(group.values()))
                    for key, traj in zip(group, trajs, strict=True):
                        self._keep(key, traj)
        return [self(plan) for plan in plans]

    def remember(self, plan: Plan, value: float) -> None:
        self._seen.setdefault(self._key(plan), (value, None))

    def trajectory(self, plan: Plan) -> Trajectory | None:
        """The exact trajectory of a plan judged here (None where it was not simulated here)."""
        seen = self._seen.get(self._key(plan))
        return seen[1] if seen is not None else None


def _free_flow_record(problem: WindowProblem, index: int,
                      exact: _ExactValues | None = None) -> tuple[Plan, WindowRecord] | None:
    """The least-control plan and its record, without a solve, when the window stays in free flow under it
    (``exact`` keeps the plan's exact value for the window's starts when it does not)."""
    t0 = time.perf_counter()
    plan = feasible_plan(problem, problem.no_control())
    if rules_shape_least_control(problem, plan):
        return None
    free, ratio, tts = free_flow_window(problem, plan)
    if exact is not None:
        exact.remember(plan, tts)
    if not free:
        return None
    seconds = time.perf_counter() - t0
    name = LEAST_CONTROL_START if SPEED_LIMIT in plan else NO_CONTROL_START
    return plan, WindowRecord(
        index=index, t_start=problem.t_start, steps=problem.steps, status=FREE_FLOW_STATUS, outcome="optimal",
        iterations=0, seconds=seconds, start=f"{name} (free flow under no control: not solved)", starts_tried=0,
        succeeded=True, window_tts_veh_h=tts, active_share=0.0,
        attempts=[{"screen": FREE_FLOW_STATUS, "max_density_ratio": round(ratio, 6), "seconds": round(seconds, 4),
                   "outcome": "optimal", "iterations": 0}],
    )


@dataclass
class _Best:
    plan: Plan | None
    value: float
    name: str
    solution: WindowSolution | None = None


def _best_start(candidates: list[WindowStart], start_plans: dict[str, tuple[float, bool]]) -> _Best:
    best = _Best(None, np.inf, "")
    for start in candidates:
        value, obeys = start_plans[start.name]
        if value < best.value and obeys:
            best = _Best(start.plan, value, f"{start.name} (start plan)")
    return best


def _prefer_least_control(candidates: list[WindowStart], start_plans: dict[str, tuple[float, bool]], best: _Best) -> _Best:
    """Control is applied only where it beats no control by CONTROL_GAIN_MIN (see there)."""
    least = next((s for s in candidates if s.name in (LEAST_CONTROL_START, NO_CONTROL_START)), None)
    if least is None or best.plan is None or not start_plans[least.name][1]:
        return best
    least_value = start_plans[least.name][0]
    if best.value > least_value * (1 - CONTROL_GAIN_MIN):
        return _Best(least.plan, least_value, f"{least.name} (control gains < {CONTROL_GAIN_MIN:g})")
    return best


def _rollout_check(problem: WindowProblem, candidates: list[WindowStart], start_plans: dict[str, tuple[float, bool]],
                   best: _Best, rest: Exogenous, n_c: int) -> _Best:
    """The least-control plan where the chosen controlled plan's first Nc steps, then no control to the
    period's end, spend more than the least-control plan's first Nc steps, then no control (exact model)."""
    least = next((s for s in candidates if s.name in (LEAST_CONTROL_START, NO_CONTROL_START)), None)
    if least is None or best.plan is None or best.plan is least.plan or not start_plans[least.name][1]:
        return best
    n_apply = min(n_c, problem.steps)
    tail = problem.no_control(rest.steps - n_apply)
    measure = objective_of(problem)

    def cost_to_end(plan: Plan) -> float:
        then = {name: np.vstack([values[:n_apply], tail[name]]) for name, values in plan.items()}
        return float(measure.value(EXACT, problem.params, simulate(problem.params, problem.start, then, rest)))

    with np.errstate(all="ignore"):  # a plan may drive the rest of the period to divergence: it then loses
        controlled, uncontrolled = cost_to_end(best.plan), cost_to_end(least.plan)
    if np.isfinite(uncontrolled) and not controlled <= uncontrolled:
        return _Best(least.plan, start_plans[least.name][0], f"{least.name} ({ROLLOUT_KEPT})")
    return best


def _no_plan(problem: WindowProblem, index: int, start_plans: dict[str, tuple[float, bool]]) -> None:
    steps = f"steps {problem.t_start}-{problem.t_start + problem.steps - 1}"
    if not any(np.isfinite(value) for value, _ in start_plans.values()):
        raise RuntimeError(
            f"window {index + 1} ({steps}): the exact model diverges (density negative or NaN) under every "
            "start plan from the state the earlier windows left; METANET is unstable for these parameters "
            "here: check tau_s, nu_km2_h, kappa and the step against the segment length, or try a longer "
            "prediction horizon (np)")
    raise RuntimeError(f"window {index + 1} ({steps}): no start plan satisfies the operational constraints; "
                       "loosen the hold, spatial or temporal bounds")
