"""The screening estimate of controllable congestion (issue 30): ``options.fidelity = "screen"``.

The screen is the same receding-horizon MPC on the same exact model with longer horizons, Np x 1.5 and
Nc = Np / 2 (Np 60, Nc 30 by default: 24 windows where the full MPC solves 144), and cheaper windows: for the
delay measure each window is the condensed NLP of :mod:`ccong.optimize.condensed` (single shooting over
100 s control blocks, the smoothed minimum at eps 1 instead of the paper's 1e-4, solved from the one start
plan that spends least: by L-BFGS-B on the compiled window function where the window has bounds only, by
IPOPT with a limited-memory Hessian under posting rules or ramp queue limits), instead of the multiple-shooting NLP with the exact Hessian that the
full MPC solves (``SCREEN_WINDOWS``; "multiple-shooting" is the screen before the condensed one, and the
screen of other measures). Its plan is applied and re-simulated on the exact model by the engine as every
plan is, so a screened controllable congestion is achievable, only possibly lower than the full MPC's; the
summary says ``fidelity``, ``screen_windows`` and carries the screen's stated error (``screen_error_points``,
the largest absolute error of the table in ``docs/results/screen.md``).

The other levers of issue 30 were measured against the full MPC (``bench/bench_screen.py``,
``docs/results/screen.md``). One is kept here because the benchmark measures it: a coarse grid
(:func:`coarse_grid`), an ordinary :class:`~ccong.scenario.Scenario` whose cells merge consecutive segments
with the same parameters and lanes (never across a change of lanes or parameters, nor across the control
zone's ends) and whose step merges ``time_factor`` steps (series averaged over them). No new equations: the
same METANET (``model/metanet.py``) runs on it, and the scenario's validator checks the CFL condition of every
cell against the coarse step; :func:`coarse_grid` only builds grids that pass it (a time factor every cell
can carry, down to 1). A coarse plan goes back to the fine grid as a cell's limit on each of its segments and
a coarse step's limit (or metering rate) held over its fine steps (:meth:`CoarseGrid.fine_plan`). Measured on
the synthetic bottleneck it is not a screen: with cells of 0.8 km the uncontrolled delay at peak 5500 is
171-188 veh-h against 615 on the 0.4 km grid (the jam at the lane drop depends on the cell length), and its MPC's
plans re-simulated on the fine grid were worse than no control.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ccong.analysis.options import AnalysisOptions
from ccong.model.metanet import RAMP_RATE, SPEED_LIMIT
from ccong.model.simulate import Plan
from ccong.optimize.window import WindowSolver
from ccong.scenario import Scenario

#: the screen's stated error of controllable congestion against the full MPC, percentage points: the largest
#: |screen - full| measured, over the 35 rows of docs/results/screen.md, table 1 (the largest there 0.92, peak
#: 6200) and the two runs of the 100 corridor-days of docs/results/portfolio.md (1.92 and 1.89, the same generated
#: I-24-like day), leaving out the one day whose full MPC lost to no control in the first run and fell back to its
#: rollout (the screen 3.26 above it there)
SCREEN_ERROR_POINTS = 1.92
#: where that figure comes from (the summary carries it beside the number)
SCREEN_ERROR_BASIS = ("largest |screen - full| CC measured (bench/bench_screen.py, bench/bench_portfolio.py): the 35 rows "
                      "of docs/results/screen.md, table 1 (29 synthetic-bottleneck peaks -0.92..+0.21 points, I-24 11/30 "
                      "-0.78, synthetic-merge VSL + RM -0.91, U_min 60 km/h +0.06, S_spat 5 km/h -0.81, S_temp 2 km/h per "
                      "step -0.17, a hold of 10 steps +0.78) and 71 generated I-24-like days in two runs of "
                      "docs/results/portfolio.md (-1.92..+0.10 and -1.89..+0.03), leaving out one day of the first "
                      "whose full MPC lost to no control (the screen 3.26 above its rollout); every plan re-simulated "
                      "on the exact model")


#: the screen's prediction horizon over the analysis's (Np 40 -> 60), and its control horizon over its own
#: prediction horizon (60 -> 30): measured on the 29 peaks against Np 40 / Nc 20 (docs/results/screen.md)
SCREEN_NP_FACTOR = 1.5
SCREEN_NC_SHARE = 0.5


def screen_horizons(options: AnalysisOptions) -> tuple[int, int]:
    """(Np, Nc) of the screen: Np x 1.5 (at least the full MPC's, which a temporal bound's ramp may raise) and
    Nc = max(Nc, that Np / 2); with a hold length H, Nc a multiple of H (a window applies whole hold blocks, as in
    the full MPC)."""
    n_p, n_c = options.paper_horizons
    n_p = min(400, max(int(round(SCREEN_NP_FACTOR * n_p)), options.horizons[0]))
    nc = max(n_c, int(SCREEN_NC_SHARE * n_p))
    hold = options.constraints.hold_steps
    if hold:
        nc = max(hold, nc // hold * hold)
    return n_p, min(nc, n_p)


#: how the screen solves its windows: "condensed" (``ccong.optimize.condensed``: single shooting over control
#: blocks, L-BFGS) or "multiple-shooting" (the full MPC's window NLP, the screen before the condensed one: the
#: baseline the benchmark measures it against). The condensed windows optimise the delay (TTS): an analysis of
#: another measure is screened by the multiple-shooting windows
SCREEN_WINDOWS = "condensed"
WINDOW_METHODS = ("condensed", "multiple-shooting")
#: the condensed windows solve from one start, the start plan that spends least on the exact model (the MPC
#: driver orders a screen's starts so). Measured with the L-BFGS-B windows (2026-12-24): one start against two,
#: I-24 11/30 68.49 % both, peaks 5100/5500/6500 -0.02/-0.39/+0.00 points, 1.5-1.7x cheaper; with IPOPT's
#: windows and the cascade's order, one start had lost 4.9 points at U_min 60 (docs/results/screen.md)
CONDENSED_STARTS = 1


def screen_windows(options: AnalysisOptions, method: str | None = None) -> str:
    """The window method a screen of these options uses."""
    chosen = method or SCREEN_WINDOWS
    if chosen not in WINDOW_METHODS:
        raise ValueError(f"screen windows = {chosen!r}; use one of {', '.join(WINDOW_METHODS)}")
    return chosen if options.measure == "tts" else "multiple-shooting"


def screen_options(options: AnalysisOptions, method: str | None = None) -> AnalysisOptions:
    """The options the screen runs: the same analysis with the screen's horizons (fidelity stays "screen"); the
    condensed windows carry the operational rules in their own NLP, so they need no relaxed start."""
    n_p, n_c = screen_horizons(options)
    update: dict[str, Any] = {"np": n_p, "nc": n_c, "fidelity": "screen"}
    if screen_windows(options, method) == "condensed":
        update["relaxed_start"] = False
        update["starts"] = max(options.starts, CONDENSED_STARTS)
    return options.model_copy(update=update)


def screen_solver(options: AnalysisOptions, method: str | None = None) -> Callable[[str], WindowSolver] | None:
    """The window solver of a screen (``options`` as :func:`screen_options` made them), by formulation; None =
    the analysis's own backend (the multiple-shooting windows)."""
    if screen_windows(options, method) != "condensed":
        return None
    from ccong.optimize.condensed import CondensedWindowSolver, block_steps_for

    block = block_steps_for(options, options.horizons[1])
    return lambda formulation: CondensedWindowSolver(block)


