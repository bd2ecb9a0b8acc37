"""Request and response bodies of /api/v1 (apart from the ORM models). Request bodies forbid unknown
fields, so a misspelt field answers 422 naming it."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    create_model,
    field_validator,
    model_validator,
)

from ccong.api import egress
from ccong.api.result_schema import ResultSummary
from ccong.builtin import SYNTHETIC, SYNTHETIC_MERGE
from ccong.db.models import AnalysisStatus
from ccong.options import AnalysisOptions
from ccong.scenario import ControlZone, InitialState, OffRamp, OnRamp, Segment
from ccong.sweeps import SWEEP_COLUMNS
from ccong.units import UnitSystem

BuiltinName = Literal["synthetic-bottleneck", "synthetic-merge"]
SweepParameter = Literal[
    "peak_demand_veh_h", "hold_steps", "min_speed_limit_kmh", "max_spatial_step_kmh", "max_temporal_step_kmh",
    "ensemble_member",
]
CONSTRAINT_PARAMETERS = ("hold_steps", "min_speed_limit_kmh", "max_spatial_step_kmh", "max_temporal_step_kmh")
Units = UnitSystem
AnalysisFigure = Literal["time-space", "speed-limits", "control-fields", "ramp-queues", "delay-bars"]
SweepFigure = Literal["delay-bars"]
#: a sweep's status: its analyses' one status, running while any is queued or running, else partial
SweepStatus = AnalysisStatus | Literal["partial"]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _aware(v: datetime | None) -> datetime | None:
    """SQLite returns naive datetimes; everything is stored in UTC."""
    if v is not None and v.tzinfo is None:
        return v.replace(tzinfo=UTC)
    return v


class Out(BaseModel):
    @field_validator("*", mode="after")
    @classmethod
    def _utc(cls, v: Any) -> Any:
        return _aware(v) if isinstance(v, datetime) else v


# ---- corridors and scenarios ----


class SegmentIn(Segment):
    """A segment as the service takes it: the engine's bounds narrowed to physical ranges, so that values
    such as v_free_kmh = 5e-324 or tau_s = 1e-300 are refused here instead of diverging at step 1."""

    v_free_kmh: float = Field(ge=5, le=200, description="free-flow speed, km/h (5..200)")
    rho_cr_veh_km_lane: float = Field(ge=1, le=150, description="critical density, veh/km/lane (1..150)")
    alpha: float = Field(ge=0.1, le=10, description="exponent of the fundamental diagram (0.1..10)")
    tau_s: float = Field(ge=1, le=600, description="relaxation time, s (1..600; the paper's is 18)")
    nu_km2_h: float = Field(ge=0, le=500, description="anticipation constant, km^2/h (0..500)")
    kappa_veh_km_lane: float = Field(ge=0.1, le=500, description="anticipation offset, veh/km/lane (0.1..500)")
    length_km: float = Field(ge=0.01, le=10, description="segment length, km (0.01..10)")
    lanes: float = Field(ge=1, le=12, description="lanes (1..12); fractional where the count changes inside the segment")


class CorridorIn(Strict):
    """Geometry and METANET parameters of a corridor: a Scenario without its series."""

    name: str = Field(default="corridor", min_length=1, max_length=200)
    segments: list[SegmentIn] = Field(min_length=1, max_length=400)
    capacity_veh_h_lane: float = Field(default=2400.0, ge=100, le=4000, description="Q, veh/h/lane (100..4000)")
    rho_max_veh_km_lane: float = Field(default=180.0, ge=10, le=400, description="jam density, veh/km/lane (10..400)")
    step_s: float = Field(default=10.0, ge=0.1, le=600, description="time step, s (0.1..600)")
    control_zone: ControlZone
    posted_speed_limit_kmh: float | None = Field(default=None, ge=5, le=200, description="km/h (5..200)")

    @field_validator("segments", mode="before")
    @classmethod
    def _segments_as_data(cls, v: Any) -> Any:
        """The engine's Segment objects (from a CSV table or an observed day) are checked as data."""
        if isinstance(v, list):
            return [s.model_dump() if isinstance(s, BaseModel) else s for s in v]
        return v


