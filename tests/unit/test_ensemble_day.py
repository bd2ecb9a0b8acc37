"""How a study day whose ensemble ran as member jobs ends (``ccong.jobs.ensemble_day.decide``): cancelled when a
cancel was asked for, failed with the one-process ensemble's message when no member was kept, left to a worker
when only the combine is left; the combine itself is in tests/api/test_studies.py (against ccong study)."""

from __future__ import annotations

from typing import Any

from ccong.db.ensemble_days import MemberState, StoredResult
from ccong.db.models import AnalysisStatus
from ccong.jobs.ensemble_day import decide, kept_members
from ccong.study.run import no_member_kept


def member(i: int, status: str, kept: bool | None = None, error: str | None = None) -> MemberState:
    record: dict[str, Any] | None = None
    if kept is not None:
        record = {"member": i, "member_row": {"member": i, "kept": kept}}
    return MemberState(i, f"a{i}", status, error, False, record, 1.0)


def no_result(analysis_id: str) -> StoredResult:
    raise AssertionError(f"no result is read for a day that does not succeed ({analysis_id})")


def test_a_cancel_of_the_day_or_of_a_member_ends_the_day_cancelled() -> None:
    done = [member(0, AnalysisStatus.SUCCEEDED, kept=True), member(1, AnalysisStatus.CANCELLED)]
    end = decide(False, done, no_result)
    assert end is not None and end.status == AnalysisStatus.CANCELLED and end.combined is None
    end = decide(True, [member(0, AnalysisStatus.FAILED, kept=False)], no_result)
    assert end is not None and end.status == AnalysisStatus.CANCELLED


def test_a_day_none_of_whose_members_was_kept_fails_saying_why() -> None:
    members = [member(0, AnalysisStatus.FAILED, kept=False, error="ensemble member 0 was not kept: it missed the "
                      "error goals"), member(1, AnalysisStatus.FAILED, error="ensemble member 1 failed: boom")]
    assert kept_members(members) == []
    end = decide(False, members, no_result)
    assert end is not None and end.status == AnalysisStatus.FAILED
    assert end.error is not None and no_member_kept(2) in end.error
    assert "member 0: ensemble member 0 was not kept" in end.error and "boom" in end.error


def test_a_day_with_a_kept_member_is_left_to_a_worker_without_combine() -> None:
    members = [member(0, AnalysisStatus.SUCCEEDED, kept=True), member(1, AnalysisStatus.FAILED, kept=False)]
    assert [m.member for m in kept_members(members)] == [0]
    assert decide(False, members, no_result, combine=False) is None