def prepare_screen(scenario: Scenario, options: AnalysisOptions) -> int:
    """Build the screen's window functions for every candidate MPC of an analysis of ``scenario`` (compiled
    where a C compiler is at hand, ``ccong.optimize.compiled``), before its first window; returns how many
    were built. The functions depend on the corridor's structure, not on its fitted parameters or demand,
    so a worker that prepares a corridor once screens all its days without compiling; the benchmark
    prepares each corridor apart, to report that one-off cost on its own line."""
    from ccong.analysis.candidate_plans import candidate_specs
    from ccong.optimize.window import WindowProblem

    options = options.model_copy(update={"fidelity": "screen"})
    built = 0
    for spec in candidate_specs(options):
        if not spec.interventions:
            continue
        run = screen_options(spec.options_for(options))
        make = screen_solver(run)
        if make is None:  # multiple-shooting windows: nothing to compile
            continue
        solver = make(run.resolved_formulation)
        k = min(run.horizons[0], scenario.steps)
        problem = WindowProblem(scenario.params, scenario.initial_model_state, scenario.exogenous.window(0, k), 0,
                                None, run)
        prepare = getattr(solver, "prepare", None)
        if prepare is not None:
            prepare(problem)
            built += 1
    return built


def screen_summary(options: AnalysisOptions, method: str | None = None) -> dict[str, Any]:
    """The result summary's fidelity keys: every result says which it is, a screen its stated error and how
    its windows were solved."""
    screen = options.fidelity == "screen"
    return {"fidelity": options.fidelity,
            "screen_windows": screen_windows(options, method) if screen else None,
            "screen_error_points": SCREEN_ERROR_POINTS if screen else None,
            "screen_error_basis": SCREEN_ERROR_BASIS if screen else None}

