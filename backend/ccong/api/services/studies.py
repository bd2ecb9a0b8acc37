"""What the study routes do apart from HTTP (issue 28): a study's days become analyses whose job is the
study's per-day engine call (``ccong.study.run.compute_day``, run by ``ccong.jobs.runner``), a day already
computed under the same content key (the same fields, parameters, options and engine) is linked instead of
computed again; a study's rows are shaped into its day table, summary and report (``ccong.study.summary``
and ``ccong.study.report``, the same as ``ccong study``)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from datetime import date
from typing import Any

from ccong.api.http.errors import ApiError, not_found
from ccong.api.schemas.common import ProgressOut
from ccong.api.schemas.studies import StudyDayOut, StudyMemberOut, StudyOptionsIn, StudyOut
from ccong.api.services import deletion
from ccong.api.services.analyses import enqueue_committed
from ccong.api.services.limits import check_options, check_segments
from ccong.api.services.quota import check_active
from ccong.api.services.study_upload import UploadedDay
from ccong.db.models import TERMINAL, Analysis, AnalysisStatus, Corridor, Study, StudyDayRow, utcnow
from ccong.db.repo import Repo
from ccong.jobs import ensemble_day
from ccong.jobs.queue import JobQueue
from ccong.settings import Settings
from ccong.study.days import WEEKDAYS
from ccong.study.refine import merged_row, parse_refine, refine_summary, screen_error_of
from ccong.study.run import (
    FIT_TTS_ERROR_BAR,
    NO_CONGESTION_DELAY_MIN_PER_VEH,
    StudyOptions,
    content_key_of,
    observed_bytes,
)
from ccong.study.summary import row_of, summary_of_rows
from ccong.webhooks.delivery import PENDING

SOURCE = "study-day"
#: ``Study.refine_state``: waiting for every day's screen; the refined days' analyses made; cancelled while
#: screening (nothing is refined)
SCREENING, REFINING, NOT_REFINED = "screening", "refining", "cancelled"


def study_options(settings: Settings, body: StudyOptionsIn) -> StudyOptions:
    """The study's options within the service's limits (horizons, budgets)."""
    analysis = check_options(settings, body.analysis, "options.analysis")
    if body.refine is not None and analysis.fidelity != "screen":
        raise ApiError(422, f"options.refine: '{body.refine}' screens every day first, then runs the full MPC on the "
                       "days it chooses; give options.analysis.fidelity \"screen\" with it, or leave refine out",
                       "options.refine")
    return StudyOptions(
        analysis=analysis, ramp_capacity_veh_h=body.ramp_capacity_veh_h, ensemble=body.ensemble,
        fit_tts_error_bar=FIT_TTS_ERROR_BAR if body.fit_tts_error_bar is None else body.fit_tts_error_bar,
        no_congestion_delay_min=(NO_CONGESTION_DELAY_MIN_PER_VEH if body.no_congestion_delay_min is None
                                 else body.no_congestion_delay_min))


def geometry_of(days: list[UploadedDay]) -> dict[str, Any]:
    o = days[0].day.observed
    return {"cells": int(o.cells), "segments": int(o.cells) - 2, "cell_km": float(o.cell_km),
            "step_s": float(o.step_s), "lanes": [float(x) for x in o.lanes],
            "on_ramp_cells": [int(i) for i, x in enumerate(o.on_ramp) if x],
            "off_ramp_cells": [int(i) for i, x in enumerate(o.off_ramp) if x]}


def check_on_corridor(corridor: Corridor, days: list[UploadedDay]) -> None:
    """Every day on the stored corridor: as many segments (the fields' cells less the two boundary cells),
    their lengths, lanes and the step."""
    segments = corridor.definition["segments"]
    step = float(corridor.definition.get("step_s", 10.0))
    for u in days:
        o, label = u.day.observed, u.day.name
        if o.cells - 2 != len(segments):
            raise ApiError(422, f"day {label}: cells: {o.cells - 2} segments (cells between the boundary cells) but "
                           f"corridor '{corridor.name}' has {len(segments)}. Fix: give days of this corridor, or "
                           "study them without corridor_id", f"{u.field}.cells")
        if abs(o.step_s - step) > 1e-9:
            raise ApiError(422, f"day {label}: step_s: {o.step_s:g} s but corridor '{corridor.name}' has {step:g} s. "
                           "Fix: build the day's fields at the corridor's step", f"{u.field}.step_s")
        for i, seg in enumerate(segments):
            lanes = float(o.lanes[i + 1])
            if abs(lanes - float(seg.get("lanes", lanes))) > 0.01:
                raise ApiError(422, f"day {label}: lane_mapping: segment {i} has {lanes:g} lanes but corridor "
                               f"'{corridor.name}' has {seg['lanes']:g}. Fix: give days of this corridor",
                               f"{u.field}.lane_mapping")
            if abs(float(seg.get("length_km", o.cell_km)) - o.cell_km) > 1e-6:
                raise ApiError(422, f"day {label}: cell_km: {o.cell_km:g} km cells but corridor '{corridor.name}''s "
                               f"segment {i} is {seg['length_km']:g} km. Fix: build the fields on the corridor's "
                               "segments", f"{u.field}.cell_km")


def _pending_scenario(steps: int, step_s: float, name: str) -> dict[str, Any]:
    """The scenario row of a day until its job stored the scenario it ran (calibrated: unknown before)."""
    return {"name": name, "pending": "the scenario is the day's calibrated model, stored when its job ends",
            "steps": int(steps) - 1, "step_s": float(step_s), "segments": []}


def new_day_analysis(repo: Repo, settings: Settings, label: str, steps: int, step_s: float, corridor_id: str | None,
                     key: str, observed_npz: bytes, params: bytes | None, options: StudyOptions) -> Analysis:
    """A study day's analysis, its pending scenario and its job's inputs (not yet committed nor sent)."""
    scenario = repo.add_scenario(label[:200], SOURCE, _pending_scenario(steps, step_s, label), corridor_id)
    a = repo.add_analysis(scenario.id, options.analysis.model_dump(mode="json"), label[:300], settings.max_attempts)
    repo.add_study_input(a.id, key, observed_npz, params, options.as_dict())
    return a


def day_label(study_name: str, u: UploadedDay) -> str:
    return f"{study_name} {u.day.label}" + (" (synthetic)" if u.day.synthetic else "")


def create(repo: Repo, settings: Settings, queue: JobQueue, days: list[UploadedDay], body: StudyOptionsIn,
           name: str | None, corridor_id: str | None, callback_url: str | None) -> tuple[Study, dict[str, str]]:
    """The study, its days' analyses (the new ones) and their inputs in one transaction, then the jobs
    sent; a day computed before under the same content key is linked, not computed again."""
    corridor = None
    if corridor_id is not None:
        corridor = repo.get_corridor(corridor_id)
        if corridor is None:
            raise not_found("corridor", corridor_id)
        check_on_corridor(corridor, days)
    options = study_options(settings, body)
    for u in days:
        check_segments(settings, u.day.observed.cells - 2, f"{u.field}.cells")
        if u.day.observed.steps - 1 > settings.max_steps:
            raise ApiError(422, f"day {u.day.name}: steps: {u.day.observed.steps - 1} steps; the limit is "
                           f"{settings.max_steps} (CCONG_MAX_STEPS)", f"{u.field}.steps")
    keys = [content_key_of(u.day.observed, u.params, options) for u in days]
    found = [repo.reusable_day(k) for k in keys]
    # a day of an ensemble is its own analysis and one per member (each a job)
    per_day = 1 + (options.ensemble if options.ensemble > 1 else 0)
    quota = check_active(repo, settings, per_day * sum(1 for f in found if f is None))
    # again under the agency's lock (check_active holds it until the commit): a study of the same new day
    # submitted meanwhile has committed its analysis, which this one then links to instead of a second
    found = [repo.reusable_day(k) for k in keys]
    study_name = name or f"study of {len(days)} day(s) from {days[0].day.label}"
    stored = {**options.as_dict(), **({"refine": body.refine} if body.refine is not None else {})}
    study = repo.add_study(study_name, corridor_id, stored, geometry_of(days))
    if body.refine is not None:
        study.refine_state = SCREENING
    if callback_url is not None:

        study.callback_url, study.webhook_state = callback_url, PENDING
    new: list[Analysis] = []
    for u, key, reused in zip(days, keys, found, strict=True):
        if reused is None:
            o = u.day.observed
            label = day_label(study_name, u)
            npz = observed_bytes(o)
            a = new_day_analysis(repo, settings, label, o.steps, o.step_s, corridor_id, key, npz, u.params, options)
            new.extend(_add_members(repo, settings, a, key, npz, options, label) if options.ensemble > 1 else [a])
            analysis_id = a.id
        else:
            analysis_id = reused.id
        repo.add_study_day(study.id, analysis_id, u.day.label, u.day.source, u.day.synthetic, reused is not None)
    enqueue_committed(repo, queue, new)
    return study, quota


def _add_members(repo: Repo, settings: Settings, day: Analysis, key: str, npz: bytes, options: StudyOptions,
                 label: str) -> list[Analysis]:
    """The day's ensemble as ``options.ensemble`` member analyses, one job each (``ccong.study.run.
    compute_member``), on the day's scenario (deleted with it); the day itself runs no job: it is running
    until its last member has ended (``ccong.jobs.ensemble_day``). Returns the members, to be sent."""
    members = []
    for i in range(options.ensemble):
        m = repo.add_analysis(day.scenario_id, options.analysis.model_dump(mode="json"),
                              f"{label} ensemble member {i}"[:300], settings.max_attempts)
        # the member's own key: a member is never found as a day computed before
        repo.add_study_input(m.id, f"{key}-member-{i:02d}", npz, None, {**options.as_dict(), "ensemble_member": i})
        repo.add_study_member(day.id, i, m.id)
        members.append(m)
    now = utcnow()
    day.status, day.worker, day.started_at, day.enqueued_at = (AnalysisStatus.RUNNING,
                                                               f"ensemble of {options.ensemble} member jobs", now, None)
    repo.s.flush()
    return members


def _end_days_without_running_members(repo: Repo, days: list[Analysis]) -> None:
    """After a cancel: each ensemble day whose members have all ended now ends (cancelled, or failed when no
    member was kept); a day whose members all succeeded meanwhile is left to the workers to combine."""
    for a in days:
        ensemble_day.finish_day_in(repo.s, a.id, combine=False)
    repo.s.flush()


# ---- reading a study ----


def day_status(a: Analysis) -> str:
    if a.status == AnalysisStatus.RUNNING and a.windows_total is None:
        return "calibrating"
    return str(a.status)


def status_of(counts: dict[str, int]) -> str:
    total = sum(counts.values())
    if counts.get(AnalysisStatus.QUEUED, 0) == total:
        return "queued"
    if counts.get(AnalysisStatus.QUEUED, 0) or counts.get(AnalysisStatus.RUNNING, 0):
        return "running"
    for s in TERMINAL:
        if counts.get(s, 0) == total:
            return str(s)
    return "partial"


@dataclass
class StudyView:
    """A study read once: its days with their analyses, records and summaries (and, screened then refined,
    the refined days' full-fidelity analyses by date)."""

    study: Study
    days: list[tuple[StudyDayRow, Analysis]]
    records: dict[str, dict[str, Any] | None]
    refined: dict[str, Analysis] = field(default_factory=dict)
    #: each ensemble day's member analyses, by member
    members: dict[str, list[Analysis]] = field(default_factory=dict)

    @property
    def analyses(self) -> list[Analysis]:
        """Every analysis of the study: each day's (its screen, in a refined study) and the refined days'."""
        return [a for _, a in self.days] + list(self.refined.values())

    @property
    def ended(self) -> bool:
        return self.study.refine_state != SCREENING and all(a.status in TERMINAL for a in self.analyses)

    def _row(self, d: StudyDayRow, a: Analysis) -> dict[str, Any]:
        record = self.records.get(a.id) if a.status == AnalysisStatus.SUCCEEDED else None
        error = a.error if a.status != AnalysisStatus.SUCCEEDED else None
        if record is None and error is None:
            error = f"the day's analysis is {a.status}"
        return row_of(d.date, WEEKDAYS[date.fromisoformat(d.date).weekday()], d.synthetic, d.source, record,
                      reused=d.reused, wall_s=float((record or {}).get("wall_s") or 0.0), error=error)

    def screened_rows(self) -> list[dict[str, Any]]:
        """The day table of each day's own analysis (a refined study's screen)."""
        return [self._row(d, a) for d, a in self.days]

    def rows(self) -> list[dict[str, Any]]:
        """The day table (``ccong.study.summary.row_of``): a day that did not succeed is a failed row; a refined
        day's row is its full analysis's, with the screened CC beside it (``ccong.study.refine.merged_row``)."""
        rows = self.screened_rows()
        if self.study.refine_state is None:
            return rows
        return [merged_row(r, self._row(d, self.refined[d.date]) if d.date in self.refined else None)
                for r, (d, _) in zip(rows, self.days, strict=True)]

    def screen_error_points(self) -> float | None:
        return screen_error_of([self.records.get(a.id) for _, a in self.days])

    def summary(self) -> dict[str, Any]:
        refine = None
        rule = self.study.options.get("refine")
        if self.study.refine_state is not None and rule:
            refined = [i for i, (d, _) in enumerate(self.days) if d.date in self.refined]
            refine = refine_summary(parse_refine(rule), self.screened_rows(), refined, self.screen_error_points())
            refine["state"] = self.study.refine_state
        return summary_of_rows(self.rows(), refine=refine)


def view(repo: Repo, study_id: str) -> StudyView:
    study = repo.get_study(study_id)
    if study is None:
        raise not_found("study", study_id)
    return view_of(repo, study)


def view_of(repo: Repo, study: Study) -> StudyView:
    """The view of a study row already read (a list's, which must not answer 404 for a study deleted
    between the list's query and this one)."""
    days = list(repo.study_days(study.id))
    refined = repo.study_refined(study.id) if study.refine_state is not None else {}
    ids = [a.id for _, a in days] + [a.id for a in refined.values()]
    return StudyView(study, days, repo.study_records(ids), refined, repo.study_members(ids))


def etag(v: StudyView, *parts: str) -> str | None:
    """The ETag of a study whose days have all ended (None while one can change)."""
    if not v.ended:
        return None
    items = [v.study.id, *parts] + [f"{a.id}:{a.status}:{a.finished_at.isoformat() if a.finished_at else ''}"
                                     for a in v.analyses]
    return '"' + hashlib.sha256("|".join(items).encode()).hexdigest()[:32] + '"'


def study_out(v: StudyView) -> StudyOut:
    counts: dict[str, int] = {}
    days = []
    for d, a in v.days:
        counts[a.status] = counts.get(a.status, 0) + 1
        days.append(StudyDayOut(
            date=d.date, weekday=WEEKDAYS[date.fromisoformat(d.date).weekday()], source=d.source,
            synthetic=d.synthetic, analysis_id=a.id, url=f"/api/v1/analyses/{a.id}", status=day_status(a),  # type: ignore[arg-type]
            progress=ProgressOut(windows_done=a.windows_done, windows_total=a.windows_total, elapsed_s=a.elapsed_s,
                                 eta_s=a.eta_s),
            reused=d.reused, error=a.error if a.status != AnalysisStatus.SUCCEEDED else None, attempts=a.attempts,
            refined_analysis_id=v.refined[d.date].id if d.date in v.refined else None,
            refined_status=day_status(v.refined[d.date]) if d.date in v.refined else None,  # type: ignore[arg-type]
            members=[StudyMemberOut(member=i, analysis_id=m.id, url=f"/api/v1/analyses/{m.id}",
                                    status=day_status(m), attempts=m.attempts,  # type: ignore[arg-type]
                                    error=m.error if m.status != AnalysisStatus.SUCCEEDED else None)
                     for i, m in enumerate(v.members.get(a.id, []))]))
    summary = json.loads(json.dumps(v.summary(), default=float)) if v.ended else None
    status = status_of(counts)
    if not v.ended and status not in ("queued", "running"):  # every screen ended: the refined days run next
        status = "running"
    return StudyOut(id=v.study.id, name=v.study.name, corridor_id=v.study.corridor_id, options=v.study.options,
                    geometry=v.study.geometry, status=status, counts=counts, days=days,  # type: ignore[arg-type]
                    table=summary["days"] if summary else None,
                    summary={k: val for k, val in summary.items() if k != "days"} if summary else None,
                    synthetic_days=sum(1 for d, _ in v.days if d.synthetic), created_at=v.study.created_at,
                    refine_waiting=v.study.refine_note if not v.ended and v.study.refine_state == SCREENING else None)


# ---- cancel, retry, delete ----


def own_analyses(repo: Repo, v: StudyView) -> list[Analysis]:
    """The study's analyses no other study links to (a day reused by another study stays with it)."""
    return [a for a in v.analyses if repo.studies_of_analysis(a.id) == [v.study.id]]


def _cancel_members(repo: Repo, days: list[Analysis]) -> None:
    """Cancel the ensemble members of ``days`` (queued ones at once, running ones at their next window or
    after their fit), then end each day whose members have all ended."""
    members = repo.study_members([a.id for a in days])
    deletion.cancel_all(repo, [m for ms in members.values() for m in ms])
    _end_days_without_running_members(repo, [a for a in days if a.id in members])
    for a in days:
        repo.s.refresh(a)


def cancel(repo: Repo, study_id: str) -> None:
    v = view(repo, study_id)
    if v.ended:
        raise ApiError(409, f"every day of study '{study_id}' has ended; there is nothing to cancel", "study_id")
    own = own_analyses(repo, v)
    deletion.cancel_all(repo, own)
    _cancel_members(repo, own)
    if v.study.refine_state == SCREENING:  # cancelled before its refinement: no day is refined
        v.study.refine_state = NOT_REFINED
    repo.s.commit()


def retry_day(repo: Repo, settings: Settings, queue: JobQueue, study_id: str, day: str) -> dict[str, str]:
    """The day's analysis queued again (a failed or cancelled day), alone; its jobs count against the agency's
    quota as a submission's do (429 with Retry-After when they do not fit). Returns the quota's headers."""
    v = view(repo, study_id)
    match = [a for d, a in v.days if d.date == day]
    if not match:
        dates = ", ".join(d.date for d, _ in v.days)
        raise ApiError(404, f"study '{study_id}' has no day {day} (its days: {dates})", "date")
    a = match[0]
    refined = v.refined.get(day)
    if refined is not None and refined.status in (AnalysisStatus.FAILED, AnalysisStatus.CANCELLED):
        a = refined  # the day's full-fidelity analysis is what failed (its screen succeeded)
    if a.status not in (AnalysisStatus.FAILED, AnalysisStatus.CANCELLED):
        raise ApiError(409, f"day {day} of study '{study_id}' is {a.status}; only a failed or cancelled day is "
                       "retried", "date")
    members = repo.study_members([a.id]).get(a.id, [])
    ended = (AnalysisStatus.FAILED, AnalysisStatus.CANCELLED)
    quota = check_active(repo, settings, sum(1 for m in members if m.status in ended) if members else 1)
    if not repo.retry_analysis(a.id):
        raise ApiError(409, f"day {day} of study '{study_id}' changed meanwhile; read the study again", "date")
    again = []
    for m in members:  # the members that ended without a result run again
        if m.status in ended and repo.retry_analysis(m.id):
            again.append(m)
    if members:  # an ensemble day: its failed or cancelled members run again, the others' results stand
        repo.s.refresh(a)
        a.status, a.started_at, a.enqueued_at = AnalysisStatus.RUNNING, utcnow(), None
        repo.s.flush()
    if v.study.callback_url is not None:
        v.study.webhook_state = PENDING  # the study ends again: its webhook is sent again
    # an ensemble day none of whose members is to run again (a cancel came after they all succeeded) is
    # combined by the next reaper pass (ccong.jobs.ensemble_day.finish_ready_days)
    enqueue_committed(repo, queue, again if members else [a])
    return quota


def delete(repo: Repo, study_id: str) -> None:
    """The study, with its days' analyses, results and scenarios that no other study links to (running
    ones: cancelled first, 409 with Retry-After until they stop)."""
    v = view(repo, study_id)
    own = own_analyses(repo, v)
    scenario_ids = {a.scenario_id for a in own}  # an ensemble's members share their day's scenario
    _cancel_members(repo, own)
    members = [m for ms in repo.study_members([a.id for a in own]).values() for m in ms]
    deletion.delete_after_cancel(repo, v.study, "study", study_id, own + members)
    for scenario_id in scenario_ids:
        scenario = repo.get_scenario(scenario_id)
        if scenario is not None and scenario.source == SOURCE:
            repo.delete(scenario)  # cascades its analysis, result and inputs
    repo.s.commit()


# ---- the report and its figures ----


def _ended_view(repo: Repo, study_id: str) -> StudyView:
    v = view(repo, study_id)
    if not v.ended:
        left = sum(1 for _, a in v.days if a.status not in TERMINAL)
        raise ApiError(409, f"study '{study_id}' has {left} day(s) still queued or running; its report is made once "
                       "every day has ended (GET the study for their progress)", "study_id",
                       {"Retry-After": "5"})
    return v


def pair_figures(repo: Repo, v: StudyView, summary: dict[str, Any], units: str) -> list[Any]:
    """The pair's time-space diagrams (observed, without control, with control), as ``ccong study``'s."""
    from ccong import figures
    from ccong.analysis.result import AnalysisResult
    from ccong.analysis.screen import screen_text

    pair = summary.get("pair")
    if not pair:
        return []
    by_date = {d.date: (d, a) for d, a in v.days}
    out = []
    for day in pair["dates"]:
        d, a = by_date[day]
        # a refined day's pair CC is its full MPC's (the day table's row): its diagrams are that analysis's too
        refined = v.refined.get(day)
        row = repo.get_result(refined.id if refined is not None and refined.status == AnalysisStatus.SUCCEEDED
                              else a.id)
        if row is None:
            continue
        fig = figures.time_space(AnalysisResult.from_stored(row.data, row.fields_npz), units)
        tag = " (synthetic day)" if d.synthetic else ""
        cc = float(row.summary.get("controllable_congestion") or 0.0)
        weekday = WEEKDAYS[date.fromisoformat(day).weekday()]
        fig.update_layout(title=f"{day} ({weekday}){tag}: controllable congestion {100 * cc:.0f} %"
                          f"{screen_text(row.summary)}")
        out.append(fig)
    return out


def figure_json(repo: Repo, study_id: str, name: str, units: str) -> bytes:
    from ccong.study.report import bar_chart

    v = _ended_view(repo, study_id)
    summary = v.summary()
    if name == "delay-bars":
        return str(bar_chart(summary["days"], units).to_json()).encode()
    figs = pair_figures(repo, v, summary, units)
    index = int(name.rsplit("-", 1)[1]) - 1
    if index >= len(figs):
        raise ApiError(404, f"study '{study_id}' has no pair of congested days (it needs two), so no figure "
                       f"'{name}'", "name")
    return str(figs[index].to_json()).encode()


def report(repo: Repo, study_id: str, fmt: str, units: str) -> tuple[bytes, str]:
    """The report as ``ccong study`` writes it: one offline HTML document, the day table as CSV, or the
    JSON of the table and every figure; with its media type."""
    from ccong.study.report import bar_chart, report_html, table_csv_text

    v = _ended_view(repo, study_id)
    summary = v.summary()
    if fmt == "csv":
        return table_csv_text(summary["days"]).encode(), "text/csv; charset=utf-8"
    if fmt == "json":
        doc = {**summary, "id": v.study.id, "name": v.study.name, "options": v.study.options,
               "fit_tts_error_bar": v.study.options.get("fit_tts_error_bar"),
               "no_congestion_delay_min": v.study.options.get("no_congestion_delay_min")}
        return json.dumps(doc, default=float).encode(), "application/json"
    page = report_html(summary, bar_chart(summary["days"], units), pair_figures(repo, v, summary, units))
    return page.encode(), "text/html; charset=utf-8"
