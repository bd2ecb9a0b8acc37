"""The figures a job stores with its result (built by the worker, below the API's priority): an analysis's, a
study day's (each figure on its own), and an ensemble day's (``ccong.jobs.ensemble_day``)."""

from __future__ import annotations

import logging
from typing import Any

from ccong.jobs import store

log = logging.getLogger("ccong.jobs")


#: the units the worker builds figures in (the dashboard's default); other units are built on request
FIGURE_UNITS = "metric"


def stored_figures(data: dict[str, Any], npz: bytes) -> dict[tuple[str, str], bytes]:
    """The analysis's figures, built here (below the API's priority) from the result as the database will
    hold it, so that they are the texts the API would build from the stored row. A figure that cannot be
    built is left out (the API builds it on request and reports its error there); the result is kept."""
    import json

    from ccong.analysis.result import AnalysisResult
    from ccong.figures import figure_texts

    try:
        stored = AnalysisResult.from_stored(json.loads(json.dumps(store.finite_json(data))), npz)
        return {(name, FIGURE_UNITS): body for name, body in figure_texts(stored, FIGURE_UNITS).items()}
    except Exception:  # noqa: BLE001 - figures are a convenience; the result must be stored regardless
        log.exception("the figures of the result could not be built; they will be built on request")
        return {}


def study_figures(data: dict[str, Any], npz: bytes) -> dict[tuple[str, str], bytes]:
    """A study day's figures, each built on its own: an uncongested day ran no MPC, so it has no speed limits
    to draw (its time-space diagram and the rest are stored)."""
    import json

    from ccong.analysis.result import AnalysisResult
    from ccong.figures import NAMES, figure_text

    stored = AnalysisResult.from_stored(json.loads(json.dumps(store.finite_json(data))), npz)
    out = {}
    for name in NAMES:
        try:
            out[(name, FIGURE_UNITS)] = figure_text(name, stored, FIGURE_UNITS)
        except Exception as e:  # noqa: BLE001 - a figure the day has no data for is left out
            log.info("study day figure %s not built: %s: %s", name, type(e).__name__, e)
    return out