def screen_text(row: dict[str, Any]) -> str:
    """' (screen ± 0.36 points)' after a screened CC (a result summary or a study's day row), '' after a full
    one: how the report, the CLI and the figures label a screen."""
    if row.get("fidelity") != "screen":
        return ""
    error = row.get("screen_error_points")
    return " (screen)" if error is None else f" (screen ± {error:g} points)"


@dataclass(frozen=True)
class FidelityChoice:
    """One value of ``options.fidelity`` as the dashboard offers it (``GET /api/v1/meta``)."""

    key: str
    label: str
    description: str
    error_points: float | None
    error_basis: str | None


#: the choices of ``options.fidelity``, the default first
FIDELITY_CHOICES = (
    FidelityChoice("full", "Full MPC", "the MPC as set: the reference figure", None, None),
    FidelityChoice("screen", "Screen", "a faster estimate: the MPC with Np x 1.5 and Nc = Np / 2 (a sixth of the "
                   "windows), each window a condensed problem over 100 s control blocks, its plan re-simulated on "
                   "the exact model, so its CC is achievable; it differs from the full MPC's by at most the stated "
                   "error on the cases measured", SCREEN_ERROR_POINTS,
                   SCREEN_ERROR_BASIS),
)

#: the segment parameters a cell must share (a change of any of them starts a new cell)
_CELL_KEYS = ("lanes", "v_free_kmh", "rho_cr_veh_km_lane", "alpha", "tau_s", "nu_km2_h", "kappa_veh_km_lane")


@dataclass(frozen=True)
class CoarseGrid:
    """A coarse scenario and how it maps onto the fine one."""

    fine: Scenario
    coarse: Scenario
    cells: list[list[int]]  # the fine segments of each cell, in order
    time_factor: int  # fine steps per coarse step

    @property
    def space_factor(self) -> float:
        return self.fine.n_segments / self.coarse.n_segments

    def fine_plan(self, plan: Plan) -> dict[str, np.ndarray]:
        """A plan of the coarse scenario as a plan of the fine one: each coarse step's values held over its
        fine steps, each controlled cell's limit on each of its segments."""
        steps = self.fine.steps
        rows = np.arange(steps) // self.time_factor
        out: dict[str, np.ndarray] = {}
        for name, values in plan.items():
            values = np.asarray(values, dtype=float)
            held = values[rows]
            if name == SPEED_LIMIT:
                cz, czc = self.fine.control_zone, self.coarse.control_zone
                cell_of = {seg: c for c, segs in enumerate(self.cells) for seg in segs}
                cols = [cell_of[seg] - czc.first_segment for seg in range(cz.first_segment, cz.last_segment + 1)]
                held = held[:, cols]
            elif name != RAMP_RATE:
                raise ValueError(f"no mapping of the control input {name!r} to the fine grid")
            out[name] = held
        return out


