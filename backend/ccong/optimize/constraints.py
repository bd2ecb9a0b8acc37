"""Operational constraints on the speed limits, written once for every backend.

Every constraint bounds a difference of two limits: in time (hold, temporal) or between adjacent
segments (spatial); the bounds of each limit are separate. Both optimizer backends build their rows
from :func:`difference_bounds`, and :func:`violations` checks an applied speed-limit field against
the same definitions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ccong.options import ConstraintOptions
from ccong.scenario import SPEED_LIMIT_MAX_KMH

INF = float("inf")


def limit_bounds(c: ConstraintOptions) -> tuple[float, float]:
    """(U_min, upper) of every controlled limit, km/h."""
    return c.min_speed_limit_kmh, SPEED_LIMIT_MAX_KMH


def may_change(t_global: int, hold: int | None) -> bool:
    """Whether the limit may differ between steps t-1 and t (with a hold, only at multiples of H)."""
    return hold is None or t_global % hold == 0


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


def has_temporal_rows(c: ConstraintOptions) -> bool:
    return c.hold_steps is not None or c.max_temporal_step_kmh is not None


def has_spatial_rows(c: ConstraintOptions) -> bool:
    return c.max_spatial_step_kmh is not None


def difference_bounds(
    c: ConstraintOptions, k_steps: int, m: int, t_start: int, has_prev: bool
) -> DifferenceBounds:
    """The hold, temporal and spatial constraints of a window starting at global step ``t_start``.

    Hold (paper, eq. holdlen): the limit may change only at multiples of H. Temporal (eq. temporal):
    |u_t - u_t+1| <= S_temp, across window boundaries too. Spatial (eq. spatial): |u(l) - u(l+1)| <= S_spat.
    """
    t_lb = t_ub = s_lb = s_ub = None
    if has_temporal_rows(c):
        s = c.max_temporal_step_kmh if c.max_temporal_step_kmh is not None else INF
        t_lb = np.full((k_steps, m), -s)
        t_ub = np.full((k_steps, m), s)
        for k in range(k_steps):
            if not may_change(t_start + k, c.hold_steps):
                t_lb[k] = 0.0
                t_ub[k] = 0.0
        if not has_prev:
            t_lb[0] = -INF
            t_ub[0] = INF
    if has_spatial_rows(c):
        s = float(c.max_spatial_step_kmh)  # type: ignore[arg-type]
        s_lb = np.full((k_steps, max(m - 1, 0)), -s)
        s_ub = np.full((k_steps, max(m - 1, 0)), s)
    return DifferenceBounds(t_lb, t_ub, s_lb, s_ub)


def violations(
    c: ConstraintOptions, limits: np.ndarray, tol: float = 1e-4, t_offset: int = 0
) -> dict[str, float]:
    """Largest violation of each active constraint by a limit field (rows = steps t_offset, t_offset+1, ...),
    km/h; {} when the field obeys all of them."""
    out: dict[str, float] = {}
    lo, hi = limit_bounds(c)
    below = float(np.max(lo - limits, initial=0.0))
    above = float(np.max(limits - hi, initial=0.0))
    if below > tol:
        out["min_speed_limit"] = below
    if above > tol:
        out["max_speed_limit"] = above
    dt = np.abs(np.diff(limits, axis=0))
    if c.hold_steps is not None and len(limits) > 1:
        frozen = np.array([not may_change(t_offset + t, c.hold_steps) for t in range(1, len(limits))])
        worst = float(np.max(dt[frozen], initial=0.0))
        if worst > tol:
            out["hold"] = worst
    if c.max_temporal_step_kmh is not None and len(limits) > 1:
        worst = float(np.max(dt, initial=0.0)) - c.max_temporal_step_kmh
        if worst > tol:
            out["temporal"] = worst
    if c.max_spatial_step_kmh is not None and limits.shape[1] > 1:
        worst = float(np.max(np.abs(np.diff(limits, axis=1)), initial=0.0)) - c.max_spatial_step_kmh
        if worst > tol:
            out["spatial"] = worst
    return out
