"""Emissions and fuel of a METANET trajectory: VT-macro (VT-micro rates coupled to METANET).

**VT-micro** (Ahn, Rakha, Trani, Van Aerde 2002, "Estimating vehicle fuel consumption and emissions based
on instantaneous speed and acceleration levels", J. Transp. Eng. 128(2); the same model form is VT-Micro
in Rakha, Ahn, Trani 2004, Transp. Res. D 9) gives one vehicle's rate

    ln MOE(v, a) = sum_{i=0..3} sum_{j=0..3} L_ij v^i a^j   (a >= 0),   M_ij in place of L_ij (a < 0),

v in km/h, a in km/h/s, MOE in mg/s (CO2, NOx, HC, CO) or L/s (fuel).

**VT-macro** (Zegeye, De Schutter, Hellendoorn, Breunesse, Hegyi 2013, "Integrated macroscopic traffic
flow, emission, and fuel consumption model for control purposes", Transp. Res. C 31, 158-171) feeds it
from METANET: in segment i during step k, the vehicles that stay, rho_i lambda_i L_i - q_i T, have the
temporal acceleration (v_i(k+1) - v_i(k)) / T, and the q_i T that move on to segment i+1 have the
spatial-temporal acceleration (v_{i+1}(k+1) - v_i(k)) / T; both groups at speed v_i(k). The step's
emission is the sum over groups of n E(v, a) T. Vehicles leaving the last segment take that segment's
temporal acceleration (there is no downstream speed). Vehicles waiting in the origin and ramp queues
idle: they emit E(0, 0) each (``queued_veh``; Zegeye et al. count the road only, the measures below
count the queues too because TTS does, so that metering does not hide emissions in a queue for free).

Coefficients (``VT_MICRO``): the composite light-duty vehicle, both regimes, for CO2, NOx, HC, CO and
fuel, as written out in full in a public MATLAB implementation of VT-Micro found through the stored
code index (file id 26528426530; the index does not name its repository). Zegeye et al. (2013) evaluate
VT-micro's composite-vehicle matrices, but their coefficient table could not be reached here, so these
values were not compared with it. Cross-checks, each recorded in ``Species.provenance``:

- fuel: the L and M matrices (constant -7.73452) are the widely reproduced Ahn et al. (2002)
  composite-vehicle fuel model; at constant speed they give 7.8 L/100 km at 100 km/h.
- CO2: the repository hamzah-07/UXsim-Emissions-Extension (data/emission_factors/
  vt_micro_co2_coefficients.csv, which cites Rakha et al. 2004 and its reproduction in Mao, Li, Zhang
  2021, Sustainability 13(9) 5170) has the same 32 entries except three signs (L_10, L_11, M_02) and a
  rounded constant (6.916 for 6.9149). With its signs cruise CO2 at 100 km/h is 22 mg/s (0.8 g/km), which
  is impossible; with the MATLAB signs it is 5.3 g/s (192 g/km). The MATLAB signs are used.
  CO2 and fuel are fitted independently, yet their ratio stays at 2.29-2.33 kg CO2 per litre over
  0-120 km/h at constant speed: the carbon content of gasoline (US EPA: 8,887 g CO2 per gallon,
  2.35 kg/L). This corroborates both matrices.
- CO, NOx: that one source only (no second transcription was found). HC: a second public matrix
  (stipb/DAT295-Swarm-algorithms-for-autonomous-vehicles, fuelTest.m: named fuel there, but mg/s-sized,
  constant -0.87605) is a different fit (its vehicle set is not stated) whose rates lie within 20 % of
  these at 20-120 km/h and |a| <= 2 km/h/s: it corroborates the magnitude only. The constants of CO2, NOx, HC
  and CO in that source end in ...4721 or ...5279: each looks like a rounded value shifted by -0.000285 in
  ln (a 0.03 % change of the rate); they are kept as found.

CO2 is not one of Ahn et al.'s (2002) original species (fuel, HC, CO, NOx); the CO2 matrices belong to
the VT-Micro model family (Rakha et al. 2004 give the form and the LDV categories; Mao et al. 2021
reproduce the passenger-car CO2 tables).

**Range.** exp of a cubic polynomial is only meaningful where VT-micro was fitted; outside it the cubic
terms explode (at 100 km/h and a = 10 km/h/s NOx reads 1.7e5 mg/s, CO 8e-4 mg/s), which both gives
nonsense and ruins the NLP's scaling. Speeds are therefore saturated to [0, ``V_MAX_KMH``] and
accelerations to [``A_MIN_KMH_S``, ``A_MAX_KMH_S``] before the rate is evaluated (exactly in the
numeric plant, with the smoothed minimum ``ops.min`` in the NLP). The acceleration range is
[-5, 3.7] km/h/s: -5 is the deceleration clip of the MATLAB implementation, 3.7 the upper end of the
range given in the task (not checked against the paper's data envelope, which could not be reached);
within it every species stays finite and smooth for 0-120 km/h. The speed cap 120 km/h is where HC and
CO start to explode (CO at 160 km/h, a = 0: 6e4 mg/s). On the synthetic bottleneck at peak 5500 the
temporal accelerations stay within +-1.8 km/h/s; the spatial-temporal ones reach -5.8 km/h/s at the
queue tail, and 1.9 % of segment-steps are clipped.

**The kink.** The rate switches from M to L at a = 0 and the two polynomials differ there: ln E jumps
by up to 0.049 (CO2), 0.031 (fuel), 0.082 (NOx), 0.28 (HC), 0.47 (CO) over 0-120 km/h, largest at
120 km/h. The exact switch is kept for reports (``ops.smooth`` False: ``EXACT``). The NLP (``ops.smooth``
True: ``SMOOTH`` and every symbolic ops) blends the two log-polynomials with a logistic weight
s(a) = 1 / (1 + exp(-a / ``BLEND_WIDTH_KMH_S``)), which is smooth and leaves ln E within
s(-|a|) |P_L - P_M| of the exact value. Measured over v in [0, 120], a in [-8, 6] (tests check it):
for |a| >= 1 km/h/s the rates differ by at most 0.13 % (CO2, fuel), 0.22 % (NOx), 0.48 % (HC, CO), and
this is the smoothed saturation at the range ends (sqrt(eps)/2 = 0.005 km/h/s, ``ops.SMOOTH_EPS``), not
the blend (exp(-10) = 5e-5); near a = 0 by at most half the jump: 2.5 % (CO2), 1.5 % (fuel), 4.2 % (NOx),
13 % (HC), 24 % (CO) at 120 km/h.

**Floors.** "Every vehicle at v_free with zero acceleration" (``freeflow_emissions``, the definition
asked for) is not a floor: VT-micro's CO2 per km is lowest near 76 km/h (180 g/km) and reaches 227 g/km
at 120 km/h, so at peak 5500 on the synthetic bottleneck it exceeds the uncontrolled run for all five
species. ``eco_speed_emissions`` puts the same vehicle-km at each species' least-emitting steady speed
and is the default J_floor of ``emission_measures``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ccong.measures.base import Measure
from ccong.measures.delay import through_flow_veh_h
from ccong.model.metanet import Params
from ccong.model.ops import EXACT, Ops
from ccong.model.simulate import Exogenous

#: accelerations outside this range (km/h/s) are saturated to it (see the module doc, "Range")
A_MIN_KMH_S = -5.0
A_MAX_KMH_S = 3.7
#: speeds above this (km/h) are saturated to it: the cubic speed terms grow fast beyond the fitted speeds
V_MAX_KMH = 120.0
#: width of the logistic blend between the a < 0 and a >= 0 polynomials in the smoothed model, km/h/s
BLEND_WIDTH_KMH_S = 0.1
SECONDS_PER_HOUR = 3600.0
#: the steady speed whose hourly emission sizes each measure for the NLP's objective scaling, km/h
SCALING_SPEED_KMH = 80.0


@dataclass(frozen=True)
class Species:
    """One VT-micro measure of effectiveness: its coefficient matrices and units.

    ``positive[i, j]`` (a >= 0) and ``negative[i, j]`` (a < 0) multiply v^i a^j; the rate is in
    ``rate_unit`` and ``per_total`` converts rate x seconds into ``unit`` (mg -> kg, or L -> L)."""

    key: str
    label: str
    unit: str
    rate_unit: str
    per_total: float
    positive: np.ndarray
    negative: np.ndarray
    provenance: str


_SOURCE = "public MATLAB VT-Micro implementation (stored code index file id 26528426530)"

VT_MICRO: dict[str, Species] = {
    "co2": Species(
        "co2", "CO2", "kg", "mg/s", 1e-6,
        positive=np.array([
            [6.914935279, 0.2173, 0.00023538, -0.00036388],
            [0.02754, 0.00968, -0.00175, 8.35e-05],
            [-0.00020699, -0.00010138, 0.00001966, -1.02e-06],
            [9.80e-07, 3.66e-07, -1.08e-07, 8.50e-09],
        ]),
        negative=np.array([
            [6.914935279, -0.03203, -0.00917, -0.0002886],
            [0.02843, 0.00853, 0.00115, -3.06e-06],
            [-0.00022659, -0.00006594, -0.00001289, -2.68e-07],
            [1.11e-06, 3.20e-07, 7.56e-08, 2.95e-09],
        ]),
        provenance=f"{_SOURCE}; 29 of 32 entries as in hamzah-07/UXsim-Emissions-Extension "
                   "(Rakha et al. 2004 / Mao et al. 2021 transcription), its 3 sign differences rejected "
                   "on physical grounds; CO2/fuel = 2.3 kg/L as for gasoline",
    ),
    "nox": Species(
        "nox", "NOx", "kg", "mg/s", 1e-6,
        positive=np.array([
            [-1.080284721, 0.23686, 0.00147, -0.00007822],
            [0.01791, 0.04053, -0.00375, 0.00010522],
            [0.00024118, -0.00040783, -0.00001284, 1.52e-06],
            [-1.06e-06, 9.42e-07, 1.86e-07, 4.42e-09],
        ]),
        negative=np.array([
            [-1.080284721, 0.20845, 0.02193, 0.00088155],
            [0.02111, 0.01067, 0.00655, 0.00062653],
            [0.00016295, -0.0000323, -0.00009429, -1.01e-05],
            [-5.83e-07, 1.83e-07, 4.47e-07, 4.57e-08],
        ]),
        provenance=f"{_SOURCE} only (no second transcription found)",
    ),
    "hc": Species(
        "hc", "HC", "kg", "mg/s", 1e-6,
        positive=np.array([
            [-0.909074721, 0.11863, 0.00379, 2.22e-04],
            [0.04189, -0.00883, 2.43e-03, -0.00017612],
            [-0.00065862, 0.00023592, 0.00000979, 0.00000103],
            [4.00e-06, -5.96e-07, -2.02e-07, -2.44e-08],
        ]),
        negative=np.array([
            [-0.909074721, -0.14428, -0.01287, -1.00e-03],
            [0.03132, 0.02164, 3.14e-03, 0.00017181],
            [-0.00032229, -0.00038224, -0.00004446, -0.00000117],
            [1.77e-06, 1.82e-06, 1.79e-07, 3.32e-10],
        ]),
        provenance=f"{_SOURCE}; magnitude within 20 % of a different public HC fit (stipb/DAT295-Swarm-"
                   "algorithms-for-autonomous-vehicles, fuelTest.m)",
    ),
    "co": Species(
        "co", "CO", "kg", "mg/s", 1e-6,
        positive=np.array([
            [0.536115279, 0.34035, -0.01806, 0.00144],
            [0.09477, -0.03006, 0.00742, -0.00046903],
            [-0.00141, 0.00087632, -0.0001435, 1.02e-05],
            [7.67e-06, -4.71e-06, 8.09e-07, -9.09e-08],
        ]),
        negative=np.array([
            [0.536115279, -0.02867, 0.03164, 0.00504],
            [0.08851, 0.0193, -0.00040576, -0.00036151],
            [-0.00113, -0.00027067, 0.00003309, 8.85e-06],
            [5.50e-06, 1.05e-06, -2.36e-07, -4.90e-08],
        ]),
        provenance=f"{_SOURCE} only (no second transcription found)",
    ),
    "fuel": Species(
        "fuel", "Fuel", "L", "L/s", 1.0,
        positive=np.array([
            [-7.73452, 0.22946, -0.00561, 0.00009773],
            [0.02799, 0.0068, -0.00077221, 0.00000838],
            [-0.0002228, -0.00004402, 7.90e-07, 8.17e-07],
            [1.09e-06, 4.80e-08, 3.27e-08, -7.79e-09],
        ]),
        negative=np.array([
            [-7.73452, -0.01799, -0.00427, 0.00018829],
            [0.02804, 0.00772, 0.00083744, -0.00003387],
            [-0.00021988, -0.00005219, -7.44e-06, 2.77e-07],
            [1.08e-06, 2.47e-07, 4.87e-08, 3.79e-10],
        ]),
        provenance=f"{_SOURCE}; the Ahn et al. (2002) composite-vehicle fuel model (constant -7.73452)",
    ),
}

#: the measures of this module, in report order
SPECIES: tuple[str, ...] = ("co2", "nox", "hc", "co", "fuel")


def species_of(key: str) -> Species:
    if key not in VT_MICRO:
        raise ValueError(f"emission species {key!r} is unknown; use one of {', '.join(SPECIES)}")
    return VT_MICRO[key]


def _polynomial(c: np.ndarray, v: Any, a: Any) -> Any:
    """sum_ij c[i, j] v^i a^j, Horner in both variables (works on floats, arrays and object arrays)."""
    total: Any = 0.0
    for i in (3, 2, 1, 0):
        row = ((c[i, 3] * a + c[i, 2]) * a + c[i, 1]) * a + c[i, 0]
        total = total * v + row
    return total


def saturate(ops: Ops, x: Any, lo: float, hi: float) -> Any:
    """min(max(x, lo), hi) with the engine's minimum (exact numerically, smoothed symbolically)."""
    return ops.min(-ops.min(-x, -lo), hi)


