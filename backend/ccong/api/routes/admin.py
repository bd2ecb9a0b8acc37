"""The operator's admin API: agencies and their API keys (what ``ccong agency`` does, over HTTP).

Guarded by the operator key (``CCONG_OPERATOR_KEY``, sent as ``Authorization: Bearer KEY``), never by an
agency's key: 401 without it or with a wrong one, 403 while no operator key is configured. A new or
rotated key is in the answer once; the database keeps its hash.
"""

from __future__ import annotations

import hashlib
import hmac
from typing import Annotated

from fastapi import APIRouter, Depends, Request, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from ccong.api.deps import SessionDep, SettingsDep
from ccong.api.http.errors import ApiError
from ccong.api.schemas.admin import AgencyCreate, AgencyList, AgencyOut, KeyOut, NewKey
from ccong.db.models import Agency, ApiKey
from ccong.db.repo import Agencies

operator = HTTPBearer(auto_error=False, scheme_name="operator",
                      description="the operator key (CCONG_OPERATOR_KEY), for /api/v1/admin only")


def require_operator(request: Request, settings: SettingsDep,
                     _scheme: Annotated[HTTPAuthorizationCredentials | None, Depends(operator)] = None) -> None:
    if not settings.operator_key:
        raise ApiError(403, "the admin API is off: set CCONG_OPERATOR_KEY on the service to use it", "Authorization")
    scheme, _, key = (request.headers.get("authorization") or "").partition(" ")
    given = hashlib.sha256(key.strip().encode()).digest()
    wanted = hashlib.sha256(settings.operator_key.encode()).digest()
    if scheme.lower() != "bearer" or not hmac.compare_digest(given, wanted):
        raise ApiError(401, "the admin API needs the operator key: Authorization: Bearer <CCONG_OPERATOR_KEY> (an "
                       "agency's key is not enough)", "Authorization", {"WWW-Authenticate": "Bearer"})


router = APIRouter(prefix="/admin", tags=["admin"], dependencies=[Depends(require_operator)])


def _agency_out(a: Agency, keys: list[ApiKey]) -> AgencyOut:
    return AgencyOut(id=a.id, name=a.name, created_at=a.created_at,
                     keys=[KeyOut(prefix=k.prefix, created_at=k.created_at, revoked_at=k.revoked_at) for k in keys])


def _find(agencies: Agencies, agency_id: str) -> AgencyOut | None:
    for a, keys in agencies.all():
        if a.id == agency_id:
            return _agency_out(a, keys)
    return None


def _one(agencies: Agencies, agency_id: str) -> AgencyOut:
    found = _find(agencies, agency_id)
    if found is None:
        raise ApiError(404, f"no agency with id '{agency_id}'", "agency_id")
    return found


@router.get("/agencies", response_model=AgencyList, summary="Every agency with its keys' prefixes")
def list_agencies(session: SessionDep) -> AgencyList:
    items = [_agency_out(a, k) for a, k in Agencies(session).all()]
    return AgencyList(items=items, total=len(items))


@router.post("/agencies", status_code=201, response_model=NewKey, summary="Create an agency and its first key")
def create_agency(body: AgencyCreate, session: SessionDep, response: Response) -> NewKey:
    agencies = Agencies(session)
    if agencies.by_name(body.name) is not None:
        raise ApiError(409, f"an agency named '{body.name}' exists already; choose another name", "name")
    agency, key = agencies.create(body.name)
    session.commit()
    response.headers["Location"] = f"/api/v1/admin/agencies/{agency.id}"
    created = _find(agencies, agency.id)  # just committed: agencies are never deleted, so no 404 here
    assert created is not None
    return NewKey(agency=created, key=key)


@router.post("/agencies/{agency_id}/keys", status_code=201, response_model=NewKey,
             summary="Rotate: a new key for the agency; its other keys are revoked")
def rotate_key(agency_id: str, session: SessionDep) -> NewKey:
    agencies = Agencies(session)
    _one(agencies, agency_id)
    key = agencies.rotate(agency_id)
    session.commit()
    return NewKey(agency=_one(agencies, agency_id), key=key)


@router.delete("/agencies/{agency_id}/keys/{prefix}", response_model=AgencyOut,
               summary="Revoke one key (by its prefix); requests with it answer 401 at once")
def revoke_key(agency_id: str, prefix: str, session: SessionDep) -> AgencyOut:
    agencies = Agencies(session)
    _one(agencies, agency_id)
    if agencies.revoke(agency_id, prefix) == 0:
        raise ApiError(404, f"agency '{agency_id}' has no active key with prefix '{prefix}'", "prefix")
    session.commit()
    return _one(agencies, agency_id)
