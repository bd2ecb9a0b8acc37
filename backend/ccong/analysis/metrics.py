"""Total time spent, delay and controllable congestion (paper, "Performance Metric" and eq. opt-cc)."""

from __future__ import annotations

from dataclasses import dataclass

from ccong.measures.delay import freeflow_tts_veh_h
from ccong.model.metanet import Params
from ccong.model.simulate import Exogenous

__all__ = ["CongestionMetrics", "freeflow_tts_veh_h", "vehicles_served"]

#: below this uncontrolled delay per vehicle the corridor is uncongested and CC is 0 by definition
UNCONGESTED_DELAY_MIN_PER_VEH = 0.1


def vehicles_served(p: Params, exo: Exogenous) -> float:
    """N = sum of demand x delta over the period (mainline origin plus on-ramps), veh."""
    return float(p.step_h * (exo.demand.sum() + exo.ramp_inflow.sum() + exo.ramp_demand.sum()))


@dataclass(frozen=True)
class CongestionMetrics:
    uncontrolled_tts_veh_h: float
    controlled_tts_veh_h: float
    freeflow_tts_veh_h: float
    vehicles: float

    @property
    def uncontrolled_delay_veh_h(self) -> float:
        return self.uncontrolled_tts_veh_h - self.freeflow_tts_veh_h

    @property
    def controlled_delay_veh_h(self) -> float:
        return self.controlled_tts_veh_h - self.freeflow_tts_veh_h

    @property
    def delay_per_vehicle_min(self) -> float:
        return 60.0 * self.uncontrolled_delay_veh_h / self.vehicles if self.vehicles > 0 else 0.0

    @property
    def congested(self) -> bool:
        return self.delay_per_vehicle_min >= UNCONGESTED_DELAY_MIN_PER_VEH

    @property
    def controllable_congestion(self) -> float:
        """1 - (T_C - T_FF) / (T_UC - T_FF); 0 for an uncongested corridor (no delay to remove)."""
        if not self.congested:
            return 0.0
        return 1.0 - self.controlled_delay_veh_h / self.uncontrolled_delay_veh_h

    @property
    def tt_reduced_per_vehicle_min(self) -> float:
        if self.vehicles <= 0:
            return 0.0
        return 60.0 * (self.uncontrolled_tts_veh_h - self.controlled_tts_veh_h) / self.vehicles

    def as_dict(self) -> dict[str, float | bool]:
        return {
            "uncontrolled_tts_veh_h": self.uncontrolled_tts_veh_h,
            "controlled_tts_veh_h": self.controlled_tts_veh_h,
            "freeflow_tts_veh_h": self.freeflow_tts_veh_h,
            "uncontrolled_delay_veh_h": self.uncontrolled_delay_veh_h,
            "controlled_delay_veh_h": self.controlled_delay_veh_h,
            "controllable_congestion": self.controllable_congestion,
            "delay_per_vehicle_min": self.delay_per_vehicle_min,
            "tt_reduced_per_vehicle_min": self.tt_reduced_per_vehicle_min,
            "vehicles": self.vehicles,
            "congested": self.congested,
        }
