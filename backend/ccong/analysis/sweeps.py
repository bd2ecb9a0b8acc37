"""Sweeps: many analyses of one corridor in parallel processes, over peak demand or a constraint value.

The engine side of ``ccong sweep`` and ``ccong sensitivity`` (the paper's Figures "all-scenario" and
"sensitivity"): the table of sweep columns, the options of one constraint value, and the process pool.
A job is plain data (the scenario and options as dicts), so the pool's workers import the engine alone.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

from ccong.analysis.options import AnalysisOptions
from ccong.interventions import CONTROLS
from ccong.scenario import Scenario


@dataclass(frozen=True)
class SweepColumn:
    """One column of a sweep table: a key of ``AnalysisResult.summary``."""

    key: str
    unit: str
    #: also a column of the service's sweep table (``GET /api/v1/sweeps/{id}``, ``SweepRow``)
    in_service_table: bool = False


#: the columns of every sweep table, in the order of the CLI's tables (sweep.csv, sensitivity-*.csv)
SWEEP_COLUMNS: tuple[SweepColumn, ...] = (
    SweepColumn("uncontrolled_tts_veh_h", "veh-h"),
    SweepColumn("controlled_tts_veh_h", "veh-h"),
    SweepColumn("uncontrolled_delay_veh_h", "veh-h", in_service_table=True),
    SweepColumn("controlled_delay_veh_h", "veh-h", in_service_table=True),
    SweepColumn("controllable_congestion", "fraction", in_service_table=True),
    SweepColumn("controllable_co2", "fraction"),
    SweepColumn("controllable_fuel", "fraction"),
    SweepColumn("delay_per_vehicle_min", "min", in_service_table=True),
    SweepColumn("tt_reduced_per_vehicle_min", "min", in_service_table=True),
    SweepColumn("vehicles", "veh", in_service_table=True),
    SweepColumn("windows", ""),
    SweepColumn("windows_failed", ""),
    SweepColumn("iterations_median", ""),
    SweepColumn("iterations_max", ""),
    SweepColumn("wall_s", "s"),
)
#: the summary keys of one CLI sweep row
ROW_KEYS: tuple[str, ...] = tuple(c.key for c in SWEEP_COLUMNS)
#: issue 30: each row's fidelity ("full" or "screen") and a screen's stated error (points), as a study's rows
#: carry them; after every other column of a table, so the columns before them keep their places
FIDELITY_KEYS: tuple[str, ...] = ("fidelity", "screen_error_points")
#: the summary keys of one row of the service's sweep table
SERVICE_COLUMNS: tuple[str, ...] = tuple(c.key for c in SWEEP_COLUMNS if c.in_service_table)

#: every control kind's settings (``ControlKind.settings``): the four constraints of the paper's section
#: "Operational Constraints" (speed limits, ``constraints``: bare names), then those of the other kinds
#: (``<options_key>.<field>``, e.g. ``ramp_metering.hold_steps``): CLI name -> option
CONSTRAINTS = {s.sweep: kind.option_path(s) for kind in CONTROLS.values() for s in kind.settings}


def constraint_options(
    base: AnalysisOptions,
    field: str,
    value: float,
    fixed_spatial_kmh: float | None = None,
    fixed_temporal_kmh: float | None = None,
) -> AnalysisOptions:
    """``base`` with the constraint ``field`` (a ``ConstraintOptions`` field) set to ``value``.

    A temporal sweep holds S_spat at ``fixed_spatial_kmh`` and a spatial sweep S_temp at
    ``fixed_temporal_kmh`` where ``base`` leaves them unset (panels (c) and (d) of the paper); a hold
    sweep without explicit horizons lets them follow H (Np = 2H, Nc = H). Raises ``ValidationError``
    for a contradictory setting, before any solve."""
    opts = base.model_dump()
    if "." in field:  # a setting of a kind other than speed limits: <options_key>.<field>
        group, name = field.split(".", 1)
        opts[group][name] = value
        return AnalysisOptions.model_validate(opts)
    c = opts["constraints"]
    c[field] = value  # a whole hold_steps (3.0) validates as the int 3; 2.5 is refused
    if field == "max_temporal_step_kmh" and c["max_spatial_step_kmh"] is None:
        c["max_spatial_step_kmh"] = fixed_spatial_kmh
    if field == "max_spatial_step_kmh" and c["max_temporal_step_kmh"] is None:
        c["max_temporal_step_kmh"] = fixed_temporal_kmh
    if field == "hold_steps" and base.np is None:
        opts["np"], opts["nc"] = None, None
    return AnalysisOptions.model_validate(opts)


def job(scenario: Scenario, options: AnalysisOptions, **labels: float | None) -> dict[str, Any]:
    """One analysis of a sweep as plain data; ``labels`` (``peak_demand_veh_h``, ``value``) lead its row."""
    return {"scenario": scenario.model_dump(mode="json"), "options": options.model_dump(mode="json"),
            "labels": labels}


def run_one(job: dict[str, Any]) -> dict[str, Any]:
    """Run one job of :func:`job` (in a worker process): its labels and the summary's sweep columns."""
    from ccong.analysis.engine import run_analysis

    scenario = Scenario.model_validate(job["scenario"])
    options = AnalysisOptions.model_validate(job["options"])
    summary = run_analysis(scenario, options).summary
    return {**job["labels"], **{k: summary[k] for k in ROW_KEYS}, **fidelity_of(summary)}


def fidelity_of(summary: dict[str, Any]) -> dict[str, Any]:
    """A row's :data:`FIDELITY_KEYS` from its result summary (a summary stored before issue 30 is full)."""
    return {"fidelity": summary.get("fidelity") or "full", "screen_error_points": summary.get("screen_error_points")}


def run_jobs(
    jobs: list[dict[str, Any]],
    workers: int,
    progress: Callable[[int, int, float], None] | None = None,
) -> list[dict[str, Any]]:
    """The rows of ``jobs`` run in ``workers`` processes, in the order they finish;
    ``progress(done, total, elapsed_s)`` after each."""
    rows: list[dict[str, Any]] = []
    started = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
        futures = [pool.submit(run_one, j) for j in jobs]
        for i, fut in enumerate(as_completed(futures), start=1):
            rows.append(fut.result())
            if progress is not None:
                progress(i, len(jobs), time.perf_counter() - started)
    return rows
