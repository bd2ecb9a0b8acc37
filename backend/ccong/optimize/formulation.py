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
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from ccong.model.metanet import Params, equilibrium_speed
from ccong.model.ops import EXACT, SymbolicOps, smooth_min
from ccong.optimize.constraints import limit_bounds
from ccong.options import ConstraintOptions

Formulation = Literal["cap-inequality", "smooth"]
FORMULATIONS: tuple[str, ...] = ("cap-inequality", "smooth")
INF = float("inf")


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


def uses_cap_rows(formulation: str) -> bool:
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation = {formulation!r} is unknown; use one of {', '.join(FORMULATIONS)}")
    return formulation == "cap-inequality"


def decision_bounds(formulation: str, c: ConstraintOptions) -> tuple[float, float]:
    """Bounds of the controlled decision variables: the limit u, or the desired speed d."""
    lo, hi = limit_bounds(c)
    return (0.0, hi) if uses_cap_rows(formulation) else (lo, hi)


def cap_rows(ops: SymbolicOps, c: ConstraintOptions) -> list[tuple[Any, float, float]]:
    """Rows (expression, lb, ub) that keep each decided desired speed reachable by a limit."""
    rows: list[tuple[Any, float, float]] = []
    u_min = c.min_speed_limit_kmh
    for desired, decided in ops.cap_pairs:
        rows.append((desired - decided, 0.0, INF))
        if u_min > 0:
            rows.append((decided - smooth_min(u_min, desired, ops.sqrt, ops.eps), 0.0, INF))
    return rows


def start_decision(formulation: str, p: Params, rho: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The decision values matching a start plan: u itself, or the desired speed it produces."""
    if not uses_cap_rows(formulation):
        return u
    a, b = p.control_first, p.control_last + 1
    return np.minimum(equilibrium_speed(EXACT, p, rho)[:, a:b], u)


def plan_from_decision(c: ConstraintOptions, decided: np.ndarray) -> np.ndarray:
    """The limits to apply: a decided desired speed below U_min can only come from V(rho) < U_min,
    which the limit U_min reproduces exactly."""
    lo, hi = limit_bounds(c)
    return np.clip(decided, lo, hi)


def ipopt_solution(
    problem: Any, stats: dict[str, Any], objective: float, seconds: float,
    rho: np.ndarray, v: np.ndarray, w: np.ndarray, decided: np.ndarray,
) -> Any:
    """A WindowSolution from IPOPT's stats and the (K, .) states and (K, m) decisions, either backend."""
    from ccong.optimize.window import WindowSolution, outcome_of

    status = str(stats.get("return_status", "unknown"))
    return WindowSolution(
        outcome=outcome_of(status), status=status, iterations=int(stats.get("iter_count", 0)),
        seconds=seconds, objective=float(objective),
        u=plan_from_decision(problem.constraints, decided),
        rho=np.vstack([problem.rho0, rho]), v=np.vstack([problem.v0, v]),
        w=np.concatenate([[problem.w0], w]),
    )
