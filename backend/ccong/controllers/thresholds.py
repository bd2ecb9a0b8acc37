"""The threshold logic of deployed motorway control systems (rule-based VSL).

Deployed systems post speed limits from local detector rules rather than from a model: the Dutch MCS
(Motorway Control and Signalling) shows 50 km/h at the gantry upstream of a detector whose speed drops
below 35 km/h and 70 km/h at the gantry before that (queue-tail protection); German line-control
systems (Streckenbeeinflussungsanlagen, AZS) switch 100/80/60 steps on speed, flow and occupancy
thresholds with hysteresis. This controller is that family in its plain form:

- each controlled segment reads the slowest period-mean speed over the next ``lookahead`` segments
  downstream (the detectors just past its gantry, its own when it is the last segment);
- a level is switched on when that speed falls below its *on* threshold, and off only when the speed
  rises above the on threshold plus the hysteresis (so limits do not flicker);
- the funnel: a gantry shows at most its downstream neighbour's limit plus ``funnel_step`` (70 ahead of
  50, 90 ahead of 70); above the highest level the signs are blank.

We built this rather than SPECIALIST (Hegyi et al., ITSC 2008): SPECIALIST needs the shock-wave
resolution logic (detecting a moving jam's head and tail, checking resolvability from the
fundamental-diagram states, placing and timing the limited area), which did not fit the time this
change had; the threshold logic is what most installed systems run, so it is the baseline a planner
meets first. Levels, thresholds and hysteresis are MCS/AZS-like defaults, not tuned to the model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ccong.analysis.options import BLANK_KMH, PostingRules
from ccong.controllers.closed_loop import Measurement
from ccong.scenario import Scenario

#: (on threshold of the measured speed, posted limit), km/h, lowest limit first
LEVELS_KMH = ((45.0, 50.0), (65.0, 70.0), (85.0, 90.0))
HYSTERESIS_KMH = 10.0
FUNNEL_STEP_KMH = 20.0
LOOKAHEAD_SEGMENTS = 2


@dataclass
class SpeedThresholds:
    name: str = "thresholds"
    levels: tuple[tuple[float, float], ...] = LEVELS_KMH
    hysteresis_kmh: float = HYSTERESIS_KMH
    funnel_step_kmh: float = FUNNEL_STEP_KMH
    lookahead: int = LOOKAHEAD_SEGMENTS
    first: int = field(default=0, init=False)
    last: int = field(default=-1, init=False)
    n: int = field(default=0, init=False)

    def reset(self, scenario: Scenario, rules: PostingRules) -> None:
        p = scenario.params
        self.first, self.last, self.n = p.control_first, p.control_last, p.n

    def _downstream_speed(self, v: np.ndarray) -> np.ndarray:
        out = np.empty(self.last - self.first + 1)
        for j, seg in enumerate(range(self.first, self.last + 1)):
            ahead = v[seg + 1 : min(seg + 1 + self.lookahead, self.n)]
            out[j] = float(ahead.min()) if ahead.size else float(v[seg])
        return out

    def decide(self, m: Measurement, posted: np.ndarray) -> np.ndarray:
        speed = self._downstream_speed(np.asarray(m.v, dtype=float))
        wish = np.full(len(speed), BLANK_KMH)
        for j, s in enumerate(speed):
            for on, limit in self.levels:  # lowest limit first: the first that fires wins
                holding = posted[j] <= limit + 1e-9  # already at or below this level: stay until clear
                if s < on or (holding and s < on + self.hysteresis_kmh):
                    wish[j] = limit
                    break
        highest = max(limit for _, limit in self.levels)
        for j in range(len(wish) - 2, -1, -1):  # funnel, downstream to upstream
            ahead = wish[j + 1] + self.funnel_step_kmh
            if ahead <= highest + 1e-9:
                wish[j] = min(wish[j], ahead)
        return wish
