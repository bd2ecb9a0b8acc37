"""Bodies of the operator's admin API (/api/v1/admin): agencies and their keys."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, Field

from ccong.api.schemas.common import Out, Strict


class KeyOut(Out):
    prefix: str
    created_at: datetime
    revoked_at: datetime | None


class AgencyOut(Out):
    id: str
    name: str
    created_at: datetime
    keys: list[KeyOut]


class AgencyList(BaseModel):
    items: list[AgencyOut]
    total: int


class AgencyCreate(Strict):
    name: str = Field(min_length=1, max_length=200, pattern=r"^[^\x00-\x1f]+$")


class NewKey(BaseModel):
    agency: AgencyOut
    key: str = Field(description="the API key, shown this once (the service keeps only its hash)")
