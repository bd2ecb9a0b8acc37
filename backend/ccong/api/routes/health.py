"""GET /healthz: the database (and its migration) and the broker (or the embedded pool)."""

from __future__ import annotations

from typing import Any

from alembic.runtime.migration import MigrationContext
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from ccong.api.schemas.health import HealthOut
from ccong.db.migrate import head_revision

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="Database and broker health (503 when either is down)", response_model=HealthOut,
            responses={503: {"model": HealthOut, "description": "the database or the broker is down"}})
def healthz(request: Request) -> JSONResponse:
    state = request.app.state
    settings = state.settings
    db: dict[str, Any] = {"dialect": state.engine.dialect.name}
    try:
        with state.engine.connect() as conn:
            db["migration"] = MigrationContext.configure(conn).get_current_revision()
        # the code's head is read once: parsing every migration script per request made /healthz slow
        if getattr(state, "migration_head", None) is None:
            state.migration_head = head_revision(settings.migrations_dir)
        db["ok"] = db["migration"] == state.migration_head
        if not db["ok"]:
            db["error"] = "the database is not at the migration head: run `alembic upgrade head`"
    except Exception as e:
        db.update(ok=False, error=f"{type(e).__name__}: {e}")
    broker = state.queue.health()
    ok = bool(db["ok"] and broker.get("ok"))
    body = {
        "status": "ok" if ok else "unavailable",
        "mode": "embedded" if settings.embedded else "production",
        "require_keys": settings.require_keys,
        "database": db,
        "broker": broker,
    }
    return JSONResponse(body, status_code=200 if ok else 503)
