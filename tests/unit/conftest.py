from __future__ import annotations

import pytest

from ccong.builtin import synthetic_bottleneck
from ccong.engine import simulate_plan
from ccong.scenario import Scenario


def jammed(steps: int = 40, t0: int = 80, peak: float = 5500.0) -> Scenario:
    """The synthetic bottleneck restarted at step t0 of its uncontrolled run, inside the peak, so that a
    short scenario already has a jam worth controlling."""
    full = synthetic_bottleneck(peak)
    traj = simulate_plan(full, None)
    data = full.model_dump()
    data.update(
        name=f"bottleneck from step {t0}",
        steps=steps,
        demand_veh_h=data["demand_veh_h"][t0 : t0 + steps],
        initial_state={"density_veh_km_lane": traj.rho[t0].tolist(), "speed_kmh": traj.v[t0].tolist(),
                       "queue_veh": float(traj.w[t0])},
    )
    return Scenario.model_validate(data)


@pytest.fixture(scope="session")
def jammed_scenario() -> Scenario:
    return jammed()
