"""The body of GET /health."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field


class HealthOut(BaseModel):
    status: Literal["ok", "unavailable"]
    mode: Literal["embedded", "production"]
    require_keys: bool
    database: dict[str, Any] = Field(description="dialect, migration, ok (and error when not ok)")
    broker: dict[str, Any] = Field(description="ok, kind (and error when not ok)")
