"""IPOPT options shared by both backends and the calibration, from the limits of one solve
(:class:`ccong.analysis.options.SolverLimits`, whose defaults ``AnalysisOptions`` and the CLI take too), and the
solver profiles."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from ccong.analysis.options import SolverLimits
    from ccong.model.metanet import Params

def objective_scale(p: Params) -> float:
    """Scale the TTS objective so a density's gradient is O(1): delta * L * lambda is ~1e-3 veh-h per
    veh/km/lane, which left the barrier term dominating and IPOPT bouncing for hundreds of iterations."""
    return float(0.5 / (p.step_h * np.mean(p.length_km * p.lanes)))


def ipopt_options(limits: SolverLimits, obj_scale: float = 1.0, prefix: str = "") -> dict[str, Any]:
    """Exact Hessian, adaptive barrier update, MUMPS, the paper's iteration and CPU limits.

    ``bound_relax_factor = 0`` keeps densities >= 0 at every trial point: (rho/rho_cr)^alpha is NaN for
    rho < 0, and IPOPT's default relaxation of 1e-8 let trial points cross zero."""
    opts = {
        "obj_scaling_factor": obj_scale,
        "bound_relax_factor": 0.0,
        "max_iter": limits.max_iter,
        "max_cpu_time": float(limits.max_cpu_s),
        "mu_strategy": "adaptive",
        "hessian_approximation": "exact",
        "linear_solver": "mumps",
        "print_level": int(os.environ.get("CCONG_IPOPT_PRINT", "0")),
        "sb": "yes",
    }
    out: dict[str, Any] = {prefix + k: v for k, v in opts.items()}
    if prefix:
        out.update({"print_time": False, "error_on_fail": False})
    return out


#: the window solver's configurations (issue 14). ``baseline`` is the one before that issue (OpenBLAS's
#: own thread count, IPOPT's default tolerance), kept so a benchmark can compare both in one process;
#: ``fast`` is the default; ``warm`` (``fast`` with a primal-dual warm start) a measured experiment, not
#: adopted: see docs/engine.md, "Where the time goes"
SOLVER_PROFILES: tuple[str, ...] = ("fast", "baseline", "warm")
DEFAULT_SOLVER_PROFILE = "fast"
PROFILE_ENV = "CCONG_SOLVER_PROFILE"


def solver_profile(name: str | None = None) -> str:
    """The profile ``name``, or the one ``CCONG_SOLVER_PROFILE`` names, or the default."""
    chosen = name if name is not None else os.environ.get(PROFILE_ENV, DEFAULT_SOLVER_PROFILE)
    if chosen not in SOLVER_PROFILES:
        raise ValueError(f"{PROFILE_ENV} = {chosen!r} is unknown; use one of {', '.join(SOLVER_PROFILES)}")
    return chosen


def profile_options(profile: str, prefix: str = "") -> dict[str, Any]:
    """IPOPT options a profile changes from ``ipopt_options``."""
    extra: dict[str, Any] = {} if profile == "baseline" else dict(FAST_IPOPT_OPTIONS)
    if profile == "warm":
        extra.update(WARM_START_OPTIONS)
    return {prefix + k: v for k, v in extra.items()}


def cold_profile(profile: str) -> str:
    """The profile of the solves that have no multipliers to start from."""
    return "fast" if profile == "warm" else profile


def warm_profile(profile: str) -> bool:
    """Whether a profile starts a window's "previous" start from the previous window's shifted
    primal-dual point (``warm``: an experiment of issue 14, measured slower than ``fast`` on a full run
    and kept selectable for the benchmark; docs/engine.md)."""
    return profile == "warm"


#: what ``fast`` sets (each measured in docs/engine.md, "Where the time goes")
FAST_IPOPT_OPTIONS: dict[str, Any] = {"tol": 1e-6}
#: OpenBLAS threads under MUMPS per profile (None = the library's own choice, one per core): the KKT
#: fronts are too small for a second thread to gain anything, and with two sweep workers on two cores
#: it oversubscribes them (issue 14: 24.4 s at 99 % CPU with 1 thread, 28.1 s at 153 % with 2)
BLAS_THREADS: dict[str, int | None] = {"fast": 1, "baseline": None, "warm": 1}
#: whether a profile leaves unsolved a window that stays in free flow under no control (``mpc.free_flow_window``)
SCREENS_FREE_FLOW: dict[str, bool] = {"fast": True, "baseline": False, "warm": True}
#: IPOPT's warm start from given multipliers: the barrier starts small and the point is pushed little off
#: its bounds, so the shifted optimum is not thrown away (used only for the warm-started solves)
WARM_START_OPTIONS: dict[str, Any] = {
    "warm_start_init_point": "yes", "mu_init": 1e-4, "warm_start_bound_push": 1e-6,
    "warm_start_slack_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6,
}
