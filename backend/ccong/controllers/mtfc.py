"""MTFC: mainstream traffic flow control by variable speed limits, local feedback (PI) form.

Carlson, Papamichail, Papageorgiou, Messmer, "Optimal mainstream traffic flow control of large-scale
motorway networks", Transp. Res. C 18 (2010), introduced MTFC: speed limits upstream of a bottleneck
hold back the flow so that the bottleneck runs at capacity instead of breaking down. Carlson,
Papamichail, Papageorgiou, "Local feedback-based mainstream traffic flow control on motorways using
variable speed limits", IEEE T-ITS 12(4) (2011), gave the local feedback law implemented here, the simple
PI regulator in velocity (incremental) form on the bottleneck density:

    b(k) = b(k-1) + K_P [rho_b(k-1) - rho_b(k)] + K_I [rho_hat - rho_b(k)],   b in [b_min, 1]

with b the speed-limit ratio applied over the *application area* (posted limit = b v_ref), rho_b the
density measured at the bottleneck over the last control period and rho_hat the set point, the
bottleneck's critical density (the density of maximum flow). Between the application area and the
bottleneck an *acceleration area* carries no limit, so vehicles leave the limited area and reach the
bottleneck at capacity flow. (The 2011 paper also gives a cascade form, flow outer loop -> density set
point; we use the simple PI form, as the set point of METANET's bottleneck is known: rho_cr.)

Anti-windup: the velocity form integrates in b itself, and b is clamped to [b_min, 1] each period, so
while the limit saturates nothing accumulates (conditional integration); b_min is the lowest postable
limit over v_ref, so the regulator never asks for a limit the signs cannot show.

Gains: tuned once on the synthetic bottleneck at peak 5800 veh/h under the default posting rules (grid
search over K_P, K_I, the acceleration-area length, keeping the lowest re-simulated delay; ``bench/
bench_controllers.py --tune`` repeats it) and then held fixed for every scenario.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ccong.analysis.options import BLANK_KMH, PostingRules
from ccong.controllers.bottleneck import bottleneck_segment
from ccong.controllers.closed_loop import Measurement
from ccong.scenario import Scenario

#: the tuned gains (see the module doc): ratio per (veh/km/lane) per control period
K_P = 0.02
K_I = 0.01
ACCELERATION_SEGMENTS = 2


@dataclass
class MTFC:
    name: str = "mtfc"
    k_p: float = K_P
    k_i: float = K_I
    acceleration_segments: int = ACCELERATION_SEGMENTS
    setpoint_share: float = 1.0  # rho_hat = share x rho_cr of the bottleneck
    bottleneck_at: int | None = None  # the measured segment; None = found by controllers.bottleneck
    # set by reset()
    b: float = field(default=1.0, init=False)
    b_min: float = field(default=0.0, init=False)
    rho_prev: float | None = field(default=None, init=False)
    bottleneck: int = field(default=0, init=False)
    rho_hat: float = field(default=0.0, init=False)
    v_ref: float = field(default=0.0, init=False)
    application: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool), init=False)

    def reset(self, scenario: Scenario, rules: PostingRules) -> None:
        p = scenario.params
        self.bottleneck = self.bottleneck_at if self.bottleneck_at is not None else bottleneck_segment(scenario)
        self.rho_hat = self.setpoint_share * float(np.asarray(p.rho_cr)[self.bottleneck])
        zone = np.arange(p.control_first, p.control_last + 1)
        last_applied = self.bottleneck - 1 - self.acceleration_segments
        self.application = zone <= last_applied
        if not self.application.any():  # the bottleneck sits at the zone's start: limit the first segment
            self.application = zone == p.control_first
        applied_segments = zone[self.application]
        self.v_ref = float(scenario.posted_speed_limit_kmh
                           or np.mean(np.asarray(p.v_free_kmh)[applied_segments]))
        self.b_min = min(rules.lowest_kmh / self.v_ref, 1.0)
        self.b, self.rho_prev = 1.0, None

    def decide(self, m: Measurement, posted: np.ndarray) -> np.ndarray:
        rho_b = float(m.rho[self.bottleneck])
        prev = rho_b if self.rho_prev is None else self.rho_prev
        self.b = float(np.clip(self.b + self.k_p * (prev - rho_b) + self.k_i * (self.rho_hat - rho_b), self.b_min, 1.0))
        self.rho_prev = rho_b
        wish = np.full(len(self.application), BLANK_KMH)
        if self.b < 1.0 - 1e-9:
            wish[self.application] = self.b * self.v_ref
        return wish
