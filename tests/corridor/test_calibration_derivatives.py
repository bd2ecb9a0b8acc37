"""The calibration NLP's constraint Jacobian and Lagrangian Hessian assembled from one step's
(``calibration.derivatives``) are CasADi's own, entry for entry, under every layout option: per-segment and
corridor-wide parameters, per-step and blocked ramp series, with and without the anticipation and outflow
rows; and a fit with them reaches the same optimum as one with CasADi's."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import pytest

from ccong.calibrate import CalibrationOptions, calibrate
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
    problem = build_nlp(obs, CalibrationOptions(first_step=0, **layout))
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
    assert new.extra["objective"] == pytest.approx(ref.extra["objective"], rel=1e-6)
    assert new.mape_speed == pytest.approx(ref.mape_speed, abs=1e-6)
    assert new.tts_error == pytest.approx(ref.tts_error, abs=1e-6)
