"""``ccong serve`` and ``ccong agency``: the service's commands.

- ``ccong serve [--host 127.0.0.1] [--port 8000] [--require-keys] [--workers N]``: the REST service and the
  dashboard (N API processes in production mode).
  With no environment it is the embedded default: SQLite file ./ccong.db, migrations applied, jobs in a
  local process pool. With ``CCONG_BROKER_URL`` set it is the production API (jobs go to Celery workers)
  and it refuses an unmigrated database, printing the ``alembic upgrade head`` command.
- ``ccong agency create NAME``: a new agency; its API key alone on stdout (shown once; stored hashed), the
  message on stderr, so ``KEY=$(ccong agency create NAME)`` works. ``ccong agency list [--json]``,
  ``ccong agency revoke NAME [--key PREFIX]``, ``ccong agency rotate NAME`` (a new key on stdout, the old
  ones revoked).

``python -m ccong.cli.service serve ...`` runs these commands alone (the tests and benchmarks start the
service that way).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from typing import Any

from ccong.cli.common import Subparsers, run_command
from ccong.settings import Settings


def register(subparsers: Subparsers) -> None:
    serve = subparsers.add_parser(
        "serve",
        help="start the REST service and the dashboard (embedded default: SQLite + local job pool)",
        description="Start the ccong REST service. Settings come from CCONG_* variables (docs/service.md): "
        "CCONG_DATABASE_URL (default sqlite:///./ccong.db), CCONG_BROKER_URL (unset = jobs run in this process's "
        "pool), CCONG_REQUIRE_KEYS.",
    )
    serve.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    serve.add_argument("--require-keys", action="store_true", help="every request needs 'Authorization: Bearer KEY'")
    serve.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    serve.add_argument("--workers", type=int, default=1, metavar="N",
                       help="API processes (production mode only: the embedded job pool lives in its one process)")
    serve.set_defaults(func=cmd_serve)

    agency = subparsers.add_parser("agency", help="manage agencies (tenants) and their API keys")
    sub = agency.add_subparsers(dest="agency_command", required=True)
    create = sub.add_parser("create", help="create an agency and print its API key alone on stdout (shown once): "
                            "KEY=$(ccong agency create NAME)")
    create.add_argument("name")
    create.set_defaults(func=cmd_agency_create)
    listing = sub.add_parser("list", help="the agencies, with their keys' prefixes and whether they are revoked")
    listing.add_argument("--json", action="store_true", help="one JSON document on stdout")
    listing.set_defaults(func=cmd_agency_list)
    revoke = sub.add_parser("revoke", help="revoke an agency's API keys (all, or the one with --key PREFIX)")
    revoke.add_argument("name")
    revoke.add_argument("--key", metavar="PREFIX", help="revoke only this key (its prefix, as `agency list` shows)")
    revoke.set_defaults(func=cmd_agency_revoke)
    rotate = sub.add_parser("rotate", help="a new API key for an agency, printed alone on stdout; its other keys "
                            "are revoked")
    rotate.add_argument("name")
    rotate.set_defaults(func=cmd_agency_rotate)


def _describe(settings: Settings, host: str, port: int) -> str:
    from sqlalchemy.engine import make_url

    from ccong.webhooks.egress import AllowList

    url = make_url(settings.database_url)
    db = f"SQLite file {url.database}" if settings.is_sqlite else url.render_as_string(hide_password=True)
    jobs = (f"jobs in a local pool of {settings.local_workers} process(es)" if settings.embedded
            else f"jobs on Celery workers via {make_url(settings.broker_url or '').render_as_string(hide_password=True)}")
    keys = ("API keys required (Authorization: Bearer KEY)" if settings.require_keys
            else f"no API keys: every request acts for the local agency '{settings.local_agency}'")
    mode = "embedded" if settings.embedded else "production"
    if not settings.embedded and not settings.require_keys:
        keys += " (WARNING: a production service without keys; set CCONG_REQUIRE_KEYS=true or --require-keys)"
    lines = [f"ccong serve: {mode} mode; database: {db}; {jobs}; {keys}",
             f"ccong serve: dashboard http://{host}:{port}/  API http://{host}:{port}/api/v1  docs http://{host}:{port}/docs"]
    allow = AllowList.parse(settings.webhook_allow)
    if allow:
        lines.append(f"ccong serve: webhooks may also reach {allow.describe()} (CCONG_WEBHOOK_ALLOW), although not "
                     "globally routable; every other loopback, private, link-local or metadata address is refused")
    if settings.webhook_proxy:
        proxy = settings.webhook_proxy.rsplit("@", 1)[-1]  # never print a proxy's password
        lines.append(f"ccong serve: webhooks go through the proxy {proxy} (CCONG_WEBHOOK_PROXY)")
    return "\n".join(lines)


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from ccong.api.app import create_app
    from ccong.db.migrate import NotMigrated

    settings = Settings()
    if args.require_keys:
        settings = settings.model_copy(update={"require_keys": True})
    try:
        app = create_app(settings)
    except NotMigrated as e:
        print(f"ccong serve: refusing to start: {e}", file=sys.stderr)
        return 2
    workers = int(getattr(args, "workers", 1))
    if workers < 1 or (workers > 1 and settings.embedded):
        why = ("--workers: give 1 or more" if workers < 1 else
               "--workers: the embedded service runs its jobs in its own process pool, so it is one process; "
               "for several API processes set CCONG_BROKER_URL and run `celery -A worker.celery_app worker`")
        print(f"ccong serve: {why}", file=sys.stderr)
        return 2
    print(_describe(settings, args.host, args.port) + (f"\nccong serve: {workers} API processes" if workers > 1
                                                       else ""), flush=True)
    if workers == 1:
        uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level)
        return 0
    # each process builds its own app (engine, caches, reaper, webhook thread: all safe side by side, their
    # writes are compare-and-set) from the environment, which the flags are put into
    del app
    if args.require_keys:
        os.environ["CCONG_REQUIRE_KEYS"] = "true"
    uvicorn.run("ccong.api.app:create_app_from_env", factory=True, workers=workers, host=args.host, port=args.port,
                log_level=args.log_level)
    return 0


def _agency_settings(command: str) -> Settings | None:
    """The settings, with the database migrated (embedded) or checked; None (after saying why) if not."""
    from ccong.db.migrate import NotMigrated, prepare_database

    settings = Settings()
    try:
        prepare_database(settings)
    except NotMigrated as e:
        print(f"ccong agency {command}: {e}", file=sys.stderr)
        return None
    return settings


def cmd_agency_create(args: argparse.Namespace) -> int:
    """The key alone on stdout (so that KEY=$(ccong agency create NAME) works); the message on stderr."""
    from ccong.db.repo import Agencies
    from ccong.db.session import session_scope

    settings = _agency_settings("create")
    if settings is None:
        return 2
    with session_scope(settings.database_url) as s:
        repo = Agencies(s)
        if repo.by_name(args.name) is not None:
            print(f"ccong agency: an agency named '{args.name}' exists already; choose another name, or give it a "
                  f"new key with `ccong agency rotate {args.name}`", file=sys.stderr)
            return 1
        agency, key = repo.create(args.name)
    print(f"agency '{args.name}' created (id {agency.id}); its API key is on stdout, shown this once: store it now",
          file=sys.stderr)
    print(key, flush=True)
    return 0


def cmd_agency_list(args: argparse.Namespace) -> int:
    import json

    from ccong.db.repo import Agencies
    from ccong.db.session import session_scope

    settings = _agency_settings("list")
    if settings is None:
        return 2
    with session_scope(settings.database_url) as s:
        rows: list[dict[str, Any]] = [{"name": a.name, "id": a.id, "created_at": a.created_at.isoformat(),
                 "keys": [{"prefix": k.prefix, "created_at": k.created_at.isoformat(),
                           "revoked_at": k.revoked_at.isoformat() if k.revoked_at else None} for k in keys]}
                for a, keys in Agencies(s).all()]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{'name':30} {'id':32} {'active keys':24} revoked")
    for r in rows:
        active = [k["prefix"] for k in r["keys"] if k["revoked_at"] is None]
        revoked = sum(1 for k in r["keys"] if k["revoked_at"] is not None)
        print(f"{r['name']:30} {r['id']:32} {', '.join(active) or '-':24} {revoked}")
    return 0


def _with_agency(command: str, name: str, act: Callable[[Any, Any], Any]) -> tuple[int, Any]:
    """Run ``act(repo, agency)`` on the agency named ``name`` in one session; (exit status, its result)."""
    from ccong.db.repo import Agencies
    from ccong.db.session import session_scope

    settings = _agency_settings(command)
    if settings is None:
        return 2, None
    with session_scope(settings.database_url) as s:
        repo = Agencies(s)
        agency = repo.by_name(name)
        if agency is None:
            print(f"ccong agency {command}: no agency named '{name}' (see `ccong agency list`)", file=sys.stderr)
            return 1, None
        return 0, act(repo, agency)


def cmd_agency_revoke(args: argparse.Namespace) -> int:
    status, n = _with_agency("revoke", args.name, lambda repo, agency: repo.revoke(agency.id, args.key))
    if status:
        return status
    if n == 0:
        which = f"no active key with prefix '{args.key}'" if args.key else "no active key"
        print(f"ccong agency revoke: agency '{args.name}' has {which} (see `ccong agency list`)", file=sys.stderr)
        return 1
    print(f"agency '{args.name}': {n} key(s) revoked; requests with them now answer 401", file=sys.stderr)
    return 0


def cmd_agency_rotate(args: argparse.Namespace) -> int:
    status, key = _with_agency("rotate", args.name, lambda repo, agency: repo.rotate(agency.id))
    if status:
        return status
    print(f"agency '{args.name}': new API key on stdout, shown this once; its previous keys are revoked",
          file=sys.stderr)
    print(key, flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m ccong.cli.service serve ...`` (the same subcommands without the rest of the CLI)."""
    parser = argparse.ArgumentParser(prog="ccong")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return run_command(args.func, args)


if __name__ == "__main__":
    raise SystemExit(main())
