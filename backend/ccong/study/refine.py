"""Screen, then refine (issue 30, point 4): every day of a study is screened (``fidelity: "screen"``), then
the full MPC (``fidelity: "full"``, the same options otherwise) runs again on the days a rule chooses.

The rules (``--refine``, and the API's study option ``refine``; the grammar of :func:`parse_refine`):

- ``top:N``: the N days with the highest screened controllable congestion; ``top:P%`` the top P % of the
  eligible days (rounded up, at least one). Ties of screened CC go to the earlier date, then the earlier
  place in the study's list of days.
- ``threshold`` (or ``threshold:M``): the days whose screened CC lies within the screen's stated error
  (the result's ``screen_error_points``) plus a margin of M points (default :data:`REFINE_MARGIN_POINTS`) of a
  CC threshold of the decision chart (``ccong.figures.CC_THRESHOLD``, 30 %: "deploy ATM" above it, "consider
  capacity" below it). The chart's other threshold, 1 min of delay per vehicle, is of the uncontrolled model,
  which the screen does not change, so it does not select days. A day not chosen then stays on the side of
  30 % the full MPC would put it on as long as the screen's error is within the band.

Only a day whose screen ran an MPC is eligible: a failed day has nothing to refine, and an uncongested day's
CC 0 (no MPC run) is exact at either fidelity. A refined day's row is the full MPC's, with ``fidelity``
"full", ``refined`` true and ``screen_controllable_congestion`` (the screened figure, kept); the others keep
their screened row (``fidelity`` "screen", ``refined`` false).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from ccong.figures import CC_THRESHOLD
from ccong.study.days import StudyDay
from ccong.study.run import DayOutcome, StudyOptions, run_study
from ccong.study.summary import PAIR_DELAY_TOLERANCE, ReportingPeriod, day_row, summary_of_rows

#: the margin beyond the screen's stated error (points of CC): the stated error is the largest over the rows
#: measured (docs/results/screen.md), and a day of another corridor or constraint may err a little more; one
#: point keeps the band narrow (a few days of a hundred) while covering errors up to about four times the
#: largest measured
REFINE_MARGIN_POINTS = 1.0
#: the decision chart's CC thresholds (fractions) a screened day is compared with
CC_DECISION_THRESHOLDS: tuple[float, ...] = (CC_THRESHOLD,)
GRAMMAR = "top:N (N days, N >= 1), top:P% (0 < P <= 100), threshold or threshold:M (a margin of M >= 0 points)"
_TOP = re.compile(r"top:(\d+)(%?)")
_THRESHOLD = re.compile(r"threshold(?::(\d+(?:\.\d*)?|\.\d+))?")


@dataclass(frozen=True)
class RefineRule:
    """Which screened days the full MPC runs again on."""

    kind: Literal["top", "threshold"]
    #: top: how many days (``share`` False) or what per cent of the eligible days (``share`` True)
    count: float = 0.0
    share: bool = False
    #: threshold: points of CC beyond the screen's stated error
    margin_points: float = REFINE_MARGIN_POINTS

    @property
    def text(self) -> str:
        """The rule as it was given (normalised): ``top:3``, ``top:10%``, ``threshold:1``."""
        if self.kind == "top":
            return f"top:{self.count:g}{'%' if self.share else ''}"
        return f"threshold:{self.margin_points:g}"

    def describe(self, error_points: float | None) -> str:
        if self.kind == "top":
            what = f"{self.count:g} % of the screened days" if self.share else f"{self.count:g} day(s)"
            return (f"the {what} with the highest screened controllable congestion (ties: the earlier date); "
                    "uncongested and failed days are not refined")
        band = (error_points or 0.0) + self.margin_points
        thresholds = ", ".join(f"{100 * t:g} %" for t in CC_DECISION_THRESHOLDS)
        return (f"the days whose screened controllable congestion lies within {band:g} points (the screen's stated "
                f"error {error_points or 0.0:g} + a margin of {self.margin_points:g}) of the decision chart's CC "
                f"threshold {thresholds}")


def parse_refine(text: str, field: str = "refine") -> RefineRule:
    """The rule of ``text``; a ``ValueError`` naming ``field`` and the grammar when it is not one."""
    value = str(text).strip().lower()
    top = _TOP.fullmatch(value)
    if top:
        count, share = float(top.group(1)), bool(top.group(2))
        if count < 1 or (share and count > 100):
            raise ValueError(f"{field} = {text!r}: " + ("a share is 1 to 100 %" if share else "give at least 1 day")
                             + f"; the rule is one of {GRAMMAR}")
        return RefineRule("top", count=count, share=share)
    threshold = _THRESHOLD.fullmatch(value)
    if threshold:
        margin = REFINE_MARGIN_POINTS if threshold.group(1) is None else float(threshold.group(1))
        return RefineRule("threshold", margin_points=margin)
    raise ValueError(f"{field} = {text!r} is not a refine rule; give one of {GRAMMAR} (e.g. top:5 or threshold)")


def eligible(row: dict[str, Any]) -> bool:
    """A day whose screen ran an MPC (not failed, congested, with a CC)."""
    return ("failed" not in (row.get("flags") or []) and bool(row.get("congested"))
            and row.get("controllable_congestion") is not None)


def near_threshold(cc: float, error_points: float | None, margin_points: float) -> bool:
    """Whether a screened CC (fraction) lies within the error plus the margin (points) of a decision threshold."""
    band = ((error_points or 0.0) + margin_points) / 100.0
    return any(abs(cc - t) <= band + 1e-12 for t in CC_DECISION_THRESHOLDS)


def select_refined(rows: list[dict[str, Any]], rule: RefineRule, error_points: float | None) -> list[int]:
    """The indices (into ``rows``, the screened day table) of the days the full MPC runs again on, ascending."""
    candidates = [i for i, r in enumerate(rows) if eligible(r)]
    if rule.kind == "threshold":
        return [i for i in candidates
                if near_threshold(float(rows[i]["controllable_congestion"]), error_points, rule.margin_points)]
    n = math.ceil(rule.count / 100.0 * len(candidates)) if rule.share else int(rule.count)
    if rule.share and candidates:
        n = max(1, n)
    ranked = sorted(candidates, key=lambda i: (-float(rows[i]["controllable_congestion"]), str(rows[i]["date"]), i))
    return sorted(ranked[:n])


def screen_error_of(records: list[dict[str, Any] | None]) -> float | None:
    """The stated error (points) the screened days carry: the largest of their summaries' (one screen, one
    figure; None where no day says one)."""
    errors = [float(e) for r in records if r
              for e in [(r.get("summary") or {}).get("screen_error_points")] if e is not None]
    return max(errors) if errors else None


def merged_row(screened: dict[str, Any], full: dict[str, Any] | None) -> dict[str, Any]:
    """A day's row of a refined study: the full MPC's row (``refined`` true) with the screened CC kept beside
    it, or the screened row (``refined`` false) where the day was not refined (``full`` None)."""
    if full is None:
        return {**screened, "refined": False}
    return {**full, "fidelity": "full", "refined": True,
            "screen_controllable_congestion": screened.get("controllable_congestion")}


def refine_summary(rule: RefineRule, rows: list[dict[str, Any]], refined: list[int],
                   error_points: float | None) -> dict[str, Any]:
    """The study summary's ``refine``: the rule, how many days were screened and refined, and why."""
    return {"rule": rule.text, "kind": rule.kind, "description": rule.describe(error_points),
            "screened_days": len(rows), "eligible_days": sum(1 for r in rows if eligible(r)),
            "refined_days": len(refined), "refined_dates": [rows[i]["date"] for i in refined],
            "screen_error_points": error_points,
            "margin_points": rule.margin_points if rule.kind == "threshold" else None,
            "cc_thresholds": list(CC_DECISION_THRESHOLDS)}