def log_rate(ops: Ops, sp: Species, v_kmh: Any, a_kmh_s: Any) -> Any:
    """ln E(v, a) on the fitted range: the exact switch on the sign of a when ``ops.smooth`` is False,
    the logistic blend of the two polynomials when it is True."""
    v = saturate(ops, v_kmh, 0.0, V_MAX_KMH)
    a = saturate(ops, a_kmh_s, A_MIN_KMH_S, A_MAX_KMH_S)
    up = _polynomial(sp.positive, v, a)
    down = _polynomial(sp.negative, v, a)
    if not ops.smooth:
        return np.where(np.asarray(a) >= 0, up, down)
    weight = 1.0 / (1.0 + ops.exp(-a / BLEND_WIDTH_KMH_S))
    return down + weight * (up - down)


def rate(ops: Ops, species: str, v_kmh: Any, a_kmh_s: Any) -> Any:
    """One vehicle's VT-micro rate in the species' ``rate_unit`` (mg/s or L/s)."""
    return ops.exp(log_rate(ops, species_of(species), v_kmh, a_kmh_s))


def step_emission(
    ops: Ops,
    p: Params,
    rho: Any,
    v: Any,
    v_next: Any,
    q: Any,
    species: str,
    step_h: float | None = None,
) -> Any:
    """One step's road emission of every segment together (VT-macro), in the species' ``unit``.

    ``rho``, ``v`` are the states at step k, ``v_next`` the speeds at k+1 and ``q`` the flows of step k
    (q_i = rho_i v_i lambda_i, veh/h, what leaves segment i for i+1). Zero vehicles give zero."""
    sp = species_of(species)
    dt_h = p.step_h if step_h is None else step_h
    dt_s = dt_h * SECONDS_PER_HOUR
    moving = q * dt_h
    staying = rho * p.lanes * p.length_km - moving  # >= 0 while v T <= L (the METANET CFL condition)
    a_stay = (v_next - v) / dt_s
    v_down = ops.concat(v_next[1:], v_next[-1:])  # leaving the last segment: its own next speed
    a_move = (v_down - v) / dt_s
    e_stay = ops.exp(log_rate(ops, sp, v, a_stay))
    e_move = ops.exp(log_rate(ops, sp, v, a_move))
    return sp.per_total * dt_s * np.sum(staying * e_stay + moving * e_move)


