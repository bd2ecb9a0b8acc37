"""How the speed-limit cap enters a window NLP; written once for both backends.

``smooth`` is the paper's formulation: V = sm(V(rho), u) as an equality inside the dynamics.

``cap-inequality`` is the same control problem without the kink. Under the exact model a limit
u in [U_min, 150] produces the desired speed min(V(rho), u), and as u ranges over [U_min, 150] that
reaches exactly the desired speeds in [min(U_min, V(rho)), V(rho)]. So the window can decide the desired
speed d directly, with V(rho) - d >= 0 and d - sm(U_min, V(rho)) >= 0 (the second row only when U_min
> 0), and apply u = d. The smoothed feasible set is this one shrunk by at most sqrt(eps)/2 km/h, so the
two optima agree to that order (a test compares them); the origin's three-term min stays smoothed.
Measured on the synthetic bottleneck: about 20 IPOPT iterations per window instead of hundreds, because
Newton steps no longer cross the 0.01 km/h-wide kink of sm in every controlled variable.

``binding-set`` is for hold, spatial and temporal constraints, which bound *posted* limits (so the
decided desired speed of cap-inequality will not do). The decision is the posted limit u, and a 0/1
pattern b, fixed per solve, says where it binds: b = 1: desired speed u with u <= V(rho); b = 0: desired
speed V(rho) with u >= V(rho). On both sets min(V(rho), u) is exactly that desired speed, so every point
of this NLP is a plan of the exact model, without the kink; the pattern comes from the start (where its
limits bind) and is then updated from the multipliers of those rows (``next_pattern``): a binding row that
pushes means the limit wants to cross V(rho). It replaces the smooth formulation as the default for those
constraints (measured: see docs/engine.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ccong.analysis.options import ConstraintOptions
from ccong.interventions.base import DifferenceRules
from ccong.model.metanet import Params, equilibrium_speed
from ccong.model.ops import EXACT, SymbolicOps, smooth_min
from ccong.optimize.constraints import limit_bounds

FORMULATIONS: tuple[str, ...] = ("cap-inequality", "smooth", "binding-set")
INF = float("inf")
#: a start's limit this far below V(rho) binds, km/h (nearer limits start free, raised to V(rho))
BINDING_TOL_KMH = 1.0
#: a cap row's multiplier above this share of the largest one pushes its limit across V(rho)
PUSH_SHARE = 1e-3
#: solves of one start in the binding-set formulation (the first, then pattern updates)
BINDING_ROUNDS = 4


def decision_steps(k_steps: int) -> int:
    """Steps of a K-step window that carry their own decision: all but the last.

    The last step's decision only sets the speed at step K, which enters no term of the window's TTS
    (densities and queue at steps 1..K); left free it is a flat direction in which IPOPT, once the barrier
    is small, takes huge steps and bounces for hundreds of iterations (measured: 600+ on the recovery
    windows of the peak-5100 bottleneck). The last step repeats the one before instead."""
    return max(k_steps - 1, 1)


def expand_decisions(decided: np.ndarray, k_steps: int) -> np.ndarray:
    """(decision_steps, m) -> (K, m), the last row repeated."""
    missing = k_steps - len(decided)
    return np.vstack([decided, np.repeat(decided[-1:], missing, axis=0)]) if missing > 0 else decided


def cap_mode(formulation: str) -> str:
    """How the symbolic ops write the cap for this formulation (``SymbolicOps.cap_mode``)."""
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation = {formulation!r} is unknown; use one of {', '.join(FORMULATIONS)}")
    return formulation


def meter_mode(formulation: str, rules: DifferenceRules) -> str:
    """How a metered ramp's served flow enters (``SymbolicOps.meter_mode``). The inequality form decides the
    served flow, which is the posted rate only when nothing bounds the rate's changes: with a hold on the
    rates, or with the paper's smooth formulation, the rate itself is the variable inside sm."""
    return "cap-inequality" if formulation == "cap-inequality" and not rules.any else "smooth"


def decision_bounds(formulation: str, c: ConstraintOptions) -> tuple[float, float]:
    """Bounds of the controlled decision variables: the limit u, or the desired speed d."""
    lo, hi = limit_bounds(c)
    return (0.0, hi) if formulation == "cap-inequality" else (lo, hi)


def cap_rows(ops: SymbolicOps, c: ConstraintOptions) -> list[tuple[Any, float, float]]:
    """Rows (expression, lb, ub) that make each decision a plan of the exact model (none for smooth)."""
    rows: list[tuple[Any, float, float]] = []
    if ops.cap_mode == "binding-set":
        for (desired, limit), b in zip(ops.cap_pairs, ops.cap_binding, strict=True):
            rows.append(((2 * b - 1) * (desired - limit), 0.0, INF))
        return rows
    u_min = c.min_speed_limit_kmh
    for desired, decided in ops.cap_pairs:
        rows.append((desired - decided, 0.0, INF))
        if u_min > 0:
            rows.append((decided - smooth_min(u_min, desired, ops.sqrt, ops.eps), 0.0, INF))
    return rows


