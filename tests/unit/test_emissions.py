"""VT-micro rates and the VT-macro coupling (ccong.measures.emissions).

Reference values: the source gives only coefficient matrices (no table of rates), so the rates are
recomputed here by a separate, literal double loop over coefficients typed in again from the source
(a public MATLAB VT-Micro implementation; see the module doc), and checked against physical facts: the
CO2 per litre of gasoline and the fuel economy of a light-duty car at highway speed.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from ccong.measures import emissions as em
from ccong.model.metanet import Params
from ccong.model.ops import EXACT, SMOOTH, casadi_ops

# ln MOE = sum_ij C[i][j] v^i a^j, rows i = speed power, columns j = acceleration power (source layout)
SOURCE = {
    "fuel": (
        [[-7.73452, 0.22946, -0.00561, 0.00009773], [0.02799, 0.0068, -0.00077221, 0.00000838],
         [-0.0002228, -0.00004402, 7.90e-07, 8.17e-07], [1.09e-06, 4.80e-08, 3.27e-08, -7.79e-09]],
        [[-7.73452, -0.01799, -0.00427, 0.00018829], [0.02804, 0.00772, 0.00083744, -0.00003387],
         [-0.00021988, -0.00005219, -7.44e-06, 2.77e-07], [1.08e-06, 2.47e-07, 4.87e-08, 3.79e-10]],
    ),
    "co2": (
        [[6.914935279, 0.2173, 0.00023538, -0.00036388], [0.02754, 0.00968, -0.00175, 8.35e-05],
         [-0.00020699, -0.00010138, 0.00001966, -1.02e-06], [9.80e-07, 3.66e-07, -1.08e-07, 8.50e-09]],
        [[6.914935279, -0.03203, -0.00917, -0.0002886], [0.02843, 0.00853, 0.00115, -3.06e-06],
         [-0.00022659, -0.00006594, -0.00001289, -2.68e-07], [1.11e-06, 3.20e-07, 7.56e-08, 2.95e-09]],
    ),
    "nox": (
        [[-1.080284721, 0.23686, 0.00147, -0.00007822], [0.01791, 0.04053, -0.00375, 0.00010522],
         [0.00024118, -0.00040783, -0.00001284, 1.52e-06], [-1.06e-06, 9.42e-07, 1.86e-07, 4.42e-09]],
        [[-1.080284721, 0.20845, 0.02193, 0.00088155], [0.02111, 0.01067, 0.00655, 0.00062653],
         [0.00016295, -0.0000323, -0.00009429, -1.01e-05], [-5.83e-07, 1.83e-07, 4.47e-07, 4.57e-08]],
    ),
    "hc": (
        [[-0.909074721, 0.11863, 0.00379, 2.22e-04], [0.04189, -0.00883, 2.43e-03, -0.00017612],
         [-0.00065862, 0.00023592, 0.00000979, 0.00000103], [4.00e-06, -5.96e-07, -2.02e-07, -2.44e-08]],
        [[-0.909074721, -0.14428, -0.01287, -1.00e-03], [0.03132, 0.02164, 3.14e-03, 0.00017181],
         [-0.00032229, -0.00038224, -0.00004446, -0.00000117], [1.77e-06, 1.82e-06, 1.79e-07, 3.32e-10]],
    ),
    "co": (
        [[0.536115279, 0.34035, -0.01806, 0.00144], [0.09477, -0.03006, 0.00742, -0.00046903],
         [-0.00141, 0.00087632, -0.0001435, 1.02e-05], [7.67e-06, -4.71e-06, 8.09e-07, -9.09e-08]],
        [[0.536115279, -0.02867, 0.03164, 0.00504], [0.08851, 0.0193, -0.00040576, -0.00036151],
         [-0.00113, -0.00027067, 0.00003309, 8.85e-06], [5.50e-06, 1.05e-06, -2.36e-07, -4.90e-08]],
    ),
}
POINTS = [(0.0, 0.0), (20.0, 2.0), (50.0, -3.0), (80.0, 1.0), (100.0, 0.0), (110.0, -1.5), (120.0, 3.7)]


def by_hand(key: str, v: float, a: float) -> float:
    coeffs = SOURCE[key][0] if a >= 0 else SOURCE[key][1]
    ln = 0.0
    for i in range(4):
        for j in range(4):
            ln += coeffs[i][j] * v**i * a**j
    return math.exp(ln)


@pytest.mark.parametrize("key", em.SPECIES)
def test_vt_micro_reproduces_the_source_coefficients_by_hand(key: str) -> None:
    for v, a in POINTS:
        assert float(em.rate(EXACT, key, v, a)) == pytest.approx(by_hand(key, v, a), rel=1e-12)


def test_vt_micro_hand_values_to_rounding() -> None:
    # computed once by hand from the coefficients (ln sums), to the digits shown
    assert by_hand("fuel", 100.0, 0.0) == pytest.approx(2.302e-3, rel=5e-4)  # L/s
    assert by_hand("co2", 100.0, 0.0) == pytest.approx(5.319e3, rel=5e-4)  # mg/s
    assert by_hand("co2", 0.0, 0.0) == pytest.approx(1.0071e3, rel=5e-4)  # idle, mg/s
    assert by_hand("nox", 100.0, 0.0) == pytest.approx(7.87, rel=5e-3)  # mg/s


def test_vt_micro_is_physically_plausible() -> None:
    # a light-duty car on the highway: 5-10 L/100 km (US EPA highway ratings of 24-47 mpg)
    litres_per_100km = 100.0 * float(em.rate(EXACT, "fuel", 100.0, 0.0)) * 3600.0 / 100.0
    assert 5.0 < litres_per_100km < 10.0
    # CO2 and fuel are fitted separately; burning gasoline gives 8,887 g CO2 per US gallon (US EPA),
    # 2.35 kg/L: the two matrices must agree on that at steady speed
    for v in (20.0, 50.0, 80.0, 100.0, 120.0):
        kg_per_litre = float(em.rate(EXACT, "co2", v, 0.0)) * 1e-6 / float(em.rate(EXACT, "fuel", v, 0.0))
        assert 2.2 < kg_per_litre < 2.4
    # accelerating costs more than cruising, which costs more than coasting down
    for key in em.SPECIES:
        assert em.rate(EXACT, key, 60.0, 2.0) > em.rate(EXACT, key, 60.0, 0.0) > em.rate(EXACT, key, 60.0, -2.0)


def test_rates_are_saturated_to_the_fitted_range() -> None:
    for key in em.SPECIES:
        assert float(em.rate(EXACT, key, 80.0, 12.0)) == float(em.rate(EXACT, key, 80.0, em.A_MAX_KMH_S))
        assert float(em.rate(EXACT, key, 80.0, -12.0)) == float(em.rate(EXACT, key, 80.0, em.A_MIN_KMH_S))
        assert float(em.rate(EXACT, key, 170.0, 0.0)) == float(em.rate(EXACT, key, em.V_MAX_KMH, 0.0))
        assert float(em.rate(EXACT, key, -3.0, 0.0)) == float(em.rate(EXACT, key, 0.0, 0.0))


def test_smooth_and_exact_agree_away_from_zero_acceleration_and_within_half_the_jump_near_it() -> None:
    v = np.linspace(0.0, 120.0, 121)
    vv, aa = np.meshgrid(v, np.linspace(-8.0, 6.0, 561))
    for key in em.SPECIES:
        sp = em.VT_MICRO[key]
        rel = np.abs(em.rate(SMOOTH, key, vv, aa) / em.rate(EXACT, key, vv, aa) - 1.0)
        assert rel[np.abs(aa) >= 1.0].max() < 5e-3  # the module doc states the measured values
        inside = ((np.abs(aa) >= 1.0) & (aa > em.A_MIN_KMH_S + 0.5) & (aa < em.A_MAX_KMH_S - 0.5)
                  & (vv > 0.5) & (vv < em.V_MAX_KMH - 0.5))  # away from the saturation's smoothed ends
        assert rel[inside].max() < 1e-4  # the blend alone: exp(-1 / width) of the polynomial gap
        jump = np.abs(em._polynomial(sp.positive, v, 0.0) - em._polynomial(sp.negative, v, 0.0)).max()
        assert rel[np.abs(aa) < 1.0].max() <= math.expm1(jump / 2.0) + 1e-3


def trajectory(seed: int, steps: int = 3, n: int = 4) -> tuple[Params, np.ndarray, np.ndarray, np.ndarray]:
    """Random states of a 4-segment corridor (only length, lanes and the step enter the emissions)."""
    rng = np.random.default_rng(seed)
    p = Params(length_km=np.full(n, 0.5), lanes=np.array([3.0, 3.0, 2.0, 2.0]), v_free_kmh=120.0,
               rho_cr=35.0, alpha=1.4, tau_h=18.0 / 3600.0, nu_km2_h=30.0, kappa=40.0,
               capacity_veh_h_lane=2200.0, rho_max=180.0, step_h=10.0 / 3600.0, control_first=0,
               control_last=-1)
    rho = rng.uniform(5.0, 60.0, (steps + 1, n))
    v = rng.uniform(20.0, 115.0, (steps + 1, n))
    q = rho[:-1] * v[:-1] * p.lanes
    return p, rho, v, q


def test_numeric_and_casadi_symbolic_evaluations_agree() -> None:
    import casadi as ca

    p, rho, v, q = trajectory(1)
    sym_rho = ca.SX.sym("rho", *rho.shape)
    sym_v = ca.SX.sym("v", *v.shape)
    as_obj = lambda m: np.array([[m[i, j] for j in range(m.shape[1])] for i in range(m.shape[0])], dtype=object)  # noqa: E731
    r_obj, v_obj = as_obj(sym_rho), as_obj(sym_v)
    q_obj = r_obj[:-1] * v_obj[:-1] * p.lanes
    ops = casadi_ops()
    for key in em.SPECIES:
        expr = em.trajectory_emission(ops, p, r_obj, v_obj, q_obj, key)
        f = ca.Function("j", [sym_rho, sym_v], [expr])
        symbolic = float(f(rho, v))
        assert symbolic == pytest.approx(em.trajectory_emission(SMOOTH, p, rho, v, q, key), rel=1e-10)
        assert symbolic == pytest.approx(em.trajectory_emission(EXACT, p, rho, v, q, key), rel=0.05)


def test_no_vehicles_no_emissions() -> None:
    p, rho, v, q = trajectory(2)
    zero = em.emissions_of(p, np.zeros_like(rho), v, np.zeros_like(q), p.step_h)
    assert zero == {key: 0.0 for key in em.SPECIES}
    some = em.emissions_of(p, rho, v, q, p.step_h)
    assert all(value > 0 for value in some.values())


def test_emissions_of_names_the_shapes_it_wants() -> None:
    p, rho, v, q = trajectory(3)
    with pytest.raises(ValueError, match=r"q \(K, n\)"):
        em.emissions_of(p, rho, v, q[:-1], p.step_h)


def test_queues_idle_at_the_idle_rate() -> None:
    p, rho, v, q = trajectory(4)
    queued = np.array([0.0, 10.0, 20.0, 5.0])
    road = em.emissions_of(p, rho, v, q, p.step_h)
    both = em.emissions_of(p, rho, v, q, p.step_h, queued_veh=queued)
    idle_s = (0.0 + 10.0 + 20.0) * 10.0  # vehicle-seconds queued over steps 0..2 (the last row is after)
    assert both["co2"] - road["co2"] == pytest.approx(idle_s * by_hand("co2", 0.0, 0.0) * 1e-6)
    assert both["fuel"] - road["fuel"] == pytest.approx(idle_s * by_hand("fuel", 0.0, 0.0))


def test_the_floors_use_the_vehicles_of_the_free_flow_tts() -> None:
    from ccong.builtin import synthetic_bottleneck
    from ccong.measures.delay import freeflow_tts_veh_h

    scenario = synthetic_bottleneck(5500, steps=60)
    p, exo = scenario.params, scenario.exogenous
    through = em.through_flow_veh_h(p, exo)
    assert p.step_h * np.sum(through @ (p.length_km / p.v_free_kmh)) == pytest.approx(freeflow_tts_veh_h(p, exo))
    eco, free = em.eco_speed_emissions(p, exo), em.freeflow_emissions(p, exo)
    assert all(eco[key] <= free[key] for key in em.SPECIES)
    assert em.eco_speed(em.VT_MICRO["co2"], 120.0) == pytest.approx(76.5, abs=1.0)


def test_the_floor_is_below_the_uncontrolled_bottleneck_at_peak_5500() -> None:
    from ccong.analysis.engine import simulate_plan
    from ccong.builtin import synthetic_bottleneck

    scenario = synthetic_bottleneck(5500)
    p, exo = scenario.params, scenario.exogenous
    traj = simulate_plan(scenario, None)
    uncontrolled = em.emissions_of(p, traj.rho, traj.v, traj.q, p.step_h)
    floor = {key: m.floor(p, exo) for key, m in em.EMISSION_MEASURES.items()}
    for key in em.SPECIES:
        assert 0.0 < floor[key] < uncontrolled[key], key
    # "every vehicle at v_free" is no floor for emissions: 120 km/h costs more per km than the jam
    assert em.freeflow_emissions(p, exo)["co2"] > uncontrolled["co2"]
    # the measure as registered counts the road plus the queues plus the rest of the trips of the
    # vehicles left on the corridor at the end (each at the eco speed per km)
    fields = SimpleNamespace(rho=traj.rho, v=traj.v, q=traj.q, w=traj.w, ramp_queue=traj.ramp_queue)
    with_queues = em.emissions_of(p, traj.rho, traj.v, traj.q, p.step_h, queued_veh=traj.queued_veh())
    rest = em.remaining_trip_emission(EXACT, p, fields, "co2")
    assert rest > 0.0
    assert em.EMISSION_MEASURES["co2"].value(EXACT, p, fields) == pytest.approx(with_queues["co2"] + rest)


def test_holding_vehicles_back_does_not_lower_the_measure_for_free() -> None:
    """A plan that holds every ramp vehicle in its queue drives fewer vehicle-km inside the horizon; the
    rest of their trips is charged, so the measure does not reward it as the road-only sum does."""
    import numpy as np

    from ccong.analysis.engine import simulate_plan
    from ccong.builtin import synthetic_merge
    from ccong.model.metanet import RAMP_RATE

    s = synthetic_merge(steps=120)
    free = simulate_plan(s, None)
    held = simulate_plan(s, {RAMP_RATE: np.zeros((120, 1))})
    co2 = em.EMISSION_MEASURES["co2"]
    road_only = {k: em.emissions_of(s.params, t.rho, t.v, t.q, s.step_h, queued_veh=t.queued_veh())["co2"]
                 for k, t in (("free", free), ("held", held))}
    charged = {k: co2.value(EXACT, s.params, t) for k, t in (("free", free), ("held", held))}
    rest = {k: charged[k] - road_only[k] for k in charged}
    # the held vehicles' trips are still ahead of them at the end, and they are charged for it
    assert held.vehicles_present(s.params)[-1] > free.vehicles_present(s.params)[-1] + 50
    assert rest["held"] > rest["free"] > 0.0
    # one vehicle waiting at the ramp at the end owes its trip from the ramp's segment to the corridor's end
    sp = em.VT_MICRO["co2"]
    v_eco = em.eco_speed(sp, 120.0)
    eco_per_km = float(np.exp(em.log_rate(EXACT, sp, v_eco, 0.0)) / v_eco * 3600 * sp.per_total)
    one = SimpleNamespace(rho=np.zeros((2, 25)), v=np.zeros((2, 25)), q=np.zeros((1, 25)), w=np.zeros(2),
                          ramp_queue=np.array([[0.0], [1.0]]))
    ahead_km = float(s.params.length_km[18:].sum())
    assert em.remaining_trip_emission(EXACT, s.params, one, "co2") == pytest.approx(eco_per_km * ahead_km)


def test_the_measures_are_sized_for_the_objective_scaling_and_name_their_floors() -> None:
    measures = em.emission_measures()
    assert [m.key for m in measures.values()] == list(em.SPECIES)
    assert measures["co2"].per_veh_h == pytest.approx(3600.0 * by_hand("co2", 80.0, 0.0) * 1e-6)
    assert measures["fuel"].unit == "L" and measures["nox"].unit == "kg"
    with pytest.raises(ValueError, match="eco_speed, freeflow"):
        em.emission_measures("zero")
    with pytest.raises(ValueError, match="use one of co2, nox, hc, co, fuel"):
        em.rate(EXACT, "pm10", 50.0, 0.0)


@pytest.mark.parametrize("ops", [EXACT, SMOOTH], ids=["exact", "smooth"])
def test_a_whole_trajectory_at_once_is_the_sum_of_its_steps(ops: object) -> None:
    """The numeric trajectory emission evaluates every step together; it is the sum of ``step_emission``
    and ``idle_emission`` over the steps, the symbolic engines' loop, to rounding."""
    p, rho, v, q = trajectory(1)
    queued = np.linspace(0.0, 30.0, len(rho))
    for key in em.SPECIES:
        by_step = sum(em.step_emission(ops, p, rho[k], v[k], v[k + 1], q[k], key)  # type: ignore[arg-type]
                      + em.idle_emission(key, queued[k], p.step_h) for k in range(len(q)))
        whole = em.trajectory_emission(ops, p, rho, v, q, key, queued_veh=queued)  # type: ignore[arg-type]
        assert whole == pytest.approx(by_step, rel=1e-12) and by_step > 0