def idle_emission(species: str, queued_veh: Any, step_h: float) -> Any:
    """Emission of vehicles waiting in a queue for one step: each idles at E(0, 0)."""
    sp = species_of(species)
    idle_rate = float(np.exp(sp.positive[0, 0]))
    return sp.per_total * step_h * SECONDS_PER_HOUR * idle_rate * queued_veh


def trajectory_emission(
    ops: Ops,
    p: Params,
    rho: Any,
    v: Any,
    q: Any,
    species: str,
    step_h: float | None = None,
    queued_veh: Any = None,
) -> Any:
    """J = sum over steps k = 0..K-1 of the road emission (plus the queues' idling when ``queued_veh``,
    (K+1,) vehicles waiting at each step, is given). ``rho``, ``v`` have K+1 rows, ``q`` K rows: numeric
    arrays give a float, object arrays of symbolic expressions give the NLP objective."""
    dt_h = p.step_h if step_h is None else step_h
    if not getattr(ops, "symbolic", False):
        return _numeric_trajectory_emission(ops, p, rho, v, q, species, dt_h, queued_veh)
    total: Any = 0.0
    for k in range(len(q)):
        total = total + step_emission(ops, p, rho[k], v[k], v[k + 1], q[k], species, dt_h)
        if queued_veh is not None:
            total = total + idle_emission(species, queued_veh[k], dt_h)
    return total


