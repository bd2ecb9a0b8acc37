"""DELETE of corridors, scenarios, analyses and sweeps, and the cancel of a whole sweep (tenant-scoped: the
repository filters on the caller's agency, so another agency's id is a 404).

What depends on a row is removed with it (the database cascades: a corridor's scenarios, their analyses,
results and observed fields; a sweep's analyses). Analyses that have not ended are cancelled first: queued
ones end at once; a running one stops at its next window, and until it has ended the DELETE answers 409
with ``Retry-After`` (nothing is deleted meanwhile), so no worker ever writes into a deleted row's place.
An analysis of a sweep is deleted with its sweep (409 names the sweep), so that a sweep's table stays whole.
"""

from __future__ import annotations

from collections.abc import Sequence

from ccong.api.http.errors import ApiError, not_found
from ccong.db.models import TERMINAL, Analysis, AnalysisStatus, Base
from ccong.db.repo import Repo

#: how long a client waits before retrying the DELETE of something whose analysis is stopping
RETRY_AFTER_S = 5


def cancel_all(repo: Repo, analyses: Sequence[Analysis]) -> list[Analysis]:
    """Cancel every analysis that has not ended; returns those still running (they stop at their next window)."""
    running = []
    for a in analyses:
        if a.status in TERMINAL:
            continue
        changed = repo.request_cancel(a.id)
        if changed is not None and changed.status == AnalysisStatus.RUNNING:
            running.append(changed)
    return running


def delete_after_cancel(repo: Repo, row: Base, what: str, id_: str, analyses: Sequence[Analysis]) -> None:
    running = cancel_all(repo, analyses)
    if running:
        repo.s.commit()  # the cancels hold even though nothing is deleted yet
        ids = ", ".join(a.id for a in running[:5])
        raise ApiError(409, f"{what} '{id_}' has {len(running)} running analysis(es) ({ids}); each was asked to "
                       f"cancel and stops at its next window: DELETE again after {RETRY_AFTER_S} s", f"{what}_id",
                       {"Retry-After": str(RETRY_AFTER_S)})
    repo.delete(row)
    repo.s.commit()


def delete_corridor(repo: Repo, corridor_id: str) -> None:
    row = repo.get_corridor(corridor_id)
    if row is None:
        raise not_found("corridor", corridor_id)
    delete_after_cancel(repo, row, "corridor", corridor_id, repo.analyses_of(corridor_id=corridor_id))


def delete_scenario(repo: Repo, scenario_id: str) -> None:
    row = repo.get_scenario(scenario_id)
    if row is None:
        raise not_found("scenario", scenario_id)
    delete_after_cancel(repo, row, "scenario", scenario_id, repo.analyses_of(scenario_ids=[scenario_id]))


def delete_analysis(repo: Repo, analysis_id: str) -> None:
    row = repo.get_analysis(analysis_id)
    if row is None:
        raise not_found("analysis", analysis_id)
    if row.sweep_id is not None:
        raise ApiError(409, f"analysis '{analysis_id}' is one value of sweep '{row.sweep_id}'; delete the sweep "
                       f"(DELETE /api/v1/sweeps/{row.sweep_id}) or cancel it", "analysis_id")
    studies = repo.studies_of_analysis(analysis_id)
    if studies:
        raise ApiError(409, f"analysis '{analysis_id}' is a day of study '{studies[0]}'; delete the study "
                       f"(DELETE /api/v1/studies/{studies[0]}) or cancel it", "analysis_id")
    delete_after_cancel(repo, row, "analysis", analysis_id, [row])


def delete_sweep(repo: Repo, sweep_id: str) -> None:
    row = repo.get_sweep(sweep_id)
    if row is None:
        raise not_found("sweep", sweep_id)
    analyses = repo.analyses_of(sweep_id=sweep_id)
    # the scenarios made for the sweep's values (not the stored scenario it was built from) go with it
    own = {a.scenario_id for a in analyses} - {row.scenario_id}
    delete_after_cancel(repo, row, "sweep", sweep_id, analyses)
    for scenario_id in own:
        scenario = repo.get_scenario(scenario_id)
        if scenario is not None and scenario.source != "json" and scenario.source != "observed" \
                and not repo.analyses_of(scenario_ids=[scenario_id]):
            repo.delete(scenario)
    repo.s.commit()


def cancel_sweep(repo: Repo, sweep_id: str) -> None:
    """Every analysis of the sweep that has not ended: queued ones cancelled at once, running ones at their
    next window. 409 when all had ended already."""
    row = repo.get_sweep(sweep_id)
    if row is None:
        raise not_found("sweep", sweep_id)
    analyses = repo.analyses_of(sweep_id=sweep_id)
    if all(a.status in TERMINAL for a in analyses):
        raise ApiError(409, f"every analysis of sweep '{sweep_id}' has ended; there is nothing to cancel", "sweep_id")
    cancel_all(repo, analyses)
    repo.s.commit()
