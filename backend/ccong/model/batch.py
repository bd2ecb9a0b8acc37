"""Many runs of one corridor at once, on the exact plant: the METANET step of :mod:`ccong.model.metanet`
(written once) on arrays with one column per run, so B runs cost one run's Python work per step, not B.
The MPC judges a window's start plans this way (``ccong.optimize.mpc``), each on the exact model.

The calibration's stability check (``ccong.calibration.stability``) re-simulates the observed day under 178
single-parameter changes of a fit; one at a time that was 2.5 of a screened study day's 2.9 CPU seconds (an
I-24-like day of 352 steps), at once 0.09 s (``bench/bench_batch.py``, docs/engine.md). Each run's trajectory is the one :func:`ccong.model.simulate.simulate` gives it alone:
every operation of the step is elementwise, so a column meets the same IEEE operations as the lone run
(tests/unit/test_batch_simulation.py compares them to the last bit).

Shapes: a per-segment quantity is (n, B), a per-run one (B,); Params' per-segment fields are stacked that way
and its corridor constants (capacity, rho_max, the step, the ramps) must be the same in every run.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ccong.model.metanet import Params, State, StepExogenous, step
from ccong.model.ops import Ops
from ccong.model.simulate import Exogenous, Plan, Trajectory

#: the per-segment fields of :class:`Params`, stacked run by run
PER_SEGMENT = ("length_km", "lanes", "v_free_kmh", "rho_cr", "alpha", "tau_h", "nu_km2_h", "kappa")


class BatchOps(Ops):
    """The exact plant's operations on (segments, runs) arrays: a part of a concatenation that holds one value
    per run (a (runs,) array, or a number for all) is one row of it."""

    def __init__(self, runs: int) -> None:
        super().__init__(smooth=False)
        self.runs = runs

    def concat(self, *parts: Any) -> np.ndarray:
        rows = [np.broadcast_to(np.asarray(p, dtype=float), (self.runs,))[None, :] if np.ndim(p) < 2 else p
                for p in parts]
        return np.concatenate(rows, axis=0)


def stacked_params(runs: Sequence[Params]) -> Params:
    """One :class:`Params` for ``runs`` (of one corridor): each per-segment field (n, B)."""
    first = runs[0]
    n = first.n
    for p in runs[1:]:
        same = (p.n == n and p.capacity_veh_h_lane == first.capacity_veh_h_lane and p.rho_max == first.rho_max
                and p.step_h == first.step_h and p.v_min_kmh == first.v_min_kmh
                and p.control_first == first.control_first and p.control_last == first.control_last
                and np.array_equal(p.ramp_segment, first.ramp_segment)
                and np.array_equal(p.ramp_capacity_veh_h, first.ramp_capacity_veh_h))
        if not same:
            raise ValueError("runs simulated at once must share the corridor: its segments, capacity, rho_max, step, "
                             "speed floor, control zone and queued ramps")
    stacked = {f: np.stack([np.broadcast_to(np.asarray(getattr(p, f), dtype=float), (n,)) for p in runs], axis=1)
               for f in PER_SEGMENT}
    return first.replace(**stacked)


def simulate_runs(runs: Sequence[Params], start: State, exos: Sequence[Exogenous],
                  plans: Sequence[Plan] | None = None) -> list[Trajectory]:
    """Run each ``runs[b]`` under ``exos[b]`` (the same number of steps) from ``start`` and under ``plans[b]``
    (None: no control; the plans must control the same inputs), all at once; the trajectory of each, as
    :func:`ccong.model.simulate.simulate` gives it."""
    if len(runs) != len(exos) or not runs or (plans is not None and len(plans) != len(runs)):
        raise ValueError(f"give one exogenous series (and plan) per run ({len(runs)} runs, {len(exos)} series)")
    inputs = sorted(plans[0]) if plans else []
    if plans and any(sorted(plan) != inputs for plan in plans):
        raise ValueError("plans simulated at once must control the same inputs")
    controls = {name: np.stack([np.asarray(plan[name], dtype=float) for plan in plans], axis=-1)
                for name in inputs} if plans else {}  # (K, size, B)
    b_runs, p = len(runs), stacked_params(runs)
    k_steps, n, r = exos[0].steps, p.n, p.n_ramps
    demand = np.stack([e.demand for e in exos], axis=-1)  # (K, B)
    rho_down = np.stack([e.rho_downstream for e in exos], axis=-1)
    ramp_inflow = np.stack([e.ramp_inflow for e in exos], axis=-1)  # (K, n, B)
    split = np.stack([e.split_ratio for e in exos], axis=-1)
    ramp_demand = np.stack([e.ramp_demand for e in exos], axis=-1)  # (K, r, B)
    # run-major storage: each run's rows are contiguous, as the lone run's (its sums meet the same order)
    rho, v = np.empty((b_runs, k_steps + 1, n)), np.empty((b_runs, k_steps + 1, n))
    w, wr = np.empty((b_runs, k_steps + 1)), np.empty((b_runs, k_steps + 1, r))
    q, qo, qr = np.empty((b_runs, k_steps, n)), np.empty((b_runs, k_steps)), np.empty((b_runs, k_steps, r))
    column = np.ones(b_runs)
    state = State(np.asarray(start.rho, dtype=float)[:, None] * column, np.asarray(start.v, dtype=float)[:, None] * column,
                  float(start.w) * column, np.asarray(start.ramp_queue, dtype=float).reshape(r, 1) * column)
    rho[:, 0], v[:, 0], w[:, 0], wr[:, 0] = state.rho.T, state.v.T, state.w, state.ramp_queue.T
    ops = BatchOps(b_runs)
    for k in range(k_steps):
        exo = StepExogenous(demand[k], rho_down[k], ramp_inflow[k], split[k], ramp_demand[k])
        state, flows = step(ops, p, state, {name: values[k] for name, values in controls.items()}, exo)
        rho[:, k + 1], v[:, k + 1], w[:, k + 1] = state.rho.T, state.v.T, state.w
        q[:, k], qo[:, k] = flows.q.T, flows.q_origin
        if r:
            wr[:, k + 1], qr[:, k] = np.asarray(state.ramp_queue).T, np.asarray(flows.q_ramp).T
    return [Trajectory(rho=rho[b], v=v[b], w=w[b], q=q[b], q_origin=qo[b], ramp_queue=wr[b], q_ramp=qr[b])
            for b in range(b_runs)]
