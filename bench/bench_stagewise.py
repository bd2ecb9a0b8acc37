"""The window NLP posed stage by stage (x_0, u_0, x_1, ..., x_K), solved by IPOPT (MUMPS, the engine's
options) and by fatrop (a Riccati recursion on the stage structure, bundled with the casadi wheel): is a
structure-exploiting solver cheaper per iteration than MUMPS on this KKT system? (issue 14, item 2)

    python bench/bench_stagewise.py [--steps 0,100,300] [--peak 5500]

For each window start (the MPC run to that step gives the plant state), one NLP (METANET's smoothed
``step`` from ``one_step_function``, the speed limits under cap-inequality with its rows, a TTS objective,
the initial state fixed by its bounds, every decision step free) is solved three times by each solver from
the uncontrolled run of the window (decisions at their upper bounds, or at a given speed). Prints status, iterations, CPU seconds of the last solve, CPU per
iteration and the objective (veh-h). fatrop's CasADi interface writes ``nlp_hess_l.casadi`` into the
working directory, so it runs in a temporary one.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ccong.analysis.options import AnalysisOptions, SolverLimits
from ccong.builtin import synthetic_bottleneck
from ccong.interventions import interventions_of
from ccong.model.simulate import simulate
from ccong.optimize.casadi_backend import one_step_function, set_blas_threads
from ccong.optimize.ipopt import ipopt_options, objective_scale
from ccong.optimize.window_controls import window_controls

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_floor import state_at  # noqa: E402

K = 40


def stagewise_window(peak: float, t_first: int, start_limit: float | None) -> dict[str, Any]:
    """The NLP of the window starting at ``t_first``, variables ordered stage by stage, with its bounds."""
    scenario = synthetic_bottleneck(peak, steps=720)
    options = AnalysisOptions()
    p, exo = scenario.params, scenario.exogenous
    state, _, _ = state_at(scenario, options, t_first)
    ex = exo.window(t_first, K)
    formulation = options.resolved_formulation
    controls = window_controls(interventions_of(options.interventions), p, options, formulation)
    f, lb_rows, ub_rows, _ = one_step_function(p, options, 1e-4, formulation, controls)
    n, r = p.n, p.n_ramps
    sizes = [c.size for c in controls]
    nu, nx = sum(sizes), 2 * n + 1 + r
    xs = [ca.SX.sym(f"x{k}", nx) for k in range(K + 1)]
    us = [ca.SX.sym(f"u{k}", nu) for k in range(K)]
    g, lbg, ubg = [], [], []
    for k in range(K):
        x = xs[k]
        decided, at = [], 0
        for s in sizes:
            decided.append(us[k][at : at + s])
            at += s
        e = ex.at(k)
        out = f(x[:n], x[n : 2 * n], x[2 * n], x[2 * n + 1 :], *decided, ca.DM.zeros(max(p.n_controlled, 0)),
                e.demand, e.rho_downstream, e.ramp_inflow, e.split_ratio, e.ramp_demand)
        g.append(xs[k + 1] - ca.vertcat(out[0], out[1], out[2], out[3]))  # gap closing: x_{k+1} - F(x_k, u_k)
        lbg.append(np.zeros(nx))
        ubg.append(np.zeros(nx))
        if out[4].numel():
            g.append(out[4])
            lbg.append(lb_rows)
            ubg.append(ub_rows)
    cost = sum(p.step_h * (ca.dot(x[:n], ca.DM(p.length_km * p.lanes)) + x[2 * n] + ca.sum1(x[2 * n + 1 :]))
               for x in xs[1:])
    z = ca.vertcat(*[v for k in range(K) for v in (xs[k], us[k])], xs[K])
    traj = simulate(p, state, None, ex)
    lo_u = np.concatenate([c.decision_bounds()[0] for c in controls])
    hi_u = np.concatenate([c.decision_bounds()[1] for c in controls])
    lbx, ubx, x0 = [], [], []
    upper = np.concatenate([np.full(n, p.rho_max), np.full(n, 250.0), np.full(1 + r, np.inf)])
    for k in range(K + 1):
        xk = np.concatenate([traj.rho[k], traj.v[k], [traj.w[k]], traj.ramp_queue[k]])
        lbx.append(xk if k == 0 else np.zeros(nx))
        ubx.append(xk if k == 0 else upper)
        x0.append(xk)
        if k < K:
            lbx.append(lo_u)
            ubx.append(hi_u)
            x0.append(hi_u.copy() if start_limit is None else np.clip(np.full(nu, start_limit), lo_u, hi_u))
    return {"nlp": {"x": z, "f": cost, "g": ca.vertcat(*g)}, "scale": objective_scale(p),
            "args": {"x0": np.concatenate(x0), "lbx": np.concatenate(lbx), "ubx": np.concatenate(ubx),
                     "lbg": np.concatenate(lbg), "ubg": np.concatenate(ubg)},
            "nx": nx, "nu": nu, "ng": len(lb_rows)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", default="0,100,300", help="first steps of the windows (comma list)")
    ap.add_argument("--peak", type=float, default=5500.0)
    ap.add_argument("--start-limits", default="max,120",
                    help="the decisions' start: max (their upper bounds) and/or a speed in km/h (comma list)")
    args = ap.parse_args()
    set_blas_threads(1)
    starts = [None if x == "max" else float(x) for x in args.start_limits.split(",")]
    for t, start in ((int(x), s) for x in args.steps.split(",") for s in starts):
        w = stagewise_window(args.peak, t, start)
        nlp, scale = w["nlp"], w["scale"]
        ipopt = ca.nlpsol("ipopt", "ipopt", nlp,
                          {**ipopt_options(SolverLimits(), scale, prefix="ipopt."), "ipopt.tol": 1e-6,
                           "print_time": False})
        here = os.getcwd()
        with tempfile.TemporaryDirectory() as tmp:
            os.chdir(tmp)
            try:
                fatrop = ca.nlpsol("fatrop", "fatrop", {**nlp, "f": nlp["f"] * scale}, {
                    "structure_detection": "manual", "N": K, "nx": [w["nx"]] * (K + 1), "nu": [w["nu"]] * K + [0],
                    "ng": [w["ng"]] * K + [0], "fatrop": {"print_level": 0, "tol": 1e-6, "max_iter": 3000},
                    "print_time": False})
            finally:
                os.chdir(here)
        print(f"window at step {t} (peak {args.peak:.0f}, K {K}, nx {w['nx']}, nu {w['nu']}, ng {w['ng']} per stage), "
              f"decisions from {'their upper bounds' if start is None else f'{start:.0f} km/h'}:")
        for name, solver, factor in (("ipopt+mumps", ipopt, 1.0), ("fatrop", fatrop, scale)):
            for _ in range(3):
                c0 = time.process_time()
                out = solver(**w["args"])
                cpu = time.process_time() - c0
            st = solver.stats()
            it = int(st["iter_count"])
            print(f"  {name:12s} {str(st.get('return_status')):16s} {it:4d} iterations  {cpu:6.3f} s CPU  "
                  f"{1000 * cpu / max(it, 1):6.2f} ms/iteration  objective {float(out['f']) / factor:.6f} veh-h")


if __name__ == "__main__":
    main()
