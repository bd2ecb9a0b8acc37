"""What every resource's bodies share: strict request bodies (an unknown field is a 422 naming it), UTC datetimes
in answers, a page of a list, the error body, the callback URL of a webhook."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator

from ccong.units import UnitSystem
from ccong.webhooks import egress

BuiltinName = Literal["synthetic-bottleneck", "synthetic-merge"]


Units = UnitSystem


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


def _callback_url(url: str) -> str:
    problem = egress.url_problem(url)
    if problem is not None:
        raise ValueError(problem)
    return url


#: an http(s) URL the service POSTs to when an analysis or a sweep ends (ccong.webhooks.delivery). The pattern is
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


def check_one_source(scenario_id: str | None, builtin: str | None, peak: float | None, steps: int | None) -> None:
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


class Page(BaseModel):
    """A page of a list: ``total`` items match, this page holds ``items`` from ``offset`` (at most ``limit``)."""

    total: int
    limit: int
    offset: int


class ErrorItem(BaseModel):
    field: str
    message: str


class ErrorOut(BaseModel):
    message: str = Field(description="what is wrong and how to fix it")
    errors: list[ErrorItem] = Field(default_factory=list)


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """A route's ``responses=``: the statuses its handler raises itself beyond those every operation of its
    kind answers (``ccong.api.http.openapi`` fills in the body and headers; tests/api/test_declared_statuses.py
    checks that every status the code can raise is declared)."""
    return {code: {"model": ErrorOut} for code in codes}
