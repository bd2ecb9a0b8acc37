"""Figures from stored results (never recomputed): plotly figure JSON built by ``ccong.figures``.

Figures are served as the JSON text plotly writes (``FigureJson``), never as a dict that FastAPI would walk
and encode again: a 720-step time-space figure is tens of thousands of numbers. A succeeded analysis never
changes, so its figure text is cached per (analysis, name, units). The worker stores the metric ones with
the result (``jobs.figures.stored_figures``), so a reader waits for a build only in other units. The
decision chart is cached per (agency, units) until the agency's set of succeeded analyses changes
(``Repo.finished_version``)."""

from __future__ import annotations

import hashlib
import threading
from typing import Any

from starlette.responses import Response

from ccong.analysis.result import AnalysisResult
from ccong.api.http.caching import BytesCache
from ccong.api.http.errors import ApiError, not_found
from ccong.db.models import Analysis, AnalysisStatus, Sweep
from ccong.db.repo import Repo

ANALYSIS_FIGURES = ("time-space", "speed-limits", "control-fields", "ramp-queues")
SWEEP_FIGURES = ("delay-bars",)
#: figure texts per (kind, analysis or agency, name or version, units)
_FIGURES = BytesCache(256)


class FigureJson(Response):
    """A plotly figure's JSON text as the answer (``application/json``)."""

    media_type = "application/json"


def analysis_figure(repo: Repo, a: Analysis, name: str, units: str) -> bytes:
    if name in SWEEP_FIGURES:
        if a.sweep_id is None:
            raise ApiError(404, f"'{name}' is a figure of a sweep and analysis '{a.id}' is not part of one; "
                           f"the figures of an analysis are {', '.join(ANALYSIS_FIGURES)}", "name")
        sweep = repo.get_sweep(a.sweep_id)
        if sweep is None:
            raise not_found("sweep", a.sweep_id)
        return sweep_figure(repo, sweep, name, units)
    if name not in ANALYSIS_FIGURES:
        raise ApiError(404, f"no figure '{name}'; the figures of an analysis are {', '.join(ANALYSIS_FIGURES)}"
                       f" (and {', '.join(SWEEP_FIGURES)} for an analysis of a sweep)", "name")
    if a.status != AnalysisStatus.SUCCEEDED:
        raise ApiError(409, not_ready_message(a), "analysis_id")
    return _FIGURES.get_or_build(("analysis", a.id, name, units), lambda: _build_analysis_figure(repo, a, name, units))


def _build_analysis_figure(repo: Repo, a: Analysis, name: str, units: str) -> bytes:
    prebuilt = repo.get_figure(a.id, name, units)  # the worker's (jobs.figures.stored_figures)
    if prebuilt is not None:
        return prebuilt
    stored = repo.get_result(a.id)
    if stored is None:
        raise ApiError(409, f"analysis '{a.id}' has no stored result; resubmit it", "analysis_id")
    from ccong.api.http.offload import run_in_process

    return run_in_process(figure_json, name, stored.data, stored.fields_npz, units, lane="figures")


def figure_json(name: str, data: dict[str, Any], fields_npz: bytes, units: str) -> bytes:
    """One figure of a stored result as JSON text (run in the parsing process: see ``api.offload``)."""
    import ccong.figures as figures

    return figures.figure_text(name, AnalysisResult.from_stored(data, fields_npz), units)


def not_ready_message(a: Analysis) -> str:
    """Why an analysis has no figures, and what to do: wait only while it can still succeed."""
    status = str(a.status)
    if status in ("queued", "running"):
        return (f"analysis '{a.id}' is {status}; its figures exist once it has succeeded: poll "
                f"GET /api/v1/analyses/{a.id} until its status is succeeded")
    if status == "cancelled":
        return (f"analysis '{a.id}' was cancelled, so it has no result and never will; submit it again "
                "(POST /api/v1/analyses) for figures")
    return (f"analysis '{a.id}' failed ({a.error or 'no reason recorded'}), so it has no figures; fix the cause "
            "and submit it again (POST /api/v1/analyses)")


