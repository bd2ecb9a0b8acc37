"""The screening estimate (issue 30): options.fidelity = "screen" returns the full result's shape with its
plan re-simulated on the exact model and its stated error; the coarse grid the benchmark measures keeps the
CFL condition and maps its plans back to the fine grid."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ccong.analysis.engine import run_analysis
from ccong.analysis.options import AnalysisOptions, ConstraintOptions, SolverLimits
from ccong.analysis.plant import metrics_of, simulate_plan
from ccong.analysis.screen import SCREEN_ERROR_POINTS, coarse_grid, screen_horizons
from ccong.builtin import synthetic_bottleneck, synthetic_merge
from ccong.cli import main as cli_main
from ccong.model.metanet import RAMP_RATE, SPEED_LIMIT

#: a short case: the first 240 steps at peak 5500 (the jam forms and the MPC removes part of it)
STEPS = 240


@pytest.fixture(scope="module")
def pair() -> tuple[dict, dict, object]:
    scenario = synthetic_bottleneck(5500, STEPS)
    full = run_analysis(scenario, AnalysisOptions())
    screen = run_analysis(scenario, AnalysisOptions(fidelity="screen"))
    return full, screen, scenario


def test_a_screen_has_the_full_shape_and_says_it_is_a_screen(pair: tuple) -> None:
    full, screen, _ = pair
    assert set(screen.summary) == set(full.summary)
    assert set(screen.fields) == set(full.fields)
    assert screen.summary["fidelity"] == "screen" and full.summary["fidelity"] == "full"
    assert screen.summary["screen_error_points"] == SCREEN_ERROR_POINTS and full.summary["screen_error_points"] is None
    assert screen.summary["screen_error_basis"]
    # fewer windows: Np 60, Nc 30
    assert (screen.summary["np"], screen.summary["nc"]) == (60, 30) and screen.summary["windows"] == STEPS // 30
    assert full.summary["windows"] == STEPS // 5


def test_a_screened_cc_is_its_plan_re_simulated_on_the_exact_model(pair: tuple) -> None:
    _, screen, scenario = pair
    plan = {SPEED_LIMIT: screen.fields["speed_limits"]}
    m = metrics_of(scenario, simulate_plan(scenario, None), simulate_plan(scenario, plan))
    assert screen.summary["controllable_congestion"] == pytest.approx(m.controllable_congestion, abs=1e-12)
    assert screen.summary["controllable_congestion"] > 0.05  # it controls: the case is not trivially zero


def test_a_screened_cc_is_within_its_stated_error_of_the_full_mpc(pair: tuple) -> None:
    full, screen, _ = pair
    gap = 100 * abs(screen.summary["controllable_congestion"] - full.summary["controllable_congestion"])
    assert gap <= SCREEN_ERROR_POINTS


def test_screen_horizons_keep_a_hold_block_whole() -> None:
    assert screen_horizons(AnalysisOptions()) == (60, 30)
    assert screen_horizons(AnalysisOptions(np=30, nc=3)) == (45, 22)
    held = AnalysisOptions(constraints=ConstraintOptions(hold_steps=10))  # Np = 20, Nc = 10
    assert screen_horizons(held) == (30, 10)
    held = AnalysisOptions(np=40, constraints=ConstraintOptions(hold_steps=7))
    assert screen_horizons(held) == (60, 28)
    assert screen_horizons(AnalysisOptions(np=300, nc=5)) == (400, 200)


def test_the_cli_screen_flag_runs_a_screen(capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli_main(["run", "synthetic-bottleneck", "--steps", "60", "--screen", "--json", "--quiet"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["fidelity"] == "screen" and summary["nc"] == 30


@pytest.mark.parametrize("sf, tf", [(2, 2), (3, 2), (2, 3), (4, 4)])
def test_the_coarse_grid_respects_cfl_and_the_corridor(sf: int, tf: int) -> None:
    fine = synthetic_bottleneck(5500, 120)
    grid = coarse_grid(fine, sf, tf)
    c = grid.coarse
    for cell, seg in zip(grid.cells, c.segments, strict=True):
        assert seg.v_free_kmh <= seg.length_km / c.step_h + 1e-9  # CFL on the coarse step
        assert len({fine.segments[i].lanes for i in cell}) == 1  # no cell across the lane drop
    assert sorted(i for cell in grid.cells for i in cell) == list(range(fine.n_segments))
    assert c.step_s == grid.time_factor * fine.step_s and c.steps == -(-fine.steps // grid.time_factor)
    assert sum(s.length_km for s in c.segments) == pytest.approx(sum(s.length_km for s in fine.segments))
    zone = [i for cell in grid.cells[c.control_zone.first_segment:c.control_zone.last_segment + 1] for i in cell]
    assert zone == list(range(fine.control_zone.first_segment, fine.control_zone.last_segment + 1))
    # the same vehicles in the corridor at the start and the same demand in total
    a, ac = fine.arrays, c.arrays
    assert (ac.rho0 * ac.length_km * ac.lanes).sum() == pytest.approx((a.rho0 * a.length_km * a.lanes).sum())
    assert sum(c.demand_veh_h) * c.step_s == pytest.approx(sum(fine.demand_veh_h) * fine.step_s)


def test_a_coarse_plan_maps_to_the_fine_grid_cell_by_cell_and_step_by_step() -> None:
    fine = synthetic_merge(1200, 100)
    grid = coarse_grid(fine, 2, 2)
    c = grid.coarse
    rng = np.random.default_rng(0)
    coarse_plan = {SPEED_LIMIT: rng.uniform(20, 120, (c.steps, c.params.n_controlled)),
                   RAMP_RATE: rng.uniform(200, 1800, (c.steps, c.params.n_metered))}
    plan = grid.fine_plan(coarse_plan)
    assert plan[SPEED_LIMIT].shape == (fine.steps, fine.params.n_controlled)
    assert plan[RAMP_RATE].shape == (fine.steps, fine.params.n_metered)
    first = fine.control_zone.first_segment
    for t in (0, 1, 57, fine.steps - 1):
        for cell_index, cell in enumerate(grid.cells):
            for seg in cell:
                if fine.control_zone.first_segment <= seg <= fine.control_zone.last_segment:
                    j = cell_index - c.control_zone.first_segment
                    assert plan[SPEED_LIMIT][t, seg - first] == coarse_plan[SPEED_LIMIT][t // 2, j]
        assert plan[RAMP_RATE][t, 0] == coarse_plan[RAMP_RATE][t // 2, 0]
    assert c.on_ramps[0].segment == next(k for k, cell in enumerate(grid.cells) if 18 in cell)
    assert simulate_plan(fine, plan).finite  # a plan the exact model runs


def _condensed_run(scenario: object, options: AnalysisOptions) -> tuple[object, object]:
    from ccong.analysis.candidate_plans import run_candidates
    from ccong.optimize.condensed import CondensedWindowSolver, block_steps_for

    n_c = options.horizons[1]
    best, _, _ = run_candidates(scenario, options, lambda formulation: CondensedWindowSolver(block_steps_for(options, n_c)))  # type: ignore[arg-type]
    return best, options


def test_the_condensed_lever_controls_a_short_jam_and_obeys_the_posting_rules() -> None:
    """The benchmark's condensed windows (single shooting, control blocks): its plan re-simulated on the exact
    model removes delay on the short jam, and a hold of 6 steps and a spatial bound of 10 km/h hold in it."""
    from ccong.optimize.constraints import violations

    scenario = synthetic_bottleneck(5500, STEPS)
    rules = ConstraintOptions(hold_steps=6, max_spatial_step_kmh=10.0)
    best, options = _condensed_run(scenario, AnalysisOptions(np=60, nc=30, relaxed_start=False, constraints=rules))
    m = metrics_of(scenario, simulate_plan(scenario, None), best.trajectory)  # type: ignore[attr-defined]
    assert best.run is not None and m.controllable_congestion > 0.05  # type: ignore[attr-defined]
    assert violations(rules, best.plan[SPEED_LIMIT]) == {}  # type: ignore[attr-defined]


def test_condensed_blocks_are_whole_hold_blocks_that_divide_the_control_horizon() -> None:
    from ccong.optimize.condensed import block_steps_for

    assert block_steps_for(AnalysisOptions(), 30) == 5
    assert block_steps_for(AnalysisOptions(), 32) == 4  # the largest block up to 5 that divides Nc
    assert block_steps_for(AnalysisOptions(constraints=ConstraintOptions(hold_steps=6)), 30) == 6
    assert block_steps_for(AnalysisOptions(constraints=ConstraintOptions(hold_steps=4)), 32) == 4
    assert block_steps_for(AnalysisOptions(constraints=ConstraintOptions(hold_steps=10)), 30) == 10
    # a temporal bound limits each change: blocks of one hold block, or of one step
    assert block_steps_for(AnalysisOptions(constraints=ConstraintOptions(max_temporal_step_kmh=2.0)), 30) == 1
    assert block_steps_for(AnalysisOptions(constraints=ConstraintOptions(max_temporal_step_kmh=2.0, hold_steps=6)), 30) == 6


def test_the_condensed_window_runs_metanets_step_and_its_cost_is_the_total_time_spent() -> None:
    """The condensed window's states are METANET's smoothed ``step`` run forward (the same equations as every
    engine) and its objective is ``total_time_spent`` of them, to rounding, under a blocked plan."""
    from ccong.model.ops import Ops
    from ccong.model.simulate import simulate, total_time_spent
    from ccong.optimize.condensed import CONDENSED_EPS, _build, fitted_values

    scenario = synthetic_bottleneck(5500, STEPS)
    p, k, block = scenario.params, 60, 10
    built = _build(p, AnalysisOptions(), k, block, CONDENSED_EPS, 5, "lbfgsb", k)
    start = simulate(p, scenario.initial_model_state, None, scenario.exogenous.window(0, 120)).state(120)
    exo = scenario.exogenous.window(120, k)
    z = np.linspace(40.0, 120.0, p.n_controlled * built.blocks).reshape(p.n_controlled, built.blocks)
    x0 = np.concatenate([start.rho, start.v, [start.w], np.asarray(start.ramp_queue, dtype=float)])
    e = np.column_stack([exo.demand, exo.rho_downstream, exo.ramp_inflow, exo.split_ratio, exo.ramp_demand]).T
    fit = fitted_values(p)
    plan = {SPEED_LIMIT: np.repeat(z.T, block, axis=0)[:k]}
    traj = simulate(p, start, plan, exo, Ops(smooth=True, eps=CONDENSED_EPS))
    states = np.asarray(built.states(x0, z, e, fit))
    assert np.allclose(states[:p.n].T, traj.rho[1:], rtol=1e-10, atol=1e-9)
    assert np.allclose(states[p.n:2 * p.n].T, traj.v[1:], rtol=1e-10, atol=1e-9)
    cost = float(built.cost(x0, z, e, fit))
    assert cost == pytest.approx(float(total_time_spent(Ops(), p, traj)), rel=1e-10)
    # the bound-only window's L-BFGS-B reads the compiled value and gradient: the same TTS
    assert built.value_and_gradient is not None
    value, _ = built.value_and_gradient(np.ravel(z, order="F"), x0, e, fit, np.ones(k))
    assert float(value) == pytest.approx(cost, rel=1e-13)


def test_one_compiled_window_serves_every_window_length_and_every_calibrated_day_of_a_corridor() -> None:
    """The fitted parameters are inputs and a shorter window is the horizon's window with its later steps
    weighted 0: the same function gives each day's and each length's own TTS and gradient."""
    from ccong.model.ops import Ops
    from ccong.model.simulate import simulate, total_time_spent
    from ccong.optimize.condensed import CONDENSED_EPS, _build, fitted_values

    scenario = synthetic_bottleneck(5800, STEPS)
    p, horizon, block = scenario.params, 60, 10
    other_day = p.replace(tau_h=p.tau_h * 1.3, kappa=p.kappa * 0.8, rho_cr=np.asarray(p.rho_cr) * 1.05)
    start = simulate(p, scenario.initial_model_state, None, scenario.exogenous.window(0, 150)).state(150)
    x0 = np.concatenate([start.rho, start.v, [start.w], np.asarray(start.ramp_queue, dtype=float)])
    functions, values = set(), []
    for params in (p, other_day):
        for k in (60, 22):
            built = _build(params, AnalysisOptions(), k, block, CONDENSED_EPS, 5, "lbfgsb", horizon)
            assert built.value_and_gradient is not None and built.horizon_blocks == 6
            functions.add(id(built.value_and_gradient))
            exo = scenario.exogenous.window(150, k)
            e = np.column_stack([exo.demand, exo.rho_downstream, exo.ramp_inflow, exo.split_ratio, exo.ramp_demand]).T
            z = np.linspace(40.0, 120.0, p.n_controlled * built.blocks).reshape(p.n_controlled, built.blocks)
            traj = simulate(params, start, {SPEED_LIMIT: np.repeat(z.T, block, axis=0)[:k]}, exo,
                            Ops(smooth=True, eps=CONDENSED_EPS))
            # the horizon's window: this window's blocks, then fixed ones; its series held after step k
            tail = np.tile(z[:, -1:], (1, 6 - built.blocks))
            e_h = np.hstack([e, np.repeat(e[:, -1:], horizon - k, axis=1)])
            weights = np.concatenate([np.ones(k), np.zeros(horizon - k)])
            value, gradient = built.value_and_gradient(np.ravel(np.hstack([z, tail]), order="F"), x0, e_h,
                                                        fitted_values(params), weights)
            assert float(value) == pytest.approx(float(total_time_spent(Ops(), params, traj)), rel=1e-10)
            own = float(built.cost(x0, z, e, fitted_values(params)))
            assert float(value) == pytest.approx(own, rel=1e-12)
            assert np.all(np.asarray(gradient).ravel()[z.size:] == 0.0)  # the fixed blocks after the window
            values.append(float(value))
    assert len(functions) == 1  # one function (compiled once) for both days and both lengths
    assert abs(values[0] - values[2]) > 1e-3 * values[0]  # the other day's parameters change the TTS


def test_a_screen_window_solves_from_the_start_that_spends_least_and_a_full_one_keeps_the_cascade_order() -> None:
    """The screen solves each window from one start: the start plan whose exact window TTS is least (the
    driver orders a screen's starts so); the full MPC keeps the paper's cascade order (previous plan first)."""
    from ccong.analysis.screen import screen_options, screen_solver
    from ccong.model.simulate import simulate
    from ccong.optimize.mpc import _solve_window
    from ccong.optimize.starts import cascade
    from ccong.optimize.window import WindowProblem, window_objective_exact

    scenario = synthetic_bottleneck(5800, STEPS)
    p, k, t0 = scenario.params, 60, 150
    start = simulate(p, scenario.initial_model_state, None, scenario.exogenous.window(0, t0)).state(t0)
    # the previous window posted 60 km/h everywhere: in this jam the shifted plan is not the best start
    previous = {SPEED_LIMIT: np.full((k, p.n_controlled), 60.0)}
    for fidelity in ("screen", "full"):
        options = AnalysisOptions(fidelity=fidelity)
        options = screen_options(options) if fidelity == "screen" else options
        problem = WindowProblem(p, start, scenario.exogenous.window(t0, k), t0, {SPEED_LIMIT: previous[SPEED_LIMIT][-1]}, options)
        values = {s.name: window_objective_exact(problem, s.plan) for s in cascade(problem, previous, 30)}
        solver = screen_solver(options)("smooth") if fidelity == "screen" else None
        if solver is None:
            from ccong.analysis.engine import make_solver

            solver = make_solver(options.backend, options.resolved_formulation)
        recording = _Recording(solver)
        _, record = _solve_window(problem, recording, previous, 30, options.starts, SolverLimits(), 0, None, None)
        tried = recording.tried
        assert record.succeeded
        if fidelity == "screen":
            assert tried == [min(values, key=values.__getitem__)] and tried[0] != "previous"
        else:
            assert tried[0] == "previous"


class _Recording:
    """A real window solver, noting which start each solve begins from."""

    def __init__(self, solver: object) -> None:
        self.solver = solver
        self.name = getattr(solver, "name", "")
        self.profile = getattr(solver, "profile", None)
        self.tried: list[str] = []

    def solve(self, problem, start, limits):  # type: ignore[no-untyped-def]
        self.tried.append(start.name)
        return self.solver.solve(problem, start, limits)  # type: ignore[attr-defined]
