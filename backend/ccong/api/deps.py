"""Typed dependencies: ``SessionDep``, ``SettingsDep``, ``AgencyDep``, ``RepoDep``, ``QueueDep``, ``EgressDep``.

FastAPI runs each sync dependency in a thread-pool hop of its own (a wake-up, a GIL hand-over and anyio's
bookkeeping per hop). Those that only read the app's state are async (no hop), and ``RepoDep`` opens the
session and resolves the caller's agency in one hop, so a read of an analysis takes two (the dependency
and the route) instead of five."""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Iterator
from typing import Annotated

from fastapi import Depends, Header, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel
from sqlalchemy.orm import Session

from ccong.api.http.errors import ApiError
from ccong.api.http.idempotency import DESCRIPTION as IDEMPOTENCY_DESCRIPTION
from ccong.db.repo import Agencies, Repo
from ccong.jobs.queue import JobQueue
from ccong.settings import Settings
from ccong.webhooks.egress import EgressPolicy


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings  # type: ignore[no-any-return]


def get_session(request: Request) -> Iterator[Session]:
    session: Session = request.app.state.sessionmaker()
    try:
        yield session
    finally:
        session.close()


async def get_queue(request: Request) -> JobQueue:
    return request.app.state.queue  # type: ignore[no-any-return]


async def get_egress(request: Request) -> EgressPolicy:
    return request.app.state.egress  # type: ignore[no-any-return]


SettingsDep = Annotated[Settings, Depends(get_settings)]
EgressDep = Annotated[EgressPolicy, Depends(get_egress)]
SessionDep = Annotated[Session, Depends(get_session)]
QueueDep = Annotated[JobQueue, Depends(get_queue)]

UNAUTHORIZED = (
    "a valid API key is required: send 'Authorization: Bearer KEY' "
    "(an agency's key is printed once by `ccong agency create NAME`)"
)


#: declares the bearer scheme in the OpenAPI document (components.securitySchemes); the header itself is
#: read below, so that a malformed one answers our 401 rather than FastAPI's 403
bearer = HTTPBearer(auto_error=False, scheme_name="bearer", description="an agency's API key: "
                    "Authorization: Bearer KEY (`ccong agency create NAME` prints one)")


def agency_of(request: Request, session: Session) -> str:
    """The caller's agency: the API key's, or the local agency when keys are not required."""
    authorization = request.headers.get("authorization")
    if authorization:
        scheme, _, key = authorization.partition(" ")
        if scheme.lower() != "bearer" or not key.strip():
            raise ApiError(401, UNAUTHORIZED, "Authorization", {"WWW-Authenticate": "Bearer"})
        agency = Agencies(session).by_key(key.strip())
        if agency is None:
            raise ApiError(401, "unknown or revoked API key. " + UNAUTHORIZED, "Authorization",
                           {"WWW-Authenticate": "Bearer"})
        return agency.id
    if request.app.state.settings.require_keys:
        raise ApiError(401, UNAUTHORIZED, "Authorization", {"WWW-Authenticate": "Bearer"})
    return request.app.state.local_agency_id  # type: ignore[no-any-return]


def get_agency_id(
    request: Request,
    session: SessionDep,
    _scheme: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)] = None,
) -> str:
    return agency_of(request, session)


AgencyDep = Annotated[str, Depends(get_agency_id)]


def get_repo(
    request: Request,
    _scheme: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)] = None,
) -> Iterator[Repo]:
    """The caller's tenant data: its session opened and its agency resolved in one thread-pool hop."""
    session: Session = request.app.state.sessionmaker()
    try:
        yield Repo(session, agency_of(request, session))
    finally:
        session.close()


RepoDep = Annotated[Repo, Depends(get_repo)]


def strict_body(model: type[BaseModel]) -> Callable[[Request], Awaitable[None]]:
    """A dependency that validates the JSON body against ``model`` in pydantic's strict mode (FastAPI's own
    validation is lax: it would take "lanes": "3", true for 1 and false for 0). The route still declares
    ``body: model``, so the OpenAPI schema shows the body."""

    async def check(request: Request) -> None:
        try:
            data = await request.json()
        except ValueError:
            return  # not JSON: the route guard has answered 400 already
        model.model_validate(data, strict=True)

    return check


#: declared on the POSTs that create something; handled by ``ccong.api.http.idempotency`` before the route runs
IdempotencyKey = Annotated[str | None, Header(alias="Idempotency-Key", min_length=1, max_length=200,
                                              description=IDEMPOTENCY_DESCRIPTION)]
