"""What the webhook routes do apart from HTTP: a callback URL checked at submission, a resource's delivery
attempts as an answer body (the deliveries themselves: :mod:`ccong.webhooks.delivery`; the queries:
:meth:`ccong.db.repo.Repo.webhook_deliveries`)."""

from __future__ import annotations

from ccong.api.http.errors import ApiError
from ccong.api.schemas.webhooks import WebhookDeliveries, WebhookDeliveryOut
from ccong.db.repo import Repo
from ccong.webhooks import egress


def check_callback_url(policy: egress.EgressPolicy, url: str | None) -> None:
    """A 422 at submission for a callback URL that a delivery would refuse (the host is resolved and checked
    again at every delivery: what it resolves to now proves nothing about later)."""
    if url is None:
        return
    try:
        policy.target(url)
    except egress.Refused as e:
        raise ApiError(422, f"callback_url: {e.reason}", "callback_url") from None


def deliveries(repo: Repo, kind: str, id_: str, state: str | None) -> WebhookDeliveries:
    """The webhook of the ``kind`` (analysis, sweep, study) ``id_``: its state and every delivery attempt."""
    items = [WebhookDeliveryOut(id=d.id, event=d.event, url=d.url, attempt=d.attempt, status_code=d.status_code,
                                error=egress.public_outcome(d.error), ok=d.ok, created_at=d.created_at)
             for d in repo.webhook_deliveries(kind, id_)]
    return WebhookDeliveries(state=state, items=items)  # type: ignore[arg-type]