def sweep_figure(repo: Repo, sweep: Sweep, name: str, units: str) -> bytes:
    if name not in SWEEP_FIGURES:
        raise ApiError(404, f"no figure '{name}' for a sweep; the figures of a sweep are {', '.join(SWEEP_FIGURES)}"
                       f"; per-analysis figures ({', '.join(ANALYSIS_FIGURES)}) are under /analyses/{{id}}/figures",
                       "name")
    import ccong.figures as figures
    from ccong.api.services.sweeps import sweep_out

    table = sweep_out(repo, sweep).table
    rows = [r.model_dump() | {"parameter": sweep.parameter} for r in table if r.status == AnalysisStatus.SUCCEEDED]
    if sweep.parameter == "peak_demand_veh_h":
        return figures.as_text(figures.delay_bars(rows, units))
    return figures.as_text(figures.delay_bars(rows, units, x_key="value", parameter=sweep.parameter))


#: each agency's decision-chart points by analysis id: a succeeded analysis's point never changes, so a
#: rebuild reads the summaries of the analyses that ended since the last one only (None: not drawable)
_POINTS: dict[str, dict[str, dict[str, Any] | None]] = {}
_POINTS_LOCK = threading.Lock()


def decision_point(a: Analysis, summary: dict[str, Any], corridor: str | None = None) -> dict[str, Any] | None:
    """An analysis's point; ``corridor``: the corridor of the study it is a day of (the chart groups a
    study's days by corridor)."""
    if summary.get("delay_per_vehicle_min") is None or summary.get("controllable_congestion") is None:
        return None
    return {
        "group": f"study days: {corridor}" if corridor is not None else None,
        "id": a.id,
        "label": a.label,
        "sweep_id": a.sweep_id,
        "delay_per_vehicle_min": summary.get("delay_per_vehicle_min"),
        "controllable_congestion": summary.get("controllable_congestion"),
        "controllers": summary.get("controllers"),  # issue 12: what deployable controllers realize
        # issue 29: a study day fitted K times: its CC's range over the kept fits, drawn as an error bar
        "controllable_congestion_range": summary.get("controllable_congestion_range"),
        # issue 30: a screening estimate is drawn as an open marker with its stated error as an error bar
        "fidelity": summary.get("fidelity"),
        "screen_error_points": summary.get("screen_error_points"),
        "interventions": summary.get("interventions"),  # issue 13: the chart groups by these two
        "measure": summary.get("measure"),
    }


def decision_points(repo: Repo) -> list[dict[str, Any]]:
    """The points of the agency's succeeded analyses, oldest first. Their ids are read every time (a
    deleted analysis leaves the chart at once); the summaries only of those not seen before."""
    ids = repo.succeeded_ids()
    with _POINTS_LOCK:
        known = dict(_POINTS.get(repo.agency_id, {}))
    missing = [i for i in ids if i not in known]
    if missing:
        studies = repo.study_day_corridors(missing)
        known.update((a.id, decision_point(a, summary, studies.get(a.id)))
                     for a, summary in repo.finished_with_summary(among=missing))
    current = {i: known[i] for i in ids if i in known}
    with _POINTS_LOCK:
        _POINTS[repo.agency_id] = current
    return [p for p in _refined_once(repo, current).values() if p is not None]


def _refined_once(repo: Repo, points: dict[str, dict[str, Any] | None]) -> dict[str, dict[str, Any] | None]:
    """Screen, then refine (issue 30): a refined study day is one point, its full MPC's, whose hover names the
    screened CC; its screen's point is left out once the full one is drawn (until then the screen stands). Read
    each time: the cached points themselves never change."""
    out = dict(points)
    for screen_id, full_id in repo.refined_days([i for i, p in points.items() if p is not None]).items():
        screen, full = points.get(screen_id), points.get(full_id)
        if screen is None or full is None or screen_id == full_id:
            continue
        out[full_id] = {**full, "screen_controllable_congestion": screen["controllable_congestion"],
                        "refined_screen_error_points": screen.get("screen_error_points")}
        out[screen_id] = None
    return out


def decision_chart_tag(repo: Repo, units: str) -> tuple[tuple[str, ...], str]:
    """The chart's cache key and ETag: both move whenever the agency's succeeded analyses change."""
    key = ("decision-chart", repo.agency_id, units, *repo.finished_version())
    return key, '"' + hashlib.sha256("|".join(key).encode()).hexdigest()[:32] + '"'


def decision_chart(repo: Repo, units: str, key: tuple[str, ...]) -> bytes:
    """The agency's decision chart under ``key`` (:func:`decision_chart_tag`), rebuilt only when its succeeded
    analyses changed (one finished, one deleted): every reader of the dashboard's home page asks for it."""
    import ccong.figures as figures

    return _FIGURES.get_or_build(key, lambda: figures.as_text(figures.decision_chart(decision_points(repo), units)))
