"""The plans an analysis chooses among: its own MPC, and MPCs of simpler problems whose plans are also
plans of it.

Any plan of one intervention is a plan of a set that contains it (the other controls at their no-control
values), and a delay-optimal plan is a plan for an emission objective too. The receding-horizon MPC is a
local, myopic optimizer, so with both controls, or with an emission objective, it can end below such a
plan (measured on synthetic-merge: VSL+RM 58.7 % against RM alone 59.5 %; the CO2-optimal MPC with VSL
emitted more CO2 than the delay-optimal one). An analysis therefore also runs, by default
(``candidate_plans = "auto"``):

- the MPC of each single intervention, when more than one is asked for;
- the delay-optimal (TTS) MPC of the same interventions and of each single one, when the objective is not
  TTS;

re-simulates every plan on the exact model and reports the best by the objective measure. Every
candidate's controllable shares stay in the result (``candidates``), so a planner also reads VSL alone and
RM alone from a VSL+RM analysis, and the delay-optimal plan's emissions beside the emission-optimal plan's.

The no-control plan (nothing posted: every limit at its maximum, every ramp unmetered, which obeys every
hold, spatial, temporal and minimum-rate rule) is the last candidate of every analysis, whatever
``candidate_plans`` says: it costs no solve (its run is the uncontrolled run) and it wins only where every
MPC's re-simulated plan is strictly worse, so the reported controllable share of the objective is never
below zero. ``plan_from`` then reads ``"no-control"``.

Where no control beats every MPC, the analysis's own MPC runs once more as a rollout
(``run_mpc(rollout=True)``: a window's plan is applied only if its applied steps, then no control to the
period's end, spend no more than no control from the same state), whatever ``candidate_plans`` says. Its
closed loop spends no more than no control (TTS, no rule holding a limit down), and it keeps what control
pays: on I-24 11/30 with a 1-minute hold (Np 12) the plain MPC's windows each won inside their 2 minutes
but left a state that jammed for the rest of the day (1388 veh-h against 552.9 without control) on a 1e-12
change of the demand, where the unchanged demand gave 64.3 % (docs/results/speed-floor.md). Its label is
the own MPC's with ``ROLLOUT_SUFFIX``; it is chosen only where it is strictly better than no control.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ccong.analysis.options import AnalysisOptions, SolverLimits
from ccong.analysis.plant import simulate_plan
from ccong.analysis.result import BudgetExceeded, Progress
from ccong.interventions import interventions_of
from ccong.measures import MEASURES
from ccong.model.ops import EXACT
from ccong.model.simulate import Trajectory
from ccong.optimize.feasibility import Plan
from ccong.optimize.mpc import MpcRun, run_mpc
from ccong.optimize.window import WindowSolver
from ccong.scenario import Scenario

#: the label (``plan_from``) of the no-control candidate
NO_CONTROL = "no-control"
#: the label suffix of the rollout candidate (see the module doc)
ROLLOUT_SUFFIX = " (rollout)"


@dataclass(frozen=True)
class CandidateSpec:
    """One MPC an analysis runs: which interventions it controls and which measure it minimises; no
    interventions = the no-control plan."""

    interventions: tuple[str, ...]
    measure: str
    rollout: bool = False  # the MPC with the rollout check (see the module doc)

    def options_for(self, options: AnalysisOptions) -> AnalysisOptions:
        """The analysis's options for this candidate's MPC: its interventions and measure."""
        return options.model_copy(update={"interventions": list(self.interventions), "measure": self.measure})

    @property
    def label(self) -> str:
        if not self.interventions:
            return NO_CONTROL
        return f"{','.join(self.interventions)} / {self.measure}" + (ROLLOUT_SUFFIX if self.rollout else "")


@dataclass
class Candidate:
    spec: CandidateSpec
    run: MpcRun | None  # None: the no-control candidate (no MPC ran)
    plan: Plan  # completed to every input of the analysis's interventions (absent controls at no control)
    trajectory: Trajectory  # the plan re-simulated on the exact model
    value: float  # the analysis's objective measure of that trajectory
    seconds: float


def candidate_specs(options: AnalysisOptions) -> list[CandidateSpec]:
    """The analysis's own MPC first, then (``candidate_plans = "auto"``) each single intervention of a
    multi-intervention set, then, when the objective is not TTS, the delay-optimal MPC of the set and of
    each single intervention. So the candidates of a set always contain those of each of its single
    interventions under the same measure, and VSL+RM cannot report less than VSL or RM alone."""
    own = CandidateSpec(tuple(options.interventions), options.measure)
    if options.candidate_plans == "none":
        return [own]
    sets = [own.interventions] + ([(key,) for key in own.interventions] if len(own.interventions) > 1 else [])
    measures = [own.measure] + (["tts"] if own.measure != "tts" else [])
    return [CandidateSpec(s, m) for m in measures for s in sets]


def run_candidates(
    scenario: Scenario,
    options: AnalysisOptions,
    make_solver: Callable[[str], WindowSolver],
    progress: Callable[[Progress], None] | None = None,
    should_cancel: Callable[[], bool] | None = None,
    deadline: float | None = None,
    uncontrolled: Trajectory | None = None,
) -> tuple[Candidate, list[Candidate], list[str]]:
    """Run every candidate MPC, re-simulate its plan, and return (the best by the objective, all of them
    with the no-control candidate last, the labels of those the time budget left out). Ties go to the
    earlier candidate (the analysis's own MPC first, no control last), except that the rollout (run only where
    no control beat every MPC, placed after them) is chosen only where it beats no control. When ``deadline`` passes after the
    analysis's own MPC finished, the remaining candidates are skipped rather than the analysis failed.
    Progress counts the windows of all runs together; ``make_solver(formulation)`` builds a window solver;
    ``uncontrolled`` is the plant without control (simulated here when not given)."""
    specs = candidate_specs(options)
    n_p, n_c = options.horizons
    per_run = len(range(0, scenario.steps, n_c))
    total = per_run * len(specs)
    started = time.perf_counter()
    objective = MEASURES[options.measure]
    out: list[Candidate] = []
    skipped: list[str] = []
    nothing = no_control_candidate(scenario, options, uncontrolled)
    index = 0
    while index < len(specs):
        spec = specs[index]
        run_options = spec.options_for(options)

        def run_progress(p: Progress, done_before: int = index * per_run, windows: int = total) -> None:
            if progress is not None:
                progress(Progress(done_before + p.windows_done, windows, time.perf_counter() - started))

        t0 = time.perf_counter()
        try:
            run = run_mpc(
                scenario.params, scenario.initial_model_state, scenario.exogenous,
                solver=make_solver(run_options.resolved_formulation),
                options=run_options, n_p=n_p, n_c=n_c, starts=options.starts,
                limits=SolverLimits(max_iter=options.max_iter, max_cpu_s=options.max_cpu_s),
                progress=run_progress, should_cancel=should_cancel, deadline=deadline,
                relaxed_solver=make_solver("cap-inequality") if options.relaxed_start else None,
                rollout=spec.rollout,
            )
        except BudgetExceeded:
            if not out:  # the analysis's own MPC did not finish: nothing to report
                raise
            skipped.append(spec.label)
            break
        plan = complete_plan(scenario, options, run.plan)
        traj = simulate_plan(scenario, plan)
        value = float(objective.value(EXACT, scenario.params, traj))
        out.append(Candidate(spec, run, plan, traj, value, time.perf_counter() - t0))
        index += 1
        if index == len(specs) and not any(c.value <= nothing.value for c in out) and not spec.rollout:
            specs.append(CandidateSpec(specs[0].interventions, specs[0].measure, rollout=True))
            total += per_run
    skipped += [spec.label for spec in specs[len(out) + len(skipped):]]
    out.append(nothing)
    return chosen_candidate(out), out, skipped


def chosen_candidate(candidates: list[Candidate]) -> Candidate:
    """The best of ``candidates`` (the no-control one last) by the objective: ties go to the earlier one, and
    the rollout counts only where it is strictly better than no control, so a rollout that equals no control
    leaves the result at no control (CC 0, ``plan_from: no-control``), never below it."""
    nothing = candidates[-1]
    best = min(candidates, key=lambda c: c.value)  # min keeps the first of equal values
    if best.spec.rollout and not best.value < nothing.value:
        best = nothing
    return best


def no_control_candidate(scenario: Scenario, options: AnalysisOptions,
                         uncontrolled: Trajectory | None = None) -> Candidate:
    """No control: the plan posts each control's no-control value (limits at their maximum, ramps at their
    capacity) and its trajectory is the uncontrolled run itself, so its share of every measure is 0."""
    traj = uncontrolled if uncontrolled is not None else simulate_plan(scenario, None)
    value = float(MEASURES[options.measure].value(EXACT, scenario.params, traj))
    return Candidate(CandidateSpec((), options.measure), None, complete_plan(scenario, options, {}), traj, value, 0.0)


def complete_plan(scenario: Scenario, options: AnalysisOptions, plan: Plan) -> Plan:
    """``plan`` with every input of the analysis's interventions, absent ones at their no-control values."""
    p, steps = scenario.params, scenario.steps
    full = dict(plan)
    for kind in interventions_of(options.interventions):
        if kind.input not in full:
            full[kind.input] = kind.no_control(p, steps)
    return full


def candidates_report(scenario: Scenario, candidates: list[Candidate], chosen: Candidate,
                      measure_shares: Callable[[Trajectory], dict[str, float]]) -> list[dict[str, Any]]:
    """One row per candidate: what it controlled and minimised, every measure's controllable share of its
    plan (``controllable``: {measure: share}), its failed windows and wall time, and whether it was chosen
    (the no-control row: no interventions, label "no-control", shares 0)."""
    rows = []
    for c in candidates:
        rows.append({
            "interventions": list(c.spec.interventions),
            "measure": c.spec.measure,
            "label": c.spec.label,
            "objective_value": c.value,
            "controllable": measure_shares(c.trajectory),
            "windows_failed": c.run.windows_failed if c.run is not None else 0,
            "wall_s": round(c.seconds, 2),
            "chosen": c is chosen,
        })
    return rows