def _numeric_trajectory_emission(ops: Ops, p: Params, rho: Any, v: Any, q: Any, species: str, dt_h: float,
                                 queued_veh: Any) -> float:
    """``trajectory_emission`` of float arrays, every step at once: the same terms as ``step_emission`` (the
    steps as rows), summed in one pass instead of a Python loop over the steps (it took a quarter of a
    screened analysis's CPU time: every measure of every candidate is evaluated on the exact model)."""
    sp = species_of(species)
    rho, v, q = np.asarray(rho, dtype=float), np.asarray(v, dtype=float), np.asarray(q, dtype=float)
    k = len(q)
    dt_s = dt_h * SECONDS_PER_HOUR
    now, nxt = v[:k], v[1:k + 1]
    moving = q * dt_h
    staying = rho[:k] * p.lanes * p.length_km - moving
    v_down = np.concatenate([nxt[:, 1:], nxt[:, -1:]], axis=1)  # leaving the last segment: its own next speed
    e_stay = ops.exp(log_rate(ops, sp, now, (nxt - now) / dt_s))
    e_move = ops.exp(log_rate(ops, sp, now, (v_down - now) / dt_s))
    total = float(sp.per_total * dt_s * np.sum(staying * e_stay + moving * e_move))
    if queued_veh is not None:
        total += float(np.sum(idle_emission(species, np.asarray(queued_veh, dtype=float)[:k], dt_h)))
    return total


