"""Built-in scenarios: the synthetic lane-drop bottleneck of the paper's Case Study I."""

from __future__ import annotations

from ccong.scenario import ControlZone, Scenario, Segment

SYNTHETIC = "synthetic-bottleneck"
#: rectangular peak of the paper's code: steps 19..198 inclusive (30 min at 10 s)
PEAK_FIRST_STEP = 19
PEAK_LAST_STEP = 198
BASE_DEMAND_VEH_H = 4000.0


def synthetic_bottleneck(peak_demand_veh_h: float = 5500.0, steps: int = 720) -> Scenario:
    """25 segments of 0.4 km, 4 lanes then 2 for the last 5, control zone the last 15, delta = 10 s.

    Parameters are the ones the paper's own code uses; downstream boundary density 0 (free outflow).
    ``steps`` shorter than 720 truncates the period (used by short tests).
    """
    if peak_demand_veh_h < 0:
        raise ValueError("peak_demand_veh_h must be >= 0 veh/h")
    seg = dict(v_free_kmh=120.0, rho_cr_veh_km_lane=37.45, alpha=1.4, tau_s=18.0, nu_km2_h=30.0,
               kappa_veh_km_lane=40.0, length_km=0.4)
    segments = [Segment(lanes=4.0 if i < 20 else 2.0, **seg) for i in range(25)]
    demand = [
        peak_demand_veh_h if PEAK_FIRST_STEP <= t <= PEAK_LAST_STEP else BASE_DEMAND_VEH_H
        for t in range(steps)
    ]
    return Scenario(
        name=f"{SYNTHETIC} peak {peak_demand_veh_h:g} veh/h",
        segments=segments,
        capacity_veh_h_lane=2400.0,
        rho_max_veh_km_lane=180.0,
        step_s=10.0,
        steps=steps,
        demand_veh_h=demand,
        downstream="free",
        control_zone=ControlZone(first_segment=10, last_segment=24),
        posted_speed_limit_kmh=120.0,
    )


BUILTINS = {SYNTHETIC: synthetic_bottleneck}
