"""An agency's quota of active analyses: 429 with Retry-After once it has CCONG_MAX_ACTIVE_PER_AGENCY analyses
queued or running."""

from __future__ import annotations

from ccong.api.http.errors import ApiError
from ccong.db.repo import Repo
from ccong.settings import Settings


def check_active(repo: Repo, settings: Settings, new: int) -> dict[str, str]:
    """429 when the agency's queued + running analyses and ``new`` more exceed its cap; else the rate-limit
    headers of the answer (``RateLimit-Limit``, ``RateLimit-Remaining`` once these ``new`` are in).

    The check and the caller's insert are one atomic step on both databases: :meth:`Repo.lock_agency`, the
    first write of the transaction, holds until the caller commits its analyses, so the count cannot change
    between this check and the insert."""
    repo.lock_agency()
    active = repo.count_active()
    cap = settings.max_active_per_agency
    if active + new > cap:
        extra = f" and this request adds {new}" if new > 1 else ""
        raise ApiError(
            429,
            f"your agency has {active} analyses queued or running{extra}; the limit is {cap} "
            f"(CCONG_MAX_ACTIVE_PER_AGENCY): retry after {settings.retry_after_s} s, or cancel some",
            "analyses",
            {"Retry-After": str(settings.retry_after_s), "RateLimit-Limit": str(cap),
             "RateLimit-Remaining": str(max(0, cap - active))},
        )
    return {"RateLimit-Limit": str(cap), "RateLimit-Remaining": str(cap - active - new)}
