"""The engine's entry point: a Scenario and options in, an AnalysisResult out.

The CLI, the Celery task and the embedded runner all call :func:`run_analysis`. Long work reports
progress through a callback after every window and stops when ``should_cancel`` says so.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from ccong.analysis.candidate_plans import candidates_report, run_candidates
from ccong.analysis.options import AnalysisOptions
from ccong.analysis.planner_metrics import planner_metrics
from ccong.analysis.plant import geometry_of, measures_of, metrics_of, simulate_plan, state_fields
from ccong.analysis.result import AnalysisResult, Progress
from ccong.analysis.screen import screen_options, screen_solver, screen_summary
from ccong.interventions import interventions_of, unavailable
from ccong.measures import MEASURES
from ccong.model.ops import EXACT
from ccong.model.simulate import Trajectory
from ccong.optimize.constraints import violations
from ccong.optimize.full_horizon import FullHorizonResult, full_horizon_optimum
from ccong.optimize.mpc import FREE_FLOW_STATUS, MpcRun
from ccong.optimize.threads import one_blas_thread
from ccong.optimize.window import WindowSolver
from ccong.optimize.window_controls import max_ramp_queue
from ccong.scenario import Scenario, ScenarioError

#: the plant's functions, also reached through the engine by the CLI and the service
__all__ = ["geometry_of", "make_solver", "measures_of", "metrics_of", "run_analysis", "simulate_plan", "state_fields"]


def make_solver(backend: str, formulation: str = "cap-inequality") -> WindowSolver:
    if backend == "casadi":
        from ccong.optimize.casadi_backend import CasadiWindowSolver

        return CasadiWindowSolver(formulation)
    if backend == "pyomo":
        from ccong.optimize.pyomo_backend import PyomoWindowSolver

        return PyomoWindowSolver(formulation)
    raise ValueError(f"backend = {backend!r} is unknown; use 'casadi' or 'pyomo'")


def _failed_window_notes(run: MpcRun) -> list[str]:
    """What a planner should read into windows where no start succeeded: a solver that converged nowhere
    differs from a converged optimum that re-simulated a hair worse than a start plan on the exact model."""
    notes = []
    if run.windows_unconverged:
        notes.append(f"{run.windows_unconverged} window(s) found no converged plan; the best feasible start was "
                     "applied")
    gap = run.kept_start_gap_max
    if run.windows_kept_start and gap is not None:
        notes.append(f"in {run.windows_kept_start} window(s) the NLP converged, but its optimum re-simulated on "
                     f"the exact model up to {100 * gap:.2g} % worse than the best start plan (the smoothed model's "
                     "mismatch); the best feasible plan seen was applied")
    return notes


def run_analysis(
    scenario: Scenario,
    options: AnalysisOptions | None = None,
    progress: Callable[[Progress], None] | None = None,
    should_cancel: Callable[[], bool] | None = None,
    observed: dict[str, np.ndarray] | None = None,
) -> AnalysisResult:
    """Controllable congestion of one scenario: uncontrolled plant, MPC, controlled plant re-simulated."""
    options = options or AnalysisOptions()
    one_blas_thread()  # before the first simulation, at either fidelity (ccong.optimize.threads)
    horizon_notes = options.horizon_notes()  # of the horizons asked for (a screen sets its own np)
    solver_for: Callable[[str], WindowSolver] | None = None
    if options.fidelity == "screen":  # issue 30: the screen's horizons and windows (ccong.analysis.screen)
        options = screen_options(options)
        solver_for = screen_solver(options)
    if solver_for is None:
        solver_for = lambda formulation: make_solver(options.backend, formulation)  # noqa: E731
    started = time.perf_counter()
    notes = scenario.stability_warnings()
    for msg in notes:
        warnings.warn(msg, stacklevel=2)
    notes += horizon_notes
    n_p, n_c = options.horizons
    uncontrolled = simulate_plan(scenario, None)
    deadline = time.monotonic() + options.max_total_s if options.max_total_s else None
    _check_interventions(scenario, options)
    chosen, candidates, skipped = run_candidates(
        scenario, options, solver_for,
        progress=progress, should_cancel=should_cancel, deadline=deadline, uncontrolled=uncontrolled)
    # the windows reported are those of the MPC whose plan is applied, the analysis's own where no control won
    run = chosen.run if chosen.run is not None else candidates[0].run
    assert run is not None
    # the reported metric comes from the applied plan re-simulated on the exact model
    controlled = chosen.trajectory
    metrics = metrics_of(scenario, uncontrolled, controlled)
    full = None
    if options.bound == "full-horizon":
        full = full_horizon_optimum(scenario.params, scenario.initial_model_state, scenario.exogenous, options,
                                    make_solver(options.backend, options.resolved_formulation), chosen.plan)
    for kind in interventions_of(options.interventions):
        if kind.caps_speed and kind.input in chosen.plan:
            broken = violations(kind.options_of(options), chosen.plan[kind.input])
            if broken:
                notes.append(f"applied limits break operational constraints: {broken}")
    notes += _queue_notes(scenario, options, controlled)
    if chosen.run is None:
        mpcs = [c for c in candidates if c.run is not None]
        best_mpc = min(mpcs, key=lambda c: c.value)
        notes.append(f"no control beat every MPC's plan re-simulated on the exact model (the best, "
                     f"{best_mpc.spec.label}, reached {best_mpc.value:.6g} against {chosen.value:.6g} "
                     f"{MEASURES[options.measure].unit} without control): the result is no control, and its "
                     "controllable share is 0 (plan_from: no-control)")
    if chosen.spec.rollout:
        notes.append(f"the plain MPC's plan re-simulated worse than no control, so the MPC ran again as a rollout "
                     f"(a window's plan applied only where it, then no control, beat no control to the period's end): "
                     f"its plan is the result (plan_from: {chosen.spec.label})")
    if skipped:
        notes.append(f"the time budget (max_total_s) ran out before the candidate MPCs {', '.join(skipped)}; "
                     "the result is the best of those that ran (raise max_total_s for all)")
    if metrics.congested and metrics.controllable_congestion < 0:
        notes.append("the controlled run is slower than the uncontrolled one: the MPC found no useful control")
    notes += _failed_window_notes(run)
    planner = {tag: planner_metrics(scenario, t.rho, t.v, t.q, t.queued_veh())
               for tag, t in (("uncontrolled", uncontrolled), ("controlled", controlled))}
    if observed and {"density", "speed", "flow"} <= observed.keys():
        flow = observed["flow"]
        if len(flow) == scenario.steps + 1:  # one row per state: rows 1..K, as the model's states 1..K
            flow = flow[1:]
        planner["observed"] = planner_metrics(scenario, observed["density"], observed["speed"], flow)
    windows = [w.as_dict() for w in run.windows]
    solved = [w for w in windows if w["status"] != FREE_FLOW_STATUS]
    iters = [w["iterations"] for w in solved]  # of the windows solved (the free-flow screen solves none)
    measures = measures_of(scenario, uncontrolled, controlled)
    bound, full_traj = bound_report(scenario, options, run, measures, full)
    summary: dict[str, Any] = {
        "scenario": scenario.name,
        **metrics.as_dict(),
        **{MEASURES[k].controllable_key: v["controllable"] for k, v in measures.items() if k != "tts"},
        "measures": measures,
        "interventions": list(options.interventions),
        "measure": options.measure,
        "bound": bound,
        "plan_from": chosen.spec.label,
        "no_control_won": chosen.run is None,
        "candidates": candidates_report(scenario, candidates, chosen, lambda traj: {
            key: row["controllable"] for key, row in measures_of(scenario, uncontrolled, traj).items()}),
        "ramps": ramps_of(scenario, options),
        "windows": len(windows),
        "windows_failed": run.windows_failed,
        "windows_unconverged": run.windows_unconverged,
        "windows_kept_start": run.windows_kept_start,
        "kept_start_gap_max": run.kept_start_gap_max,
        "windows_fallback": sum(1 for w in run.windows if w.starts_tried > 1),
        "windows_free_flow": len(windows) - len(solved),
        "iterations_median": float(np.median(iters)) if iters else 0.0,
        "iterations_max": int(max(iters)) if iters else 0,
        "window_seconds_median": float(np.median([w["seconds"] for w in solved])) if solved else 0.0,
        "window_seconds_max": float(max(w["seconds"] for w in solved)) if solved else 0.0,
        "active_limit_share": float(np.mean([w["active_share"] for w in windows])) if windows else 0.0,
        "backend": options.backend,
        "formulation": options.resolved_formulation,
        "np": n_p,
        "nc": n_c,
        **screen_summary(options),
        "starts": options.starts,
        "relaxed_start": options.relaxed_start,
        "constraints": options.constraints.model_dump(),
        "steps": scenario.steps,
        "step_s": scenario.step_s,
        "planner_metrics": planner,
        "warnings": notes,
        "wall_s": time.perf_counter() - started,
    }
    if options.controllers:  # deployable controllers beside the MPC (issue 12)
        from ccong.controllers.report import controllers_block

        summary["controllers"] = controllers_block(scenario, options, summary, uncontrolled)
    fields = {**state_fields("uncontrolled", uncontrolled), **state_fields("controlled", controlled)}
    for kind in interventions_of(options.interventions):
        if kind.input in chosen.plan:
            fields[kind.field] = chosen.plan[kind.input]
        if full is not None and kind.input in full.plan:
            fields[f"{kind.field}_full_horizon"] = full.plan[kind.input]
    if full_traj is not None:
        fields.update(state_fields("full_horizon", full_traj))
    return AnalysisResult(summary=summary, windows=windows, fields=fields, geometry=geometry_of(scenario),
                          observed=observed)


def ramps_of(scenario: Scenario, options: AnalysisOptions) -> list[dict[str, Any]]:
    """The queued on-ramps as the figures and tables draw them: segment, capacity, whether metered, and the
    queue limit this analysis applied (None = none; the option overrides the scenario's, and only with rm)."""
    p = scenario.params
    limits = max_ramp_queue(p, options)
    return [{"segment": int(p.ramp_segment[j]), "capacity_veh_h": float(p.ramp_capacity_veh_h[j]),
             "metered": bool(p.ramp_metered[j]), "max_queue_veh": float(limits[j]) if np.isfinite(limits[j]) else None}
            for j in range(p.n_ramps)]


def _check_interventions(scenario: Scenario, options: AnalysisOptions) -> None:
    """Refuse an intervention the corridor cannot carry, naming the field to set."""
    refused = unavailable(options.interventions, scenario.params)
    if refused:
        raise ScenarioError(refused[0][1])


def _queue_notes(scenario: Scenario, options: AnalysisOptions, controlled: Trajectory) -> list[str]:
    """A ramp queue above its limit in the controlled run (the limit is a constraint of each window NLP;
    a window whose NLP found no plan within it falls back to a start plan)."""
    if not controlled.ramp_queue.shape[1]:
        return []
    limit = max_ramp_queue(scenario.params, options)
    worst = controlled.ramp_queue.max(axis=0) - limit
    return [f"on-ramp at segment {int(scenario.params.ramp_segment[j])}: queue reached "
            f"{controlled.ramp_queue[:, j].max():.1f} veh, above its limit {limit[j]:g} veh"
            for j in np.flatnonzero(worst > 1e-3)]


#: why the report carries no certified upper bound (docs/engine.md, "How good is the bound?")
UPPER_BOUND_NOTE = (
    "no certified upper bound: METANET's transient flows can exceed the equilibrium capacity (speeds above "
    "V(rho) raise q = rho v lambda), so no throughput limit holds for every speed plan, and the NLP is "
    "non-convex; the full-horizon value is a better local optimum, not a certificate")


def bound_report(scenario: Scenario, options: AnalysisOptions, run: Any, measures: dict[str, dict[str, float]],
                 full: FullHorizonResult | None) -> tuple[dict[str, Any], Trajectory | None]:
    """How far the MPC's number may sit from the optimum: the MPC's share of the objective measure, the
    full-horizon optimum's (when asked), the best, the gap in percentage points, and whether an IPOPT
    limit stopped any solve."""
    key = options.measure
    m = measures[key]
    mpc_share = float(m["controllable"])
    limit_hit = any(a.get("outcome") == "limit" for w in run.windows for a in w.attempts)
    out: dict[str, Any] = {"measure": key, "mpc": mpc_share, "starts": options.starts, "full_horizon": None,
                           "full_horizon_wall_s": None, "full_horizon_cpu_s": None, "full_horizon_source": None,
                           "upper_bound": None, "upper_bound_note": UPPER_BOUND_NOTE}
    traj = None
    if full is not None:
        traj = simulate_plan(scenario, full.plan)
        value = float(MEASURES[key].value(EXACT, scenario.params, traj))
        excess = m["uncontrolled"] - m["floor"]
        share = 1.0 - (value - m["floor"]) / excess if excess > 1e-9 * max(abs(m["uncontrolled"]), 1.0) else 0.0
        out.update(full_horizon=share, full_horizon_wall_s=full.seconds, full_horizon_cpu_s=full.cpu_seconds,
                   full_horizon_source=full.source,
                   full_horizon_attempts=full.attempts)
        limit_hit = limit_hit or full.stopped_by_limit
    best = max(v for v in (out["mpc"], out["full_horizon"]) if v is not None)
    out.update(best=best, gap_pp=100.0 * (best - mpc_share), limit_stopped_a_solve=limit_hit)
    return out, traj
