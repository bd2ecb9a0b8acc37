"""The app factory: ``create_app(settings)``.

Start-up: the database is migrated (embedded mode) or checked (production: refuses an unmigrated
database and names the command); the local agency exists; the job queue (Celery, or the embedded
process pool) and the stale-job reaper start. The dashboard (``frontend/``) is served at ``/``.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from ccong.api.http import errors, guard, idempotency, offload, openapi
from ccong.api.http.body_limit import BodyLimit
from ccong.api.routes import (
    admin,
    analyses,
    charts,
    corridors,
    evaluations,
    health,
    meta,
    stations,
    studies,
    sweeps,
    webhooks,
)
from ccong.api.services.study_refine import refine_pass
from ccong.db import migrate
from ccong.db.session import get_engine, get_sessionmaker, use_pool_size
from ccong.jobs import store
from ccong.jobs.periodic import PeriodicThread
from ccong.jobs.queue import make_queue
from ccong.jobs.reaper import ReaperThread
from ccong.settings import Settings
from ccong.webhooks import egress
from ccong.webhooks.delivery import WebhookThread

log = logging.getLogger("ccong.api")
API_PREFIX = "/api/v1"
#: every resource's router, served under API_PREFIX in this order (the order of the OpenAPI document's paths)
RESOURCE_ROUTERS = [corridors.router, analyses.router, sweeps.router, charts.router, evaluations.router,
                    stations.router, studies.router, admin.router, webhooks.router, meta.router]


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: Settings = app.state.settings
    queue = make_queue(settings)
    app.state.queue = queue
    if settings.embedded:  # the pool is new: send it the jobs a previous run left queued
        for analysis_id in store.queued_ids(settings.database_url):
            queue.enqueue(analysis_id)
    reaper = ReaperThread.from_settings(settings, queue)
    reaper.start()
    maker = app.state.sessionmaker  # screen, then refine (issue 30): a study's refined days once its screens end
    waiting: dict[str, float] = {}  # studies whose refined days wait for their agency's quota, until when
    refiner = PeriodicThread("ccong-study-refine", lambda: refine_pass(maker, settings, queue, waiting))
    refiner.start()
    deliveries = WebhookThread(app.state.sessionmaker, app.state.egress)
    app.state.webhooks = deliveries
    deliveries.start()
    if app.state.egress.allow:
        log.warning("ccong service: webhooks may also reach %s (CCONG_WEBHOOK_ALLOW), although not globally "
                    "routable", app.state.egress.allow.describe())
    log.info(
        "ccong service: %s mode, database %s, %s",
        "embedded" if settings.embedded else "production",
        app.state.engine.url.render_as_string(hide_password=True),
        "API keys required" if settings.require_keys
        else f"no API keys required: every request acts for the local agency '{settings.local_agency}'",
    )
    try:
        yield
    finally:
        deliveries.stop()
        refiner.stop()
        reaper.stop()
        offload.close()
        queue.close()


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    # Under load a read needs ~2 ms of CPU and waited up to 5 ms (Python's hand-over) at each switch behind
    # requests that compute; bench_load at 1 ms: p50 18-35 ms against 38-45, the 200 analyses in 198-278 s
    # against 342-395 (docs/service.md)
    sys.setswitchinterval(settings.gil_switch_interval_s)
    use_pool_size(settings.database_url, settings.db_pool_size)  # the reaper and job store share the pool
    local_agency_id = migrate.prepare_database(settings)
    app = FastAPI(
        title="ccong",
        version="0.1.0",
        summary="Controllable congestion analyses as jobs: corridors, scenarios, analyses, sweeps, figures",
        lifespan=_lifespan,
        docs_url="/docs",
        openapi_url="/openapi.json",
        generate_unique_id_function=lambda route: route.name,  # short operationIds: create_analysis, ...
    )
    app.state.settings = settings
    app.state.engine = get_engine(settings.database_url)
    app.state.sessionmaker = get_sessionmaker(settings.database_url)
    app.state.local_agency_id = local_agency_id
    #: where callback URLs may point: checked at submission (422) and at every delivery (its resolver is the
    #: one place a test answers for DNS)
    app.state.egress = egress.EgressPolicy.from_settings(settings)
    errors.install(app)
    guard.install_log_record_ids()
    app.add_middleware(idempotency.Idempotency)  # innermost: sees only bodies the guards let through
    app.add_middleware(guard.RouteGuard)  # inside BodyLimit: it reads bodies already bounded
    app.add_middleware(BodyLimit, settings=settings)
    app.add_middleware(guard.RequestId)  # outermost: every answer, a 413 too, carries the id
    routers = [(API_PREFIX, r) for r in RESOURCE_ROUTERS] + [("", health.router)]
    for prefix, r in routers:
        app.include_router(r, prefix=prefix)
    app.state.routers = routers  # (prefix, router) of every route, for the guard's table and the tests
    app.state.routes = guard.route_table(routers)
    openapi.install(app, settings)
    _install_vendor(app)
    static = settings.static_dir
    if static is not None and (static / "index.html").is_file():
        app.mount("/", StaticFiles(directory=static, html=True), name="dashboard")
    else:
        @app.get("/", include_in_schema=False)
        def root() -> JSONResponse:
            return JSONResponse({"message": "ccong service; the dashboard is not installed (frontend/index.html). "
                                 "API under /api/v1, docs at /docs"})
    return app


def _install_vendor(app: FastAPI) -> None:
    """plotly.js for the dashboard, from the installed plotly package (no separate download or build);
    registered before the static mount at / so that the mount does not shadow it."""
    import plotly

    bundle = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"

    @app.get("/vendor/plotly.min.js", include_in_schema=False)
    def plotly_js() -> FileResponse:
        return FileResponse(bundle, media_type="text/javascript",
                            headers={"Cache-Control": "public, max-age=86400"})


def create_app_from_env() -> FastAPI:
    """For ``uvicorn --factory ccong.api.app:create_app_from_env``."""
    return create_app(Settings())