# ---- ccong study --screen --refine RULE ----


@dataclass
class RefinedStudy:
    """A screen-then-refine study: every day's screened outcome, the full MPC's of the refined days (by their
    index in the study), the rule and the screen's stated error."""

    screened: list[DayOutcome]
    full: dict[int, DayOutcome]
    rule: RefineRule
    error_points: float | None

    def reported(self) -> list[DayOutcome]:
        """Each day's outcome as the study reports it: the full MPC's where the day was refined."""
        return [self.full.get(i, o) for i, o in enumerate(self.screened)]

    def rows(self) -> list[dict[str, Any]]:
        screened = [day_row(o) for o in self.screened]
        return [merged_row(r, day_row(self.full[i]) if i in self.full else None) for i, r in enumerate(screened)]

    def summary(self, period: ReportingPeriod | None = None,
                pair_tolerance: float = PAIR_DELAY_TOLERANCE) -> dict[str, Any]:
        screened = [day_row(o) for o in self.screened]
        refine = refine_summary(self.rule, screened, sorted(self.full), self.error_points)
        return summary_of_rows(self.rows(), period, pair_tolerance, refine)


def full_options(options: StudyOptions) -> StudyOptions:
    """The study's options at full fidelity (the rest unchanged): a refined day's content key is that of the
    same day in a study run at full fidelity, so either finds the other's result in the cache."""
    return dataclasses.replace(options, analysis=options.analysis.model_copy(update={"fidelity": "full"}))


def run_refined_study(days: list[StudyDay], options: StudyOptions, rule: RefineRule, cache: Path, workers: int = 1,
                      progress: Callable[[int, int, str], None] | None = None) -> RefinedStudy:
    """Every day screened (``options`` at fidelity screen), then the days ``rule`` chooses again at full
    fidelity, both phases on ``workers`` processes (``run_study``)."""
    if options.analysis.fidelity != "screen":
        raise ValueError("refine: the days are screened first; give fidelity screen (ccong study --screen)")
    screened = run_study(days, options, cache, workers, progress)
    error_points = screen_error_of([o.record for o in screened])
    chosen = select_refined([day_row(o) for o in screened], rule, error_points)
    if progress is not None:
        progress(len(screened), len(screened), f"screened; refining {len(chosen)} day(s) by {rule.text}")
    full = run_study([days[i] for i in chosen], full_options(options), cache, workers, progress) if chosen else []
    return RefinedStudy(screened, dict(zip(chosen, full, strict=True)), rule, error_points)
