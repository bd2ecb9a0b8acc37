"""Runs of one corridor simulated at once (ccong.model.batch) are the runs simulated alone, to the last bit:
the same METANET step on columns, each run's rows stored contiguously; and the stability check that uses it
gives the report of the check that simulates its runs one by one, on the real day with and without the speed
floor (97 of its 178 changes diverge without it)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from ccong_testkit.observed import I24, I24_PARAMS, truncated_i24

from ccong.builtin import builtin_scenario
from ccong.calibration.stability import stability
from ccong.io.observed import load_observed
from ccong.io.params import load_params
from ccong.model.batch import simulate_runs, stacked_params
from ccong.model.simulate import Exogenous, simulate


def _changed(p, exo, seed):  # type: ignore[no-untyped-def]
    """A run of the same corridor with each fitted parameter and the ramp series moved a little."""
    rng = np.random.default_rng(seed)
    moved = {f: np.asarray(getattr(p, f), dtype=float) * rng.uniform(0.97, 1.03, p.n)
             for f in ("v_free_kmh", "rho_cr", "alpha", "tau_h", "nu_km2_h", "kappa")}
    return p.replace(**moved), Exogenous(exo.demand * rng.uniform(0.9, 1.1), exo.rho_downstream,
                                         exo.ramp_inflow * rng.uniform(0.9, 1.1), exo.split_ratio,
                                         exo.ramp_demand * rng.uniform(0.9, 1.1))


@pytest.mark.parametrize("name", ["synthetic-bottleneck", "synthetic-merge"])  # the merge has a queued ramp
def test_runs_at_once_are_the_runs_alone_to_the_last_bit(name: str) -> None:
    scenario = builtin_scenario(name, None, 120)
    runs = [(scenario.params, scenario.exogenous)] + [_changed(scenario.params, scenario.exogenous, s) for s in range(4)]
    together = simulate_runs([p for p, _ in runs], scenario.initial_model_state, [e for _, e in runs])
    for (p, exo), traj in zip(runs, together, strict=True):
        alone = simulate(p, scenario.initial_model_state, None, exo)
        for f in ("rho", "v", "w", "q", "q_origin", "ramp_queue", "q_ramp"):
            assert np.array_equal(getattr(traj, f), getattr(alone, f)), f
        assert traj.tts_veh_h(p) == alone.tts_veh_h(p)
    assert scenario.params.n_ramps == (1 if name == "synthetic-merge" else 0)


def test_runs_of_other_corridors_are_refused() -> None:
    a = builtin_scenario("synthetic-bottleneck", None, 10).params
    with pytest.raises(ValueError, match="share the corridor"):
        stacked_params([a, a.replace(rho_max=a.rho_max + 1)])


def test_the_stability_check_at_once_reports_what_one_by_one_does(tmp_path: Path) -> None:
    fields, params = truncated_i24(tmp_path, steps=120)
    cases = [(load_observed(fields), load_params(params), True),
             (load_observed(I24), load_params(I24_PARAMS), False)]  # the whole day, without the floor
    for obs, cp, speed_floor in cases:
        one_by_one = stability(obs, cp, speed_floor=speed_floor, at_once=False)
        at_once = stability(obs, cp, speed_floor=speed_floor, at_once=True)
        one_by_one.pop("wall_s"), at_once.pop("wall_s")
        assert at_once == one_by_one
        assert at_once["tried"] > 100
    assert at_once["diverged"] > 50 and at_once["worst"]["step"] >= 0  # diverging runs beside finite ones


@pytest.mark.parametrize("fidelity", ["screen", "full"])
def test_an_mpc_judging_its_starts_at_once_gives_the_result_of_judging_them_one_by_one(
        fidelity: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The window's start plans judged at once (mpc.RUNS_AT_ONCE, the product) or one by one (the baseline):
    the same windows, plan and CC to the last bit, on the merge (speed limits and a metered ramp)."""
    import ccong.optimize.mpc as mpc
    from ccong.analysis.engine import run_analysis
    from ccong.analysis.options import AnalysisOptions

    scenario = builtin_scenario("synthetic-merge", None, 90)
    options = AnalysisOptions(np=12, nc=6, fidelity=fidelity, interventions=["vsl", "rm"])
    batched: list[int] = []

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        batched.append(len(args[0]))
        return simulate_runs(*args, **kwargs)

    monkeypatch.setattr(mpc, "simulate_runs", counted)
    results = []
    for at_once in (True, False):
        monkeypatch.setattr(mpc, "RUNS_AT_ONCE", at_once)
        results.append(run_analysis(scenario, options))
        if at_once:
            assert batched and max(batched) >= 3, batched  # the windows' starts were judged together
            judged_at_once = len(batched)
    assert len(batched) == judged_at_once  # one by one: no batch
    together, alone = results
    assert together.summary["controllable_congestion"] == alone.summary["controllable_congestion"] > 0
    assert [w["window_tts_veh_h"] for w in together.windows] == [w["window_tts_veh_h"] for w in alone.windows]
    for name in together.fields:
        assert np.array_equal(together.fields[name], alone.fields[name]), name

