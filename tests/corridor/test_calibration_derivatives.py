"""The calibration NLP's constraint Jacobian and Lagrangian Hessian assembled from one step's
(``calibration.derivatives``) are CasADi's own, entry for entry, under every layout option: per-segment and
corridor-wide parameters, per-step and blocked ramp series, with and without the anticipation and outflow
rows; the fast solver's Gauss-Newton Hessian is the Lagrangian's without the dynamics rows' curvature; and
a fit with them reaches the same optimum as one with CasADi's, and the fast solver the baseline's."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import pytest

from ccong.calibration.fit import CalibrationOptions, calibrate
from ccong.calibration.nlp import build_nlp
from ccong.io.observed import ObservedFields

from .conftest import synthetic_day

LAYOUTS: list[dict[str, Any]] = [
    {},
    {"shared_params": ("tau_s", "alpha", "v_free_kmh")},
    {"ramp_block_steps": 4},
    {"anticipation_limit": None, "outflow_limit": None},
    {"error_scale": "observed", "weight_tts": 0.0},
]


@pytest.fixture(scope="module")
def short_day() -> ObservedFields:
    """40 steps: CasADi's own derivatives, the reference, take ~30 s to build on the 150-step day."""
    return synthetic_day(steps=40)[0]


@pytest.mark.parametrize("layout", LAYOUTS, ids=lambda d: ",".join(d) or "default")
def test_assembled_derivatives_equal_casadis(short_day: ObservedFields, layout: dict[str, Any]) -> None:
    obs = short_day
    problem = build_nlp(obs, CalibrationOptions(first_step=0, solver="baseline", **layout))
    assert problem.jac_g is not None and problem.hess_lag is not None
    own = ca.nlpsol("reference", "ipopt", problem.nlp, {"expand": True})
    rng = np.random.default_rng(7)
    for _ in range(3):
        x = problem.x0 * (1 + 0.1 * rng.standard_normal(problem.x0.size))
        lam_f, lam_g = rng.uniform(0.1, 2.0), rng.standard_normal(problem.lbg.size)
        g_ref, jac_ref = own.get_function("nlp_jac_g")(x, [])
        g_new, jac_new = problem.jac_g(x, [])
        hess_ref = own.get_function("nlp_hess_l")(x, [], lam_f, lam_g)
        hess_new = problem.hess_lag(x, [], lam_f, lam_g)
        # the same pattern, but for a few entries that are structurally nonzero in one step's function and
        # vanish in CasADi's whole graph (a constant neighbour at the first step): stored zeros, same matrix
        for new_m, ref_m in ((jac_new, jac_ref), (hess_new, hess_ref)):
            assert ref_m.sparsity().is_subset(new_m.sparsity())
            assert new_m.nnz() - ref_m.nnz() <= 2 * obs.n_segments  # the first step's, whatever the length
        np.testing.assert_allclose(g_new.full(), g_ref.full(), rtol=0, atol=1e-12)
        scale_j, scale_h = float(np.abs(jac_ref.full()).max()), float(np.abs(hess_ref.full()).max())
        np.testing.assert_allclose(jac_new.full(), jac_ref.full(), rtol=0, atol=1e-12 * scale_j)
        np.testing.assert_allclose(hess_new.full(), hess_ref.full(), rtol=0, atol=1e-12 * scale_h)


def test_a_fit_with_them_reaches_casadis_optimum(synthetic: tuple[ObservedFields, Any]) -> None:
    obs, _ = synthetic
    fits = {d: calibrate(obs, CalibrationOptions(derivatives=d, first_step=0)) for d in ("assembled", "casadi")}
    new, ref = fits["assembled"], fits["casadi"]
    assert new.solver_status == ref.solver_status
    # the noise-free day is fitted to ~3.5e-8 (errors of a few 1e-6): both solves stop within IPOPT's
    # tolerance of that optimum, and since the speed floor's smooth maximum entered the step they stop at
    # points 6e-11 apart in objective on one machine and 1.1e-10 (0.3 % of it) on another, ~1e-6 in speed MAPE.
    # Wrong derivatives stop orders of magnitude away (the derivatives themselves are compared to 1e-12 above)
    assert new.extra["objective"] == pytest.approx(ref.extra["objective"], rel=0.01)
    assert new.mape_speed == pytest.approx(ref.mape_speed, abs=1e-5)
    assert new.tts_error == pytest.approx(ref.tts_error, abs=1e-5)