def _cells(scenario: Scenario, space_factor: int) -> list[list[int]]:
    """Runs of ``space_factor`` segments, broken where the parameters change and at the control zone's ends;
    a run's remainder shorter than ``space_factor`` joins the cell before it in the same run."""
    cz = scenario.control_zone
    runs: list[list[int]] = []
    for i, seg in enumerate(scenario.segments):
        key = tuple(getattr(seg, k) for k in _CELL_KEYS)
        prev = scenario.segments[i - 1] if i else None
        if (prev is None or key != tuple(getattr(prev, k) for k in _CELL_KEYS)
                or i in (cz.first_segment, cz.last_segment + 1)):
            runs.append([])
        runs[-1].append(i)
    cells: list[list[int]] = []
    for run in runs:
        chunks = [run[j:j + space_factor] for j in range(0, len(run), space_factor)]
        if len(chunks) > 1 and len(chunks[-1]) < space_factor:
            last = chunks.pop()
            chunks[-1] = chunks[-1] + last
        cells += chunks
    return cells


def _blocks(series: Any, factor: int, steps_c: int) -> list[float]:
    """Means over blocks of ``factor`` steps (the last block padded with the last value)."""
    arr = np.asarray(series, dtype=float)
    pad = steps_c * factor - len(arr)
    if pad:
        arr = np.concatenate([arr, np.repeat(arr[-1:], pad)])
    return arr.reshape(steps_c, factor).mean(axis=1).tolist()


def _cfl_ok(scenario: Scenario, cells: list[list[int]], step_s: float) -> bool:
    step_h = step_s / 3600.0
    return all(sum(scenario.segments[i].length_km for i in cell) / step_h >= scenario.segments[cell[0]].v_free_kmh - 1e-9
               for cell in cells)


def coarse_grid(scenario: Scenario, space_factor: int = 2, time_factor: int = 2) -> CoarseGrid:
    """The scenario on cells of about ``space_factor`` segments and steps of ``time_factor`` steps. The time
    factor is lowered until every cell meets the CFL condition (1 always does, as the fine grid does)."""
    cells = _cells(scenario, max(1, space_factor))
    f = max(1, time_factor)
    while f > 1 and not _cfl_ok(scenario, cells, f * scenario.step_s):
        f -= 1
    steps_c = -(-scenario.steps // f)
    a = scenario.arrays
    cell_of = {seg: c for c, segs in enumerate(cells) for seg in segs}
    segments = []
    rho0, v0 = [], []
    for cell in cells:
        seg = scenario.segments[cell[0]].model_dump()
        seg["length_km"] = float(sum(scenario.segments[i].length_km for i in cell))
        segments.append(seg)
        length = a.length_km[cell]
        veh = a.rho0[cell] * length
        rho0.append(float(veh.sum() / length.sum()))
        v0.append(float((veh * a.v0[cell]).sum() / veh.sum()) if veh.sum() > 0 else float(a.v0[cell].mean()))
    on_ramps = [{**r.model_dump(), "segment": cell_of[r.segment],
                 "inflow_veh_h": _blocks(r.inflow_veh_h, f, steps_c)} for r in scenario.on_ramps]
    off: dict[int, np.ndarray] = {}
    for r in scenario.off_ramps:  # two exits in one cell: the cell's outflow leaves by either
        stay = 1.0 - np.asarray(_blocks(r.split_ratio, f, steps_c))
        off[cell_of[r.segment]] = 1.0 - (1.0 - off.get(cell_of[r.segment], np.zeros(steps_c))) * stay
    cz = scenario.control_zone
    data = {
        **scenario.model_dump(),
        "name": f"{scenario.name} (screen grid {len(cells)} cells x {f * scenario.step_s:g} s)",
        "segments": segments,
        "step_s": f * scenario.step_s,
        "steps": steps_c,
        "demand_veh_h": _blocks(scenario.demand_veh_h, f, steps_c),
        "downstream": scenario.downstream if scenario.downstream == "free" else _blocks(scenario.downstream, f, steps_c),
        "on_ramps": on_ramps,
        "off_ramps": [{"segment": c, "split_ratio": s.tolist()} for c, s in sorted(off.items())],
        "control_zone": {"first_segment": cell_of[cz.first_segment], "last_segment": cell_of[cz.last_segment]},
        "initial_state": {"density_veh_km_lane": rho0, "speed_kmh": v0, "queue_veh": float(a.w0)},
    }
    return CoarseGrid(fine=scenario, coarse=Scenario.model_validate(data), cells=cells, time_factor=f)
