"""The one policy for a running attempt whose process is gone (``jobs.store.after_lost_attempt``), as the
reaper (a silent worker) and the embedded pool's stop (``LocalQueue.close``) apply it."""

from __future__ import annotations

from ccong.db.models import AnalysisStatus
from ccong.jobs.store import RunningAttempt, after_lost_attempt


def _attempt(attempts: int, cancel: bool = False) -> RunningAttempt:
    return RunningAttempt("a1", "token", attempts, 3, cancel, None, "host:1")


def test_a_lost_attempt_is_requeued_while_attempts_are_left_then_failed() -> None:
    status, msg = after_lost_attempt(_attempt(2), "its worker stopped")
    assert status == AnalysisStatus.QUEUED and msg == "attempt 2 of 3 was lost: its worker stopped; requeued"
    status, msg = after_lost_attempt(_attempt(3), "its worker stopped")
    assert status == AnalysisStatus.FAILED
    assert msg.startswith("worker lost: its worker stopped on attempt 3 of 3; giving up.") and "CCONG_MAX_ATTEMPTS" in msg


def test_a_requested_cancel_wins_over_a_retry() -> None:
    for attempts in (1, 3):
        for may_fail in (True, False):
            assert after_lost_attempt(_attempt(attempts, cancel=True), "x", may_fail) == (
                AnalysisStatus.CANCELLED, "cancelled; x")


def test_the_service_stopping_its_pool_requeues_whatever_was_spent() -> None:
    for attempts in (1, 3):
        status, msg = after_lost_attempt(_attempt(attempts), "the service stopped while it ran", may_fail=False)
        assert status == AnalysisStatus.QUEUED
        assert "service stopped" in msg and msg.endswith("it runs again when the service starts")