def emissions_of(
    params: Params,
    rho: np.ndarray,
    v: np.ndarray,
    q: np.ndarray,
    step_h: float,
    queued_veh: np.ndarray | None = None,
) -> dict[str, float]:
    """Every species of a whole trajectory on the exact model: CO2, NOx, HC, CO in kg, fuel in L.

    ``rho``, ``v``: (K+1, n) states; ``q``: (K, n) flows (``model.simulate.Trajectory``). The road only,
    as VT-macro; ``queued_veh`` ((K+1,) vehicles in the origin and ramp queues) adds their idling."""
    rho, v, q = np.asarray(rho, float), np.asarray(v, float), np.asarray(q, float)
    if rho.shape != v.shape or rho.shape[0] != q.shape[0] + 1 or rho.shape[1:] != q.shape[1:]:
        raise ValueError(f"rho and v must be (K+1, n) and q (K, n); got rho {rho.shape}, v {v.shape}, "
                         f"q {q.shape}")
    return {key: float(trajectory_emission(EXACT, params, rho, v, q, key, step_h, queued_veh))
            for key in SPECIES}


def freeflow_emissions(p: Params, exo: Exogenous) -> dict[str, float]:
    """Every species with each vehicle that enters crossing the segments it drives at v_free with zero
    acceleration (the vehicles and segments of the free-flow TTS).

    Not a floor for emissions: VT-micro's CO2 per km is lowest near 76 km/h and rises to 227 g/km at
    120 km/h, so on the synthetic bottleneck at peak 5500 this is above the uncontrolled run for all five
    species (see ``eco_speed_emissions``)."""
    return _constant_speed_emissions(p, exo, lambda sp, v_free: v_free)


