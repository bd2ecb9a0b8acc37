"""Where one window's time goes (issue 14, item 1): a congested and a free-flow window of peak 5500.

    python bench/bench_floor.py [--peak 5500] [--congested 100] [--free 0] [--repeats 3]

For each window (its first step given), the MPC is run up to that step to get the plant state, then the
window is solved down the cascade ``--repeats`` times and split into: IPOPT's linear solver (symbolic,
numeric factorisation, back-solves, from its timing statistics), function and derivative evaluations
(CasADi's ``stats()``), the rest of IPOPT, our Python outside IPOPT (cascade starts built and
re-simulated, judging candidates) and the one-time set-up (NLP build, nlpsol creation). Prints medians, in
CPU-seconds of this process (``time.process_time``) and wall seconds.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import statistics
import sys
import tempfile
import time
from typing import Any

import numpy as np

from ccong.analysis.engine import make_solver
from ccong.analysis.options import AnalysisOptions, SolverLimits
from ccong.builtin import synthetic_bottleneck
from ccong.optimize import casadi_backend, mpc
from ccong.optimize.casadi_backend import CasadiWindowSolver
from ccong.optimize.window import WindowProblem

TIMING_LINES = {
    "StdAugSystemSolverMultiSolve": "augmented system (linear solver and its assembly)",
    "UpdateBarrierParameter": "barrier update (adaptive mu probing solves)",
    "LinearSystemSymbolicFactorization": "symbolic",
    "LinearSystemFactorization": "numeric factorisation",
    "LinearSystemBackSolve": "back-solves",
    "LinearSystemScaling": "scaling",
    "LinearSystemStructureConverter": "structure conversion",
    "OverallAlgorithm": "overall",
    "PDSystemSolverTotal": "PD system total",
}


@contextlib.contextmanager
def captured_fd1() -> Any:
    """IPOPT prints from C to file descriptor 1; capture it into a string."""
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 1)
        box: dict[str, str] = {}
        try:
            yield box
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
            tmp.seek(0)
            box["text"] = tmp.read().decode(errors="replace")


def ipopt_timing(text: str) -> dict[str, float]:
    """Sums IPOPT's timing-statistics lines (wall column) over every solve in ``text``."""
    out: dict[str, float] = {}
    for line in text.splitlines():
        m = re.match(r"\s*(\w+)\s*\.+:\s*([\d.]+)\s*\(sys:\s*([\d.]+)\s*wall:\s*([\d.]+)\)", line)
        if m and m.group(1) in TIMING_LINES:
            name = TIMING_LINES[m.group(1)]
            out[name] = out.get(name, 0.0) + float(m.group(2))  # CPU column
    out["factorisations"] = float(len(re.findall(r"Number of.*?Jacobian evaluations", text)))
    return out


def _with_timing(limits: SolverLimits, obj_scale: float = 1.0, prefix: str = "") -> dict[str, Any]:
    opts = _ipopt_options(limits, obj_scale, prefix)
    opts[prefix + "print_timing_statistics"] = "yes"
    return opts


_ipopt_options = casadi_backend.ipopt_options


def state_at(scenario: Any, options: AnalysisOptions, t: int) -> tuple[Any, dict[str, np.ndarray] | None, Any]:
    """The plant state, the last applied controls and the previous window's plan at step t (MPC run to t)."""
    n_p, n_c = options.horizons
    p, s0, exo = scenario.params, scenario.initial_model_state, scenario.exogenous
    if t == 0:
        return s0, None, None
    run = mpc.run_mpc(p, s0, exo.window(0, t), make_solver("casadi", options.resolved_formulation), options,
                      n_p, n_c)
    from ccong.model.simulate import simulate

    traj = simulate(p, s0, run.plan, exo.window(0, t))
    before = {name: values[-1] for name, values in run.plan.items()}
    return traj.state(t), before, None


