"""Built-in scenarios: the synthetic lane-drop bottleneck of the paper's Case Study I, and a merge
bottleneck with a meterable on-ramp just upstream of the same lane drop."""

from __future__ import annotations

from collections.abc import Callable

from ccong.scenario import ControlZone, Scenario, Segment

SYNTHETIC = "synthetic-bottleneck"
SYNTHETIC_MERGE = "synthetic-merge"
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


#: synthetic-merge: the mainline carries less than the bottleneck's, the on-ramp the rest of the peak
MERGE_BASE_MAINLINE_VEH_H = 3600.0
MERGE_PEAK_MAINLINE_VEH_H = 4400.0
MERGE_BASE_RAMP_VEH_H = 400.0
MERGE_RAMP_SEGMENT = 18  # two segments upstream of the lane drop at segment 20
MERGE_RAMP_CAPACITY_VEH_H = 1800.0  # one ramp lane
MERGE_RAMP_STORAGE_VEH = 60.0  # ~ 420 m of one-lane ramp at 7 m per vehicle


def synthetic_merge(peak_ramp_demand_veh_h: float = 1200.0, steps: int = 720) -> Scenario:
    """The bottleneck's corridor (25 x 0.4 km, 4 lanes then 2 from segment 20, delta = 10 s, the same
    METANET parameters) with an on-ramp at segment 18, just upstream of the lane drop.

    Mainline demand is 3600 veh/h, 4400 during the peak (steps 19..198); the ramp's is 400 veh/h, and
    ``peak_ramp_demand_veh_h`` (default 1200) during the peak. Off-peak the two add to 4000 veh/h, which the
    two-lane section carries (capacity 2 x 2400 veh/h, less once it breaks down); in the peak they add to
    5600 veh/h, so the merge breaks down and the jam spills back from the drop past the ramp, as on the
    bottleneck at peak 5600. The ramp has a capacity of 1800 veh/h (one lane), so it queues and can be
    metered. Its storage, about 60 vehicles (420 m of one lane at 7 m per vehicle), is not set as a limit:
    give ``max_queue_veh`` (or ``--max-ramp-queue``) to keep metering within it.
    Speed limits cover segments 10..24 as on the bottleneck.
    """
    if peak_ramp_demand_veh_h < 0:
        raise ValueError("peak_ramp_demand_veh_h must be >= 0 veh/h")
    base = synthetic_bottleneck(0.0, steps)
    in_peak = [PEAK_FIRST_STEP <= t <= PEAK_LAST_STEP for t in range(steps)]
    mainline = [MERGE_PEAK_MAINLINE_VEH_H if p else MERGE_BASE_MAINLINE_VEH_H for p in in_peak]
    ramp = [peak_ramp_demand_veh_h if p else MERGE_BASE_RAMP_VEH_H for p in in_peak]
    return Scenario.model_validate({
        **base.model_dump(),
        "name": f"{SYNTHETIC_MERGE} ramp peak {peak_ramp_demand_veh_h:g} veh/h",
        "demand_veh_h": mainline,
        "on_ramps": [{"segment": MERGE_RAMP_SEGMENT, "inflow_veh_h": ramp, "capacity_veh_h": MERGE_RAMP_CAPACITY_VEH_H}],
    })


#: built-in scenarios by name: each takes (peak demand, veh/h: the mainline's or the ramp's; steps)
BUILTINS: dict[str, Callable[[float, int], Scenario]] = {SYNTHETIC: synthetic_bottleneck, SYNTHETIC_MERGE: synthetic_merge}
#: the peak each built-in uses when none is given, veh/h
DEFAULT_PEAK_VEH_H = {SYNTHETIC: 5500.0, SYNTHETIC_MERGE: 1200.0}
#: the steps of a built-in when none are given (two hours of 10 s)
DEFAULT_STEPS = 720


def builtin_scenario(name: str, peak: float | None = None, steps: int | None = None) -> Scenario:
    """The built-in ``name`` at ``peak`` veh/h (its own default when None) over ``steps`` steps (720 when None):
    the one reading of a built-in's defaults, for the CLI and the service alike."""
    return BUILTINS[name](DEFAULT_PEAK_VEH_H[name] if peak is None else peak, DEFAULT_STEPS if steps is None else steps)
