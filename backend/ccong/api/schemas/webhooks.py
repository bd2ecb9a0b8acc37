"""Bodies of the webhook endpoints: an agency's signing secret, the delivery attempts of a resource's webhook."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, Field

from ccong.api.schemas.common import Out
from ccong.webhooks import egress


class WebhookDeliveryOut(Out):
    id: str
    event: str
    url: str
    attempt: int
    status_code: int | None = Field(description="the receiver's HTTP status; null when it did not answer")
    error: str | None = Field(
        pattern=egress.OUTCOME_PATTERN,
        description="null when delivered; otherwise the outcome in fixed words: 'HTTP <status>' (an answer other "
        "than 2xx), " + ", ".join(f"'{o}'" for o in egress.OUTCOMES) + ". 'refused url' and 'refused address' (the "
        "host resolved to an address that is not globally routable) are not retried",
        examples=["HTTP 503", "timeout", "refused address"])
    ok: bool
    created_at: datetime


class WebhookDeliveries(BaseModel):
    state: Literal["pending", "sending", "delivered", "failed"] | None = Field(
        description="pending until sent (or retried), delivered, failed after the last attempt; null: no callback_url")
    items: list[WebhookDeliveryOut]


class WebhookSecret(BaseModel):
    secret: str = Field(description="the HMAC-SHA256 key of your agency's webhook signatures")