CORRIDOR_FIELDS = tuple(CorridorIn.model_fields)


class CorridorOut(Out):
    id: str
    name: str
    n_segments: int
    length_km: float
    definition: dict[str, Any]
    created_at: datetime
    scenario_id: str | None = Field(default=None, description="set when the upload was a full scenario")


class ScenarioIn(Strict):
    """The series of one analysis period on a corridor (demand and boundary)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"name": "am peak", "steps": 6, "demand_veh_h": [3000, 3500, 4000, 4500, 4000, 3500]},
    ]})

    name: str | None = Field(default=None, max_length=200)
    steps: int = Field(ge=1, le=100_000)
    demand_veh_h: list[float]
    downstream: Literal["free"] | list[float] = "free"
    on_ramps: list[OnRamp] = Field(default_factory=list)
    off_ramps: list[OffRamp] = Field(default_factory=list)
    initial_state: InitialState | None = None


class ScenarioFullIn(CorridorIn):
    """A full scenario (corridor and series in one JSON, as ``ccong run`` reads it): POST /corridors stores
    the corridor and the scenario (``scenario_id`` in the answer)."""

    name: str = Field(default="scenario", min_length=1, max_length=200)
    steps: int = Field(ge=1, le=100_000)
    demand_veh_h: list[float]
    downstream: Literal["free"] | list[float] = "free"
    on_ramps: list[OnRamp] = Field(default_factory=list)
    off_ramps: list[OffRamp] = Field(default_factory=list)
    initial_state: InitialState | None = None


class ScenarioOut(Out):
    id: str
    corridor_id: str | None
    name: str
    source: str
    steps: int
    step_s: float
    n_segments: int
    created_at: datetime
    warnings: list[str] = Field(default_factory=list)


class StabilityOut(BaseModel):
    """A fit's stability check (``ccong.calibration.stability``): each fitted parameter of each segment and
    each ramp series moved by -+``perturbation``, the exact model re-run on the observed day."""

    model_config = ConfigDict(extra="allow")

    perturbation: float = Field(description="the change tried, as a share of each value (0.02 = 2 %)")
    tried: int = Field(description="runs tried: 2 per parameter per segment and 2 per ramp series")
    diverged: int = Field(description="runs whose density left [0, rho_max] or turned non-finite")
    stable: bool = Field(description="false flags a fit on a stability edge: some change diverged")
    worst: dict[str, Any] | None = Field(
        default=None, description="the change that broke first (segment, parameter, sign, step, at_segment), or "
        "when none diverged the one that moved the model's TTS most (tts_change)")
    diverged_by_parameter: dict[str, int] = Field(default_factory=dict)
    diverging: list[dict[str, Any]] = Field(default_factory=list, description="each diverging change")


class FitReportOut(BaseModel):
    """The uncontrolled model against the uploaded observed day, as ``ccong simulate --observed`` reports it."""

    model_config = ConfigDict(extra="allow")

    tts_error: float = Field(description="|TTS model - TTS observed| / TTS observed")
    mape_speed: float
    mape_density: float
    tts_observed_veh_h: float
    tts_simulated_veh_h: float
    segment_mape_speed: list[float] = Field(default_factory=list)
    segment_mape_density: list[float] = Field(default_factory=list)
    stability: StabilityOut | None = Field(default=None, description="the fit's stability check")


class ObservedOut(BaseModel):
    """What an observed scenario came from: its observed rows, segments, files and the fit report."""

    model_config = ConfigDict(extra="allow")

    fit_report: FitReportOut | None = Field(default=None, description="None when the model could not run")


class ScenarioDetail(ScenarioOut):
    scenario: dict[str, Any]
    observed: ObservedOut | None = Field(
        default=None, description="an observed scenario: steps (its observed rows, one more than the scenario's steps), segments, the files its observed fields came from and its fit report")


# ---- analyses ----


def _callback_url(url: str) -> str:
    problem = egress.url_problem(url)
    if problem is not None:
        raise ValueError(problem)
    return url


#: an http(s) URL the service POSTs to when an analysis or a sweep ends (ccong.api.webhooks). The pattern is
#: declared for clients (no userinfo: no "@" before the path); the validator says what is wrong in words.
#: Where it points (a globally routable address) is checked by the route and again at every delivery.
CallbackUrl = Annotated[str, Field(min_length=8, max_length=2000,
                                   json_schema_extra={"pattern": egress.URL_PATTERN}),
                        AfterValidator(_callback_url)]
CALLBACK_DESCRIPTION = ("a URL to POST to when the {what} ends, signed with your agency's webhook secret "
                       "(Ccong-Signature: t=...,v1=HMAC-SHA256(secret, t + '.' + body)); retried with backoff; "
                       "the attempts are listed under .../webhooks. http or https, no user:password@; its host "
                       "must resolve to globally routable addresses only (not loopback, private, link-local, "
                       "unique-local, multicast, reserved or a cloud metadata address): 422 otherwise, and it is "
                       "checked again at each delivery")


#: the schema of "exactly one of scenario_id or builtin": a generated client and a fuzzer see what the server checks
ONE_SOURCE: dict[str, Any] = {
    "description": "give exactly one of scenario_id (a stored scenario) or builtin (a built-in scenario)",
    "not": {"required": ["scenario_id", "builtin"]},
}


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
        _check_source(self.scenario_id, self.builtin, self.peak_demand_veh_h, self.steps)
        return self


def _check_source(scenario_id: str | None, builtin: str | None, peak: float | None, steps: int | None) -> None:
    if (scenario_id is None) == (builtin is None):
        raise ValueError(
            "give exactly one of scenario_id (a stored scenario) or builtin (e.g. \"synthetic-bottleneck\")"
        )
    if scenario_id is not None and (peak is not None or steps is not None):
        raise ValueError("peak_demand_veh_h and steps apply to a builtin scenario only; remove them or use builtin")


class ProgressOut(BaseModel):
    windows_done: int
    windows_total: int | None
    elapsed_s: float | None
    eta_s: float | None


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


class Page(BaseModel):
    """A page of a list: ``total`` items match, this page holds ``items`` from ``offset`` (at most ``limit``)."""

    total: int
    limit: int
    offset: int


class AnalysisList(Page):
    items: list[AnalysisOut]


class CorridorList(Page):
    items: list[CorridorOut]


class ScenarioList(Page):
    items: list[ScenarioOut]


# ---- sweeps ----


class SweepCreate(Strict):
    model_config = ConfigDict(extra="forbid", json_schema_extra={**ONE_SOURCE, "examples": [
        {"builtin": "synthetic-bottleneck", "steps": 120, "values": [5000, 5500, 6000], "options": {"np": 20, "nc": 5}},
        {"builtin": "synthetic-bottleneck", "parameter": "hold_steps", "values": [1, 3, 6]},
    ]})

    scenario_id: str | None = None
    builtin: BuiltinName | None = None
    steps: int | None = Field(default=None, ge=1, le=720, description="built-in only")
    peak_demand_veh_h: float | None = Field(
        default=None, ge=0, le=20_000, description="built-in only: the peak of a constraint sweep (default 5500)"
    )
    parameter: SweepParameter = Field(
        default="peak_demand_veh_h",
        description="peak_demand_veh_h (a stored scenario's demand is scaled so its maximum is the value), a "
        "constraint of options.constraints, or ensemble_member: the same analysis on each member of a calibration "
        "ensemble (scenario_ids), reported as controllable_congestion_range",
    )
    scenario_ids: list[str] | None = Field(
        default=None, min_length=1, max_length=50,
        description="parameter ensemble_member only: the observed scenarios of the ensemble's kept members (the day "
        "uploaded once per member-NN.json of `ccong calibrate --ensemble`), one per value (the member numbers)")
    values: list[Annotated[float, Field(allow_inf_nan=False)]] = Field(min_length=1, max_length=200)
    options: AnalysisOptions = Field(default_factory=AnalysisOptions)
    callback_url: CallbackUrl | None = Field(default=None, description=CALLBACK_DESCRIPTION.format(
        what="sweep (once every analysis of it has ended)"))

    @model_validator(mode="after")
    def _check(self) -> SweepCreate:
        if self.parameter == "ensemble_member":
            if self.scenario_ids is None or self.scenario_id is not None or self.builtin is not None:
                raise ValueError("an ensemble_member sweep runs on scenario_ids (one observed scenario per member), "
                                 "not on scenario_id or builtin")
            if len(self.scenario_ids) != len(self.values):
                raise ValueError(f"scenario_ids has {len(self.scenario_ids)} scenarios but values {len(self.values)} "
                                 "member numbers: give one member number per scenario")
            if any(v != int(v) or v < 0 for v in self.values):
                raise ValueError("values: ensemble member numbers are whole numbers >= 0")
            if self.steps is not None or self.peak_demand_veh_h is not None:
                raise ValueError("steps and peak_demand_veh_h apply to a builtin scenario only")
        elif self.scenario_ids is not None:
            raise ValueError("scenario_ids is for parameter ensemble_member only; give scenario_id or builtin")
        else:
            _check_source(self.scenario_id, self.builtin, self.peak_demand_veh_h if self.scenario_id else None,
                          self.steps)
        if self.parameter == "peak_demand_veh_h" and self.peak_demand_veh_h is not None:
            raise ValueError("peak_demand_veh_h is the swept parameter; give the peaks in values")
        if self.parameter == "peak_demand_veh_h" and any(v < 0 for v in self.values):
            raise ValueError("values: peak demands are flows >= 0 veh/h")
        if self.parameter == "hold_steps" and any(v != int(v) or v < 1 for v in self.values):
            raise ValueError("values: hold_steps are whole numbers of steps >= 1")
        if len(set(self.values)) != len(self.values):
            raise ValueError("values contains duplicates; give each value once")
        return self


class _SweepRowBase(BaseModel):
    analysis_id: str
    value: float
    status: str
    peak_demand_veh_h: float | None = None
    error: str | None = None


if TYPE_CHECKING:
    SweepRow = _SweepRowBase
else:  # one analysis of a sweep and, once it succeeded, the service's columns of ccong.sweeps.SWEEP_COLUMNS
    SweepRow = create_model(
        "SweepRow", __base__=_SweepRowBase,
        **{c.key: (float | None, Field(default=None, description=f"{c.key} ({c.unit or 'count'})"))
           for c in SWEEP_COLUMNS if c.in_service_table},
    )


class SweepOut(Out):
    id: str
    parameter: str
    values: list[float]
    builtin: str | None
    scenario_id: str | None
    options: dict[str, Any]
    status: SweepStatus
    counts: dict[str, int]
    analyses: list[str]
    table: list[SweepRow]
    controllable_congestion_range: dict[str, Any] | None = Field(
        default=None, description="parameter ensemble_member: min, median, max and width of the members' "
        "controllable congestion (fractions) over the analyses that succeeded, members (member, analysis_id, "
        "controllable_congestion) and complete (every member's analysis succeeded)")
    created_at: datetime


class SweepList(Page):
    items: list[SweepOut]


class ErrorItem(BaseModel):
    field: str
    message: str


class ErrorOut(BaseModel):
    message: str = Field(description="what is wrong and how to fix it")
    errors: list[ErrorItem] = Field(default_factory=list)


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """A route's ``responses=``: the statuses its handler raises itself beyond those every operation of its
    kind answers (``ccong.api.openapi`` fills in the body and headers; tests/api/test_declared_statuses.py
    checks that every status the code can raise is declared)."""
    return {code: {"model": ErrorOut} for code in codes}


class HealthOut(BaseModel):
    status: Literal["ok", "unavailable"]
    mode: Literal["embedded", "production"]
    require_keys: bool
    database: dict[str, Any] = Field(description="dialect, migration, ok (and error when not ok)")
    broker: dict[str, Any] = Field(description="ok, kind (and error when not ok)")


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