def eco_speed(sp: Species, v_max_kmh: float, resolution_kmh: float = 0.25) -> float:
    """The constant speed in (0, v_max] at which one vehicle emits the least of ``sp`` per km, km/h."""
    if VT_MICRO.get(sp.key) is sp:
        return _eco_speed_of(sp.key, float(v_max_kmh), float(resolution_kmh))
    return _eco_speed_search(sp, v_max_kmh, resolution_kmh)


@functools.lru_cache(maxsize=1024)
def _eco_speed_of(key: str, v_max_kmh: float, resolution_kmh: float) -> float:
    """``eco_speed`` of a VT-micro species, cached: every analysis asks for it per segment and species
    (the emission floors of the uncontrolled, controlled and candidate runs), a search over a speed grid."""
    return _eco_speed_search(VT_MICRO[key], v_max_kmh, resolution_kmh)


def _eco_speed_search(sp: Species, v_max_kmh: float, resolution_kmh: float) -> float:
    v = np.arange(resolution_kmh, min(v_max_kmh, V_MAX_KMH) + resolution_kmh / 2, resolution_kmh)
    per_km = np.exp(log_rate(EXACT, sp, v, np.zeros_like(v))) / v
    return float(v[int(np.argmin(per_km))])


def eco_speed_emissions(p: Params, exo: Exogenous) -> dict[str, float]:
    """J_floor of every species: the same vehicles over the same segments as ``freeflow_emissions``,
    each at the constant speed (at most v_free) that minimises that species per km (``eco_speed``:
    about 76 km/h for CO2, fuel and CO, 79 for HC, 33 for NOx). No plan makes the same vehicle-km at
    steady speed cheaper, so the controllable share 1 - (J_c - J_floor) / (J_uc - J_floor) is well posed."""
    return _constant_speed_emissions(
        p, exo, lambda sp, v_free: np.array([eco_speed(sp, float(vf)) for vf in v_free]))


def _constant_speed_emissions(
    p: Params, exo: Exogenous, speed_of: Callable[[Species, np.ndarray], np.ndarray],
) -> dict[str, float]:
    veh = p.step_h * through_flow_veh_h(p, exo).sum(axis=0)  # vehicles crossing each segment
    v_free = np.broadcast_to(np.asarray(p.v_free_kmh, float), (p.n,))
    out = {}
    for key in SPECIES:
        sp = VT_MICRO[key]
        v = np.asarray(speed_of(sp, v_free), float)
        e = np.exp(log_rate(EXACT, sp, v, np.zeros(p.n)))
        out[key] = float(sp.per_total * np.sum(veh * (p.length_km / v * SECONDS_PER_HOUR) * e))
    return out


#: the floors a measure can use: "eco_speed" (the default, a true floor) or "freeflow" (v_free)
FLOORS: dict[str, Callable[[Params, Exogenous], dict[str, float]]] = {
    "eco_speed": eco_speed_emissions, "freeflow": freeflow_emissions,
}