def measure_window(scenario: Any, options: AnalysisOptions, t: int, repeats: int, profile: str) -> dict[str, Any]:
    n_p, n_c = options.horizons
    p, exo = scenario.params, scenario.exogenous
    state, before, _ = state_at(scenario, options, t)
    problem = WindowProblem(p, state, exo.window(t, min(n_p, exo.steps - t)), t, before, options)
    casadi_backend._CACHE.clear()
    solver = CasadiWindowSolver(options.resolved_formulation, profile=profile)
    limits = SolverLimits()
    c0, w0 = time.process_time(), time.perf_counter()
    casadi_backend._cached_window(p, options, problem.steps, solver.eps, solver.formulation).solver(limits, profile)
    setup = (time.process_time() - c0, time.perf_counter() - w0)
    rows: list[dict[str, float]] = []
    os.environ["CCONG_IPOPT_PRINT"] = "3"
    casadi_backend.ipopt_options = _with_timing  # type: ignore[assignment]
    for _ in range(repeats):
        casadi_backend._CACHE.clear()  # the set-up is measured apart; rebuild so each repeat is alike
        casadi_backend._cached_window(p, options, problem.steps, solver.eps, solver.formulation).solver(limits, profile)
        stats: list[dict[str, Any]] = []
        orig = casadi_backend.CasadiWindowSolver.solve

        def spy(self: Any, prob: Any, start: Any, lim: Any, orig: Any = orig, stats: Any = stats) -> Any:
            c = time.process_time()
            sol = orig(self, prob, start, lim)
            stats.append({**self._window(prob).solver(lim, self.profile).stats(), "cpu": time.process_time() - c})
            return sol

        casadi_backend.CasadiWindowSolver.solve = spy  # type: ignore[method-assign,assignment]
        try:
            with captured_fd1() as box:
                c0, w0 = time.process_time(), time.perf_counter()
                _, record = mpc._solve_window(problem, solver, None, n_c, 1, limits, 0, None, None)
                cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        finally:
            casadi_backend.CasadiWindowSolver.solve = orig  # type: ignore[method-assign]
        timing = ipopt_timing(box["text"])
        ipopt_cpu = sum(s["cpu"] for s in stats)
        evals = sum(v for s in stats for k, v in s.items() if k.startswith("t_proc_nlp_"))
        lin = timing.get("symbolic", 0) + timing.get("numeric factorisation", 0) + timing.get("back-solves", 0)
        rows.append({
            "wall_s": wall, "cpu_s": cpu, "ipopt_cpu_s": ipopt_cpu,
            "symbolic_s": timing.get("symbolic", 0.0), "numeric_s": timing.get("numeric factorisation", 0.0),
            "backsolve_s": timing.get("back-solves", 0.0), "linear_total_s": lin,
            "aug_system_s": timing.get("augmented system (linear solver and its assembly)", 0.0),
            "barrier_update_s": timing.get("barrier update (adaptive mu probing solves)", 0.0),
            "evaluations_s": evals, "ipopt_other_s": ipopt_cpu - lin - evals,
            "python_outside_ipopt_s": cpu - ipopt_cpu,
            "iterations": float(record.iterations), "starts_tried": float(record.starts_tried),
            "solves": float(len(stats)),
        })
    os.environ["CCONG_IPOPT_PRINT"] = "0"
    casadi_backend.ipopt_options = _ipopt_options  # type: ignore[assignment]
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
    med["setup_cpu_s"], med["setup_wall_s"] = setup
    med["per_iteration_linear_ms"] = 1000 * med["linear_total_s"] / max(med["iterations"], 1)
    med["per_iteration_ipopt_ms"] = 1000 * med["ipopt_cpu_s"] / max(med["iterations"], 1)
    return med


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--peak", type=float, default=5500.0)
    ap.add_argument("--congested", type=int, default=100)
    ap.add_argument("--free", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--profile", default="fast", help="solver profile (ccong.optimize.ipopt.SOLVER_PROFILES)")
    args = ap.parse_args()
    scenario = synthetic_bottleneck(args.peak, 720)
    options = AnalysisOptions()
    print(f"profile {args.profile}, threads: OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')} "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}")
    for label, t in (("congested", args.congested), ("free-flow", args.free)):
        med = measure_window(scenario, options, t, args.repeats, args.profile)
        print(f"{label} window at step {t}: " + ", ".join(f"{k} {v:.4g}" for k, v in med.items()), flush=True)


if __name__ == "__main__":
    main()
