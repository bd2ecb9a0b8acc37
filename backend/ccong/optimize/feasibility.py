"""Plans made to obey the operational rules, and the check that a plan does.

Speed limits are lowered just enough to meet the spatial and temporal bounds (a Lipschitz minorant in time
and space), and holds are met by block means; ramp-metering rates are clipped to their bounds and held by
block means. Every start of the cascade, the relaxed start and the full-horizon start pass through
:func:`feasible_plan`, and :func:`plan_violates` judges every candidate against the same rules.
"""

from __future__ import annotations

import numpy as np

from ccong.analysis.options import ConstraintOptions
from ccong.interventions.speed_limits import SPEED_LIMIT_MAX_KMH
from ccong.optimize.constraints import limit_bounds, rule_violations, violations
from ccong.optimize.window import WindowProblem

#: a plan: control input -> (K, size) values
Plan = dict[str, np.ndarray]


def hold_blocks(u: np.ndarray, t_start: int, hold: int | None, u_prev: np.ndarray | None,
                top_value: float | np.ndarray = SPEED_LIMIT_MAX_KMH) -> np.ndarray:
    """Values constant over each hold block (global steps jH .. jH+H-1): the mean of the block's binding
    values (NaN in ``u`` = not binding), ``top_value`` (no control) where none binds; a block that began
    before the window keeps the value applied just before it."""
    top = np.where(np.isnan(u), top_value, u)
    if hold is None:
        return top
    out = top.copy()
    block = (t_start + np.arange(len(u))) // hold
    for b in np.unique(block):
        rows = block == b
        if b * hold < t_start and u_prev is not None:
            out[rows] = u_prev
            continue
        binding = ~np.isnan(u[rows])
        sums = np.where(binding, u[rows], 0.0).sum(axis=0)
        counts = binding.sum(axis=0)
        out[rows] = np.where(counts > 0, sums / np.maximum(counts, 1), top_value)
    return out


def lipschitz_minorant(u: np.ndarray, s_time: float | None, s_space: float | None) -> np.ndarray:
    """The largest field below ``u`` whose steps in time are <= s_time and between adjacent segments
    <= s_space (None = unbounded): min over all cells of u + s_time |dt| + s_space |dl|. That distance is
    a sum over the two axes, so one forward and one backward pass along each axis compute it exactly."""
    out = u.copy()
    for axis, s in ((0, s_time), (1, s_space)):
        if s is None:
            continue
        length = out.shape[axis]
        for i in range(1, length):
            _put(out, i, axis, np.minimum(np.take(out, i, axis=axis), np.take(out, i - 1, axis=axis) + s))
        for i in range(length - 2, -1, -1):
            _put(out, i, axis, np.minimum(np.take(out, i, axis=axis), np.take(out, i + 1, axis=axis) + s))
    return out


def _put(a: np.ndarray, i: int, axis: int, values: np.ndarray) -> None:
    if axis == 0:
        a[i] = values
    else:
        a[:, i] = values


def make_feasible(c: ConstraintOptions, u: np.ndarray, t_start: int, u_prev: np.ndarray | None) -> np.ndarray:
    """A plan obeying every constraint of ``c``, close to ``u`` where it binds (NaN = does not bind).

    Limits are lowered (never raised) to meet the spatial and temporal bounds, except where the temporal
    bound against the limit applied before the window forbids falling that fast; holds are enforced by
    the block mean, and the temporal bound then applies between blocks."""
    lo, hi = limit_bounds(c)
    plan = np.clip(hold_blocks(u, t_start, c.hold_steps, u_prev), lo, hi)
    s_t, s_s = c.max_temporal_step_kmh, c.max_spatial_step_kmh
    if s_t is None and s_s is None:
        return plan
    if u_prev is not None and s_t is not None:
        plan = lipschitz_minorant(np.vstack([u_prev, plan]), s_t, s_s)[1:]
        # the past cannot be lowered: where the minorant fell faster than S_temp allows, rise to the
        # fastest allowed fall (u_prev - S_temp (k+1) is itself spatially feasible, so the max keeps both)
        floor = u_prev[None, :] - s_t * (np.arange(len(plan))[:, None] + 1)
        plan = np.maximum(plan, floor)
    else:
        plan = lipschitz_minorant(plan, s_t, s_s)
    if c.hold_steps is not None:
        # the minorant can split a block; the block minimum keeps it constant and stays feasible
        block = (t_start + np.arange(len(plan))) // c.hold_steps
        for b in np.unique(block):
            plan[block == b] = plan[block == b].min(axis=0)
    return np.clip(plan, lo, hi)


def feasible_plan(problem: WindowProblem, plan: Plan) -> Plan:
    """Each control's plan made to obey its bounds and operational rules (speed limits lowered where a
    difference bound needs it; rates held by block means)."""
    out: Plan = {}
    for kind in problem.controls:
        values = plan[kind.input]
        before = problem.previous_of(kind)
        if kind.caps_speed:
            out[kind.input] = make_feasible(kind.options_of(problem.options), values, problem.t_start, before)
        else:
            lo, hi = kind.bounds(problem.params, problem.options)
            held = hold_blocks(values, problem.t_start, kind.rules(problem.options).hold_steps, before, hi)
            out[kind.input] = np.clip(held, lo, hi)
    return out


def plan_violates(problem: WindowProblem, plan: Plan) -> bool:
    """Whether a plan breaks an operational rule of a control, the boundary with the applied past included."""
    for kind in problem.controls:
        values = plan[kind.input]
        before = problem.previous_of(kind)
        if kind.caps_speed:
            field_, offset = (values, problem.t_start) if before is None else (np.vstack([before, values]), problem.t_start - 1)
            if violations(kind.options_of(problem.options), field_, t_offset=offset):
                return True
            continue
        lo, hi = kind.bounds(problem.params, problem.options)
        field_, offset = (values, problem.t_start) if before is None else (np.vstack([before, values]), problem.t_start - 1)
        if rule_violations(field_, lo, hi, kind.rules(problem.options), tol=1e-3, t_offset=offset):
            return True
    return False