@pytest.mark.parametrize("layout", LAYOUTS[:3], ids=lambda d: ",".join(d) or "default")
def test_the_gauss_newton_hessian_is_the_lagrangians_without_the_dynamics_curvature(
        short_day: ObservedFields, layout: dict[str, Any]) -> None:
    obs = short_day
    problem = build_nlp(obs, CalibrationOptions(first_step=0, solver="fast", **layout))
    assert problem.hess_gauss_newton is not None
    own = ca.nlpsol("reference", "ipopt", problem.nlp, {"expand": True})
    dynamics_rows = 2 * obs.n_segments * (obs.steps - 1) + (obs.steps - 1)
    rng = np.random.default_rng(11)
    x = problem.x0 * (1 + 0.1 * rng.standard_normal(problem.x0.size))
    lam_f, lam_g = rng.uniform(0.1, 2.0), rng.standard_normal(problem.lbg.size)
    without = lam_g.copy()
    without[:dynamics_rows] = 0.0
    ref = own.get_function("nlp_hess_l")(x, [], lam_f, without).full()
    new = problem.hess_gauss_newton(x, [], lam_f, lam_g).full()
    np.testing.assert_allclose(new, ref, rtol=0, atol=1e-12 * float(np.abs(ref).max()))
    exact = own.get_function("nlp_hess_l")(x, [], lam_f, lam_g).full()
    assert np.abs(exact - new).max() > 1e-6 * float(np.abs(exact).max())  # the dynamics' curvature is left out


def test_the_fast_solver_holds_the_outflow_limit_as_speed_bounds(short_day: ObservedFields) -> None:
    obs = short_day
    fast = build_nlp(obs, CalibrationOptions(first_step=0, solver="fast"))
    base = build_nlp(obs, CalibrationOptions(first_step=0, solver="baseline"))
    n, K = obs.n_segments, obs.steps - 1
    off = [i - 1 for i in range(1, obs.cells - 1) if obs.off_ramp[i]]
    assert off and base.lbg.size - fast.lbg.size == (n - len(off)) * K
    v_ubx = fast.ubx[fast.layout.slices()["v"]].reshape(K, n)
    limit = CalibrationOptions().outflow_limit * obs.cell_km * 3600.0 / obs.step_s  # type: ignore[operator]
    for i in range(n):
        assert np.all(v_ubx[:, i] == (200.0 if i in off else pytest.approx(limit)))
    assert np.all(base.ubx[base.layout.slices()["v"]] == 200.0)


def test_the_fast_solver_reaches_the_baselines_optimum(synthetic: tuple[ObservedFields, Any]) -> None:
    obs, _ = synthetic
    fits = {s: calibrate(obs, CalibrationOptions(solver=s, first_step=0)) for s in ("fast", "baseline")}
    fast, base = fits["fast"], fits["baseline"]
    assert fast.solver_status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert fast.extra["objective"] == pytest.approx(base.extra["objective"], rel=1e-3, abs=1e-9)
    assert fast.mape_speed == pytest.approx(base.mape_speed, abs=1e-5)
    assert fast.tts_error == pytest.approx(base.tts_error, abs=1e-5)


def test_the_fast_solvers_phases_hand_over_from_gauss_newton_to_the_exact_hessian(
        synthetic: tuple[ObservedFields, Any], monkeypatch: pytest.MonkeyPatch) -> None:
    """The synthetic day's probe at mu 0.01 never leaves it (the adaptive rule takes over: the test above);
    from mu 1e-3 with a short probe and a short Gauss-Newton budget every phase runs, each warm-started
    from the last: probe, Gauss-Newton, exact Hessian."""
    import dataclasses

    import ccong.calibration.options as options
    import ccong.calibration.solve as solve

    obs, _ = synthetic
    monkeypatch.setitem(options.SOLVER_SETTINGS, "fast", dataclasses.replace(options.SOLVER_SETTINGS["fast"],
                                                                             mu_init=1e-3))
    monkeypatch.setattr(solve, "MONOTONE_PROBE_ITER", 15)
    monkeypatch.setattr(solve, "GAUSS_NEWTON_ITER", 19)
    fit = calibrate(obs, CalibrationOptions(first_step=0))
    phases = fit.extra["barrier"].split(", ")
    assert [p.rsplit("/", 1)[0] for p in phases] == ["monotone/gauss-newton", "monotone/gauss-newton",
                                                     "monotone/exact"], phases
    assert fit.iterations == sum(int(p.rsplit("/", 1)[1]) for p in phases)
    assert fit.solver_status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert fit.mape_speed < 5e-3 and fit.tts_error < 1e-3