def meter_rows(ops: SymbolicOps, min_rate_veh_h: float) -> list[tuple[Any, float, float]]:
    """Rows that make each decided served flow s of a metered ramp a rate of the exact model (inequality
    mode): s <= d + w/delta, s <= merge supply, and s >= sm(r_min, sm(supply, d + w/delta)) when r_min > 0
    (a served flow below r_min can only come from a smaller supply or queue, which the rate r_min gives)."""
    rows: list[tuple[Any, float, float]] = []
    for available, supply, served in ops.meter_triples:
        rows.append((available - served, 0.0, INF))
        rows.append((supply - served, 0.0, INF))
        if min_rate_veh_h > 0:
            floor = smooth_min(min_rate_veh_h, smooth_min(supply, available, ops.sqrt, ops.eps), ops.sqrt, ops.eps)
            rows.append((served - floor, 0.0, INF))
    return rows


def free_speed(p: Params, rho: np.ndarray) -> np.ndarray:
    """V(rho) on the controlled segments, (steps, m), km/h."""
    a, b = p.control_first, p.control_last + 1
    return equilibrium_speed(EXACT, p, rho)[:, a:b]


def start_pattern(p: Params, rho: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Where a start plan's limits bind (1.0) or not (0.0), from its own states."""
    return (u < free_speed(p, rho) - BINDING_TOL_KMH).astype(float)


def start_decision(
    formulation: str, p: Params, rho: np.ndarray, u: np.ndarray, pattern: np.ndarray | None = None
) -> np.ndarray:
    """The decision values matching a start plan: u itself, the desired speed it produces, or (binding-set)
    u moved onto the side of V(rho) its pattern entry says."""
    if formulation == "smooth":
        return u
    fd = free_speed(p, rho)
    if formulation == "cap-inequality":
        return np.minimum(fd, u)
    assert pattern is not None
    return np.where(pattern > 0.5, np.minimum(u, fd), np.maximum(u, fd))


def next_pattern(pattern: np.ndarray, row_multipliers: np.ndarray) -> np.ndarray:
    """The binding pattern after a solve: a cap row whose multiplier pushes (an active row b (V - u) >= 0
    or (1 - b) (u - V) >= 0 that the optimum leans on) flips its entry, so the limit may cross V(rho)."""
    lam = np.abs(row_multipliers)
    top = float(lam.max(initial=0.0))
    if top <= 0.0:
        return pattern
    flip = lam > PUSH_SHARE * top
    return np.where(flip, 1.0 - pattern, pattern)


def plan_from_decision(c: ConstraintOptions, decided: np.ndarray) -> np.ndarray:
    """The limits to apply: a decided desired speed below U_min can only come from V(rho) < U_min,
    which the limit U_min reproduces exactly."""
    lo, hi = limit_bounds(c)
    return np.clip(decided, lo, hi)


@dataclass
class Round:
    """One IPOPT solve of a window: what the rounds loop needs, and the backend's own solution."""

    objective: float
    stats: dict[str, Any]
    pattern: np.ndarray  # the binding pattern it was solved with (zeros for other formulations)
    multipliers: np.ndarray  # of its cap rows, (decision steps, controlled segments)
    point: Any  # the backend's solution, handed back to the next solve as its start


def solve_in_rounds(solve_once: Callable[[np.ndarray | None, Any], Round], binding: bool) -> tuple[Round, int]:
    """One solve, or for binding-set up to BINDING_ROUNDS: after each converged solve the pattern is
    updated (``next_pattern``) and the window re-solved from that point while the objective falls.
    ``solve_once(pattern, point)`` gets None, None the first time (the start's own pattern and point).
    Returns the best round and the IPOPT iterations of all of them."""
    best: Round | None = None
    total_iter = 0
    pattern: np.ndarray | None = None
    point: Any = None
    for _ in range(BINDING_ROUNDS if binding else 1):
        r = solve_once(pattern, point)
        total_iter += int(r.stats.get("iter_count", 0))
        ok = bool(r.stats.get("success")) or "acceptable" in str(r.stats.get("return_status", "")).lower()
        if best is not None and not (ok and r.objective < best.objective - 1e-9):
            break
        best = r
        if not (binding and ok):
            break
        new = next_pattern(r.pattern, r.multipliers)
        if np.array_equal(new, r.pattern):
            break
        pattern, point = new, r.point
    assert best is not None
    return best, total_iter
