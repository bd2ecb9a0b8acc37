"""Screen, then refine, in the service (issue 30): a study submitted with ``options.refine`` runs its days at
``fidelity: "screen"`` as any study runs its days (one job each); once every day's screen has ended, a pass of
this module chooses the days by the rule (``ccong.study.refine.select_refined``, as ``ccong study --refine``)
and makes one full-fidelity analysis per chosen day, with the day's own fields and parameters and the study's
options at fidelity full, sent as jobs to the workers like the screens were. Until then the study is running
(``StudyView.ended``), so its summary, report and ``study.ended`` webhook come after the refined days end.

A refined day's analysis has the content key of the same day in a study run at full fidelity, so either links
to the other's instead of computing it again. The pass runs in a thread of the API process (``ccong.jobs.periodic``, like the webhook
dispatcher); several API processes may run it: a study moves ``screening -> refining`` by compare-and-set in the
transaction that makes its refined days, so one process refines it. A job whose message is lost after the
commit is sent again by the reconciler (``ccong.jobs.reaper.reconcile``).
"""

from __future__ import annotations

import logging
import time

from sqlalchemy.orm import Session, sessionmaker

from ccong.api.http.errors import ApiError
from ccong.api.services.quota import check_active
from ccong.api.services.studies import REFINING, SCREENING, new_day_analysis, view_of
from ccong.db.models import TERMINAL
from ccong.db.repo import Repo
from ccong.db.study_refine import move_refine_state, note_refine_wait, ready_studies
from ccong.jobs.queue import JobQueue
from ccong.settings import Settings
from ccong.study.refine import full_options, parse_refine, select_refined
from ccong.study.run import StudyOptions, content_key_of, observed_from_bytes

log = logging.getLogger("ccong.api.study_refine")


class QuotaWait(Exception):
    """The study's refined days would take its agency past CCONG_MAX_ACTIVE_PER_AGENCY: nothing was made and the
    study stays screening (a later pass tries again)."""


def refine_study(s: Session, settings: Settings, study_id: str, agency_id: str) -> list[str] | None:
    """Choose the study's refined days and make their analyses (committed); the ids of the new ones, whose jobs
    the caller sends. None when another process refined it first or a day's screen runs again (a retry);
    :class:`QuotaWait` when the new jobs do not fit the agency's quota now."""
    repo = Repo(s, agency_id)
    # the quota's lock first, as a submission takes it (ccong.api.services.quota.check_active): the count of
    # active analyses and the refined days' inserts are one step, and two processes refining meet here
    repo.lock_agency()
    if not move_refine_state(s, study_id, SCREENING, REFINING):
        s.rollback()
        return None
    study = repo.get_study(study_id)
    assert study is not None
    v = view_of(repo, study)
    if any(a.status not in TERMINAL for _, a in v.days):
        s.rollback()
        return None
    rule = parse_refine(str(study.options["refine"]))
    chosen = select_refined(v.screened_rows(), rule, v.screen_error_points())
    options = full_options(StudyOptions.from_dict(study.options))
    plans = []
    for i in chosen:
        d, screen = v.days[i]
        inputs = repo.study_input(screen.id)
        if inputs is None:  # a day linked from another study keeps its inputs there: the same content key
            continue
        observed = observed_from_bytes(inputs.observed_npz)
        key = content_key_of(observed, inputs.params, options)
        plans.append((d, screen, inputs, observed, key, repo.reusable_day(key)))
    # a refined day's job counts against the agency's quota as a submitted one does: all of them fit, or the
    # study waits (screening) and a later pass tries again, as a 429's Retry-After asks a client to
    jobs = sum(1 for *_, found in plans if found is None)
    try:
        if jobs:
            check_active(repo, settings, jobs)
    except ApiError as e:
        s.rollback()
        note = (f"{jobs} refined day(s) wait for the agency's quota: {e.message}; this study tries again every "
                f"{settings.retry_after_s} s")
        note_refine_wait(s, study_id, SCREENING, note)  # shown on the study (refine_waiting) until they are made
        s.commit()
        raise QuotaWait(f"study {study_id}: {note}") from e
    new: list[str] = []
    for d, screen, inputs, observed, key, found in plans:
        if found is None:
            label = f"{screen.label} (refined: full MPC)"
            found = new_day_analysis(repo, settings, label, observed.steps, observed.step_s, study.corridor_id, key,
                                     inputs.observed_npz, inputs.params, options)
            new.append(found.id)
        d.refined_analysis_id = found.id
    study.refine_note = None
    s.commit()
    log.info("study %s: refining %d of %d day(s) by %s (%d new job(s))", study_id, len(chosen), len(v.days),
             rule.text, len(new))
    return new


def refine_pass(maker: sessionmaker[Session], settings: Settings, queue: JobQueue,
                waiting: dict[str, float] | None = None) -> int:
    """One pass over the studies ready to be refined; how many were refined. ``waiting``: the monotonic time
    before which a study whose refined days did not fit its agency's quota is not tried again (the pass's own
    Retry-After, CCONG_RETRY_AFTER_S), kept by the caller across passes."""
    with maker() as s:
        ready = ready_studies(s, SCREENING)
    done = 0
    now = time.monotonic()
    for study_id, agency_id in ready:
        if waiting is not None and waiting.get(study_id, 0.0) > now:
            continue
        try:
            with maker() as s:
                new = refine_study(s, settings, study_id, agency_id)
        except QuotaWait as e:
            if waiting is not None:
                waiting[study_id] = now + settings.retry_after_s
            log.info("%s; tried again in %d s", e, settings.retry_after_s)
            continue
        if waiting is not None:
            waiting.pop(study_id, None)
        if new is None:
            continue
        done += 1
        for analysis_id in new:
            try:
                queue.enqueue(analysis_id)
            except Exception:  # the broker is away: the reconciler sends it once it is back
                log.exception("could not send the refined day %s of study %s; the reconciler resends it",
                              analysis_id, study_id)
    return done
