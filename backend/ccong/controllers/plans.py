"""An agency's own speed-limit plan, or a controller's posted field, evaluated on the exact plant.

:func:`evaluate_plan` is the one evaluation behind ``ccong simulate --speed-limits``, the API's
evaluation endpoint and the controllers' report: the plan re-simulated over the whole scenario
(``engine.simulate_plan``), its TTS, delay, controllable congestion (the paper's formula, against the
same uncontrolled run) and, when the MPC's delay is known, its realizable share.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ccong.analysis.metrics import CongestionMetrics
from ccong.analysis.options import PostingRules
from ccong.io.csv_columns import nul_at
from ccong.model.simulate import Trajectory
from ccong.scenario import Scenario

#: a plan CSV longer than this is refused before parsing (a 720-step day is ~50 kB)
MAX_PLAN_CSV_BYTES = 8_000_000


def realizable_share(uncontrolled_delay: float, delay: float, mpc_delay: float | None) -> float | None:
    """(D_uc - D) / (D_uc - D_mpc): the share of the delay the MPC removes that this plan removes;
    None when the MPC's delay is unknown or it removed (next to) nothing."""
    if mpc_delay is None:
        return None
    removable = uncontrolled_delay - mpc_delay
    if removable <= 1e-9 * max(abs(uncontrolled_delay), 1.0):
        return None
    return (uncontrolled_delay - delay) / removable


@dataclass
class PlanEvaluation:
    limits: np.ndarray  # (T, n_controlled) km/h
    trajectory: Trajectory
    metrics: CongestionMetrics  # controlled = this plan

    @property
    def delay_veh_h(self) -> float:
        return self.metrics.controlled_delay_veh_h

    def summary(self, mpc_delay_veh_h: float | None = None, rules: PostingRules | None = None) -> dict[str, Any]:
        """The stable JSON fields of a plan (README, "Controllers and plans")."""
        m = self.metrics
        out: dict[str, Any] = {
            "tts_veh_h": m.controlled_tts_veh_h,
            "delay_veh_h": m.controlled_delay_veh_h,
            "uncontrolled_delay_veh_h": m.uncontrolled_delay_veh_h,
            "freeflow_tts_veh_h": m.freeflow_tts_veh_h,
            "controllable_congestion": m.controllable_congestion,
            "delay_per_vehicle_min": 60.0 * m.controlled_delay_veh_h / m.vehicles if m.vehicles > 0 else 0.0,
            "realizable_share": realizable_share(m.uncontrolled_delay_veh_h, m.controlled_delay_veh_h, mpc_delay_veh_h),
            "mpc_delay_veh_h": mpc_delay_veh_h,
        }
        if rules is not None:
            out["constraints"] = {**rules.model_dump(), "broken": rules.broken(self.limits)}
        return out


def evaluate_plan(scenario: Scenario, limits: np.ndarray, uncontrolled: Trajectory | None = None) -> PlanEvaluation:
    """Speed limits (T x n_controlled, km/h; >= 150 = none) applied to the exact plant over the scenario."""
    from ccong.analysis.plant import metrics_of, simulate_plan

    uncontrolled = uncontrolled if uncontrolled is not None else simulate_plan(scenario, None)
    traj = simulate_plan(scenario, np.asarray(limits, dtype=float))
    return PlanEvaluation(np.asarray(limits, dtype=float), traj, metrics_of(scenario, uncontrolled, traj))


def parse_speed_limits_csv(data: bytes | str, scenario: Scenario, source: str = "plan.csv") -> np.ndarray:
    """A plan CSV: rows = steps (T), columns = the controlled segments (or every segment, of which the
    control zone is kept), km/h; an optional header row and '#' comments. ValueError names the row,
    column and fix."""
    if len(data) > MAX_PLAN_CSV_BYTES:
        raise ValueError(f"{source}: {len(data)} bytes is more than a plan needs (limit {MAX_PLAN_CSV_BYTES}); "
                         "give one row per step, one column per controlled segment")
    text = data.decode("utf-8-sig", errors="replace") if isinstance(data, bytes) else data
    nul = nul_at(text)
    if nul is not None:
        raise ValueError(f"{source}: line {nul[0]}, column {nul[1]}: a NUL character (\\x00); a plan is a text CSV "
                         "(rows = steps, columns = segments, km/h): remove it")
    rows: list[list[float]] = []
    first = True
    for line_no, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [c.strip() for c in line.split(",")]
        header_allowed, first = first, False
        try:
            values = [float(c) for c in cells]
        except ValueError:
            if header_allowed:  # the first row may name the columns
                continue
            bad = next(i for i, c in enumerate(cells) if not _is_number(c))
            raise ValueError(f"{source}: line {line_no}, column {bad + 1}: {cells[bad][:40]!r} is not a number; "
                             "a limit is a speed in km/h (150 or more = no limit)") from None
        rows.append(values)
    return speed_limits_matrix(rows, scenario, source)


def speed_limits_matrix(rows: list[list[float]], scenario: Scenario, source: str = "plan") -> np.ndarray:
    """The plan's rows (steps) of limits (the controlled segments, or every segment), checked for their shape
    and values, as the controlled segments' T x m matrix in km/h; ValueError names the row, column and fix.
    The CSV and the JSON form of a plan (``POST /evaluations``) both end here."""
    if not rows:
        raise ValueError(f"{source}: no rows of limits; give {scenario.steps} rows (one per step) of "
                         f"{scenario.params.n_controlled} limits in km/h")
    widths = {len(r) for r in rows}
    if len(widths) > 1:
        raise ValueError(f"{source}: rows have different numbers of columns ({', '.join(map(str, sorted(widths)))}); "
                         "every row needs one limit per controlled segment")
    arr = np.asarray(rows, dtype=float)
    m, n, cz = scenario.params.n_controlled, scenario.n_segments, scenario.control_zone
    if arr.shape[1] == n and n != m:
        arr = arr[:, cz.first_segment : cz.last_segment + 1]
    if arr.shape != (scenario.steps, m):
        raise ValueError(f"{source}: speed limits must be {scenario.steps} rows (steps) x {m} columns "
                         f"(segments {cz.first_segment}..{cz.last_segment}), km/h; got {arr.shape[0]} x {arr.shape[1]}")
    bad_cells = ~np.isfinite(arr) | (arr < 0)
    if bad_cells.any():
        r, c = np.argwhere(bad_cells)[0]
        raise ValueError(f"{source}: row {r + 1}, column {c + 1}: a limit must be a finite number >= 0 km/h")
    return arr


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
