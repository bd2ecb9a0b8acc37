"""Bodies of /api/v1/analyses: a submission (a stored scenario or a built-in one, its options), an analysis with
its progress and result."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ccong.analysis.options import AnalysisOptions
from ccong.api.schemas.common import (
    CALLBACK_DESCRIPTION,
    ONE_SOURCE,
    BuiltinName,
    CallbackUrl,
    Out,
    Page,
    ProgressOut,
    Strict,
    check_one_source,
)
from ccong.api.schemas.results import ResultSummary
from ccong.builtin import SYNTHETIC, SYNTHETIC_MERGE
from ccong.db.models import AnalysisStatus

AnalysisFigure = Literal["time-space", "speed-limits", "control-fields", "ramp-queues", "delay-bars"]


class AnalysisCreate(Strict):
    model_config = ConfigDict(extra="forbid", json_schema_extra={**ONE_SOURCE, "examples": [
        {"builtin": "synthetic-bottleneck", "peak_demand_veh_h": 5500, "steps": 120, "options": {"np": 20, "nc": 5},
         "label": "bottleneck at 5500 veh/h"},
        {"scenario_id": "3f2b0c9d7a4e4f0b9a1c2d3e4f5a6b7c", "options": {"constraints": {"hold_steps": 6}}},
        {"builtin": "synthetic-merge", "steps": 240, "options": {
            "interventions": ["vsl", "rm"], "measure": "tts", "bound": "full-horizon",
            "ramp_metering": {"min_rate_veh_h": 240, "hold_steps": 3, "max_queue_veh": 60}}},
    ]})

    scenario_id: str | None = Field(default=None, description="a stored scenario (POST /corridors/{id}/scenarios)")
    builtin: BuiltinName | None = Field(default=None, description=f"or a built-in scenario: '{SYNTHETIC}' or "
                                        f"'{SYNTHETIC_MERGE}' (an on-ramp with a queue, for ramp metering)")
    peak_demand_veh_h: float | None = Field(default=None, ge=0, le=20_000, description="built-in only: the peak "
                                            f"mainline demand of '{SYNTHETIC}' (default 5500), the peak on-ramp "
                                            f"demand of '{SYNTHETIC_MERGE}' (default 1200)")
    steps: int | None = Field(default=None, ge=1, le=720, description="built-in only: truncate the period (default 720)")
    options: AnalysisOptions = Field(default_factory=AnalysisOptions)
    label: str | None = Field(default=None, max_length=200)
    callback_url: CallbackUrl | None = Field(default=None, description=CALLBACK_DESCRIPTION.format(what="analysis"))

    @model_validator(mode="after")
    def _one_source(self) -> AnalysisCreate:
        check_one_source(self.scenario_id, self.builtin, self.peak_demand_veh_h, self.steps)
        return self


class AnalysisOut(Out):
    id: str
    status: AnalysisStatus
    label: str
    scenario_id: str
    sweep_id: str | None
    sweep_value: float | None
    options: dict[str, Any]
    progress: ProgressOut
    result: ResultSummary | None = Field(description="the summary of `ccong run --json`, once succeeded")
    error: str | None
    cancel_requested: bool
    attempts: int
    max_attempts: int
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    heartbeat_at: datetime | None


class AnalysisAccepted(BaseModel):
    id: str
    status: Literal[AnalysisStatus.QUEUED]
    url: str


class AnalysisList(Page):
    items: list[AnalysisOut]
