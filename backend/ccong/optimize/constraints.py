"""Operational constraints on a control's posted values, written once for every backend and control.

Every constraint bounds a difference of two values: in time (hold, temporal) or between adjacent
elements (spatial, segments of the control zone); the bounds of each value are separate. Both optimizer
backends build their rows from :func:`difference_bounds`, and :func:`rule_violations` checks an applied
field against the same definitions. A control states its rules (``ControlKind.rules``); the speed
limits' are the paper's (hold, U_min, S_spat, S_temp), the ramp rates' a hold and a minimum rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ccong.analysis.options import ConstraintOptions
from ccong.interventions.base import DifferenceRules, may_change, rule_violations
from ccong.interventions.speed_limits import SPEED_LIMIT_MAX_KMH

INF = float("inf")


def limit_bounds(c: ConstraintOptions) -> tuple[float, float]:
    """(U_min, upper) of every controlled limit, km/h."""
    return c.min_speed_limit_kmh, SPEED_LIMIT_MAX_KMH


@dataclass(frozen=True)
class DifferenceBounds:
    """Bounds on the differences of the limits in one window (km/h); +-inf = unbounded.

    ``temporal[k, j]`` bounds u[k, j] - u[k-1, j], where u[-1] is the limit applied just before the
    window (``u_prev``); ``spatial[k, j]`` bounds u[k, j] - u[k, j+1]. ``None`` = no such rows in this run.
    """

    temporal_lb: np.ndarray | None  # (K, m)
    temporal_ub: np.ndarray | None
    spatial_lb: np.ndarray | None  # (K, m-1)
    spatial_ub: np.ndarray | None


def speed_limit_rules(c: ConstraintOptions) -> DifferenceRules:
    return DifferenceRules(c.hold_steps, c.max_temporal_step_kmh, c.max_spatial_step_kmh)


def has_temporal_rows(c: ConstraintOptions) -> bool:
    return speed_limit_rules(c).temporal_rows


def has_spatial_rows(c: ConstraintOptions) -> bool:
    return speed_limit_rules(c).spatial_rows


def difference_bounds(
    c: DifferenceRules, k_steps: int, m: int, t_start: int, has_prev: bool
) -> DifferenceBounds:
    """The hold, temporal and spatial constraints of a window starting at global step ``t_start``.

    Hold (paper, eq. holdlen): the limit may change only at multiples of H. Temporal (eq. temporal):
    |u_t - u_t+1| <= S_temp, across window boundaries too. Spatial (eq. spatial): |u(l) - u(l+1)| <= S_spat.
    """
    t_lb = t_ub = s_lb = s_ub = None
    if c.temporal_rows:
        s = c.max_temporal_step if c.max_temporal_step is not None else INF
        t_lb = np.full((k_steps, m), -s)
        t_ub = np.full((k_steps, m), s)
        for k in range(k_steps):
            if not may_change(t_start + k, c.hold_steps):
                t_lb[k] = 0.0
                t_ub[k] = 0.0
        if not has_prev:
            t_lb[0] = -INF
            t_ub[0] = INF
    if c.spatial_rows:
        s = float(c.max_spatial_step)  # type: ignore[arg-type]
        s_lb = np.full((k_steps, max(m - 1, 0)), -s)
        s_ub = np.full((k_steps, max(m - 1, 0)), s)
    return DifferenceBounds(t_lb, t_ub, s_lb, s_ub)


def violations(
    c: ConstraintOptions, limits: np.ndarray, tol: float = 1e-4, t_offset: int = 0
) -> dict[str, float]:
    """Largest violation of each active speed-limit constraint by a limit field (rows = steps t_offset,
    t_offset+1, ...), km/h; {} when the field obeys all of them."""
    lo, hi = limit_bounds(c)
    return rule_violations(limits, np.full(limits.shape[1:], lo), np.full(limits.shape[1:], hi),
                           speed_limit_rules(c), tol, t_offset, names=("min_speed_limit", "max_speed_limit"))


__all__ = ["DifferenceBounds", "difference_bounds", "limit_bounds", "may_change", "rule_violations", "violations"]