def remaining_trip_emission(ops: Ops, p: Params, f: Any, species: str) -> Any:
    """What the vehicles still on the corridor (or queued) at the end of the horizon will emit on the rest
    of their trip, each at the species' eco speed per km with zero acceleration (the floor's rate).

    Without it a plan lowers a horizon's emissions by holding vehicles back: fewer vehicle-km fall in the
    horizon, and the emissions move past its end (measured on the jammed synthetic-merge, 40 steps: the
    CO2-optimal MPC cut CO2 by a third and raised TTS by a quarter, below the eco-speed floor). With the
    term, holding a vehicle costs what its trip will emit. The rest of a trip runs to the corridor's end
    (off-ramps are not known here: an over-estimate where vehicles exit), half of the own segment."""
    v_free = np.broadcast_to(np.asarray(p.v_free_kmh, float), (p.n,))
    per_km = np.array([_eco_per_km(species, float(vf)) for vf in v_free])
    ahead = np.cumsum(p.length_km[::-1])[::-1]  # from each segment's upstream edge to the corridor's end
    on_road = np.sum(f.rho[-1] * p.lanes * p.length_km * per_km * (ahead - p.length_km / 2))
    total = on_road + f.w[-1] * float(per_km[0] * ahead[0])
    for j, seg in enumerate(p.ramp_segment):
        total = total + f.ramp_queue[-1][j] * float(per_km[int(seg)] * ahead[int(seg)])
    return total


@functools.lru_cache(maxsize=256)
def _eco_per_km(species: str, v_free_kmh: float) -> float:
    """One vehicle's emission per km at the species' eco speed (at most v_free), zero acceleration, in the
    species' unit. Cached: every evaluation of an emission measure (each start of each MPC window) asks for
    it, and ``eco_speed`` searches a speed grid."""
    sp = species_of(species)
    v = eco_speed(sp, v_free_kmh)
    return float(np.exp(log_rate(EXACT, sp, v, 0.0)) / v * SECONDS_PER_HOUR * sp.per_total)


def _value(key: str) -> Callable[[Ops, Params, Any], Any]:
    def value(ops: Ops, p: Params, f: Any) -> Any:
        queued = f.w + (np.sum(f.ramp_queue, axis=1) if np.size(f.ramp_queue) else 0.0)
        road = trajectory_emission(ops, p, f.rho, f.v, f.q, key, queued_veh=queued)
        return road + remaining_trip_emission(ops, p, f, key)

    value.__doc__ = (f"{VT_MICRO[key].label} of a trajectory, road plus idling queues plus the rest of the "
                     f"trips of the vehicles left at its end ({VT_MICRO[key].unit}).")
    return value


def _floor(key: str, floor: str) -> Callable[[Params, Exogenous], float]:
    of = FLOORS[floor]

    def value(p: Params, exo: Exogenous) -> float:
        return of(p, exo)[key]

    return value


def emission_measures(floor: str = "eco_speed") -> dict[str, Measure]:
    """The five measures, ready to register (``ccong.measures.register``): the value counts the road
    (VT-macro) and the queues idling; ``floor`` picks J_floor from ``FLOORS``."""
    if floor not in FLOORS:
        raise ValueError(f"emission floor {floor!r} is unknown; use one of {', '.join(FLOORS)}")
    return {
        key: Measure(key=key, label=VT_MICRO[key].label, unit=VT_MICRO[key].unit, value=_value(key),
                     floor=_floor(key, floor), objective=True, decimals=3 if key in ("nox", "hc") else 1,
                     per_veh_h=per_vehicle_hour(key))
        for key in SPECIES
    }


def per_vehicle_hour(species: str, v_kmh: float = SCALING_SPEED_KMH) -> float:
    """One vehicle-hour at a steady ``v_kmh`` in the species' unit (CO2 at 80 km/h: 14.4 kg)."""
    sp = species_of(species)
    return float(sp.per_total * SECONDS_PER_HOUR * np.exp(log_rate(EXACT, sp, v_kmh, 0.0)))


EMISSION_MEASURES: dict[str, Measure] = emission_measures()
