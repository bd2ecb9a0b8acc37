"""A study through the service: POST /api/v1/studies with 11/30 and synthetic days (tests/ccong_testkit/study_days.py),
run by 1, then 2, Celery workers on PostgreSQL + Redis; then, on the 2-worker service, the same study
re-submitted with one day added (the other days are linked by their content key, one day is computed).

    python bench/bench_service_study.py                            # 120-step days, Np 20, Nc 5
    python bench/bench_service_study.py --steps 40 --np 10        # reduced

Each day's job calibrates the day, then runs its analysis (as `ccong study` does); --given-params puts 11/30's
calibrated parameters (cut to --steps) beside every day's fields instead, so a job is the analysis alone (a
synthetic day may then diverge under 11/30's model and fail: at 60 steps 2022-12-05 does, a failed day that the
re-submission computes again). Prints wall seconds of each study (from the POST to its end), the speed-up of 2 workers and the
re-submission's time against the mean day's; the CC of every day must be the same in every run. Each worker
count gets a fresh database and its own Redis queue. Synthetic days are fixtures, not observations.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
import zipfile
from pathlib import Path
from typing import Any

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO / "bench"))

from bench_service_sweep import (  # noqa: E402
    drop_database,
    free_port,
    fresh_database,
    spawn,
    spawn_worker,
    stop,
    wait_healthy,
)
from ccong_testkit.observed import truncated_i24  # noqa: E402
from ccong_testkit.study_days import STUDY_DAYS, make_day  # noqa: E402


def day_parts(root: Path, steps: int, calibrate: bool) -> list[tuple[str, tuple[str, bytes, str]]]:
    fields, params = truncated_i24(root / "src", steps=steps)
    real = root / "days" / "i24-westbound-2022-11-30"
    shutil.copytree(fields, real)
    parts = []
    for folder in [real] + [make_day(spec, root / "days", steps) for spec in STUDY_DAYS]:
        if not calibrate:
            shutil.copyfile(params, folder / "params.json")
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z:
            for p in sorted(folder.iterdir()):
                z.write(p, p.name)
        parts.append(("days", (f"{folder.name}.zip", buf.getvalue(), "application/zip")))
    return parts


def run_study(base: str, parts: list[Any], options: dict[str, Any], timeout: float) -> tuple[float, dict[str, Any]]:
    t0 = time.monotonic()
    r = httpx.post(base + "/api/v1/studies", files=parts, data={"options": json.dumps(options)}, timeout=120)
    r.raise_for_status()
    sid = r.json()["id"]
    while True:
        study = httpx.get(f"{base}/api/v1/studies/{sid}", timeout=60).json()
        if study["status"] not in ("queued", "running"):
            return time.monotonic() - t0, study
        if time.monotonic() - t0 > timeout:
            raise SystemExit(f"the study did not finish in {timeout} s: {study['counts']}")
        time.sleep(0.5)


def service(n_workers: int, args: argparse.Namespace, logs: Path) -> tuple[str, list[Any], str]:
    url = fresh_database(args.pg_admin)
    queue = f"ccong-bench-{uuid.uuid4().hex[:6]}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("CCONG_")}
    env.update(CCONG_DATABASE_URL=url, CCONG_BROKER_URL=args.redis, CCONG_QUEUE_NAME=queue, PYTHONUNBUFFERED="1")
    port = free_port()
    procs = [spawn([sys.executable, "-m", "ccong.cli.service", "serve", "--port", str(port), "--log-level", "warning"],
                   env, logs / f"api-{n_workers}.log")]
    base = f"http://127.0.0.1:{port}"
    wait_healthy(base, procs[0], f"{logs}/api-{n_workers}.log")
    for i in range(n_workers):
        procs.append(spawn_worker(queue, f"bench{i}", env, logs / f"worker-{n_workers}-{i}.log"))
    ready = time.monotonic() + 120
    while time.monotonic() < ready:
        out = subprocess.run([sys.executable, "-m", "celery", "-A", "worker.celery_app", "inspect", "ping",
                              "--timeout", "2"], env=env, cwd=REPO, capture_output=True, text=True)
        if out.stdout.count("pong") >= n_workers:
            break
    return base, procs, url


def cc_of(study: dict[str, Any]) -> dict[str, float | None]:
    return {row["date"]: row["controllable_congestion"] for row in study["table"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--np", type=int, default=20)
    ap.add_argument("--nc", type=int, default=5)
    ap.add_argument("--given-params", action="store_true", help="11/30's parameters beside every day: no calibration")
    ap.add_argument("--pg-admin", default=os.environ.get("CCONG_TEST_PG_ADMIN",
                                                         "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"))
    ap.add_argument("--redis", default=os.environ.get("CCONG_BENCH_REDIS", "redis://127.0.0.1:6379/12"))
    ap.add_argument("--timeout", type=float, default=3 * 3600)
    args = ap.parse_args(argv)
    logs = Path(tempfile.mkdtemp(prefix="ccong-bench-study-"))
    parts = day_parts(logs / "data", args.steps, not args.given_params)
    options = {"analysis": {"np": args.np, "nc": args.nc}}
    first, added = parts[:-2] + parts[-1:], parts  # the re-submission adds the mild day (STUDY_DAYS[2])
    out: dict[str, Any] = {"days": len(first), "steps": args.steps, "np": args.np, "nc": args.nc,
                           "calibrate": not args.given_params, "cpus": os.cpu_count(), "load": os.getloadavg()[0]}
    ccs = []
    for n in (1, 2):
        base, procs, url = service(n, args, logs)
        try:
            wall, study = run_study(base, first, options, args.timeout)
            out[f"workers_{n}_s"] = round(wall, 1)
            out[f"workers_{n}_status"] = study["status"]
            ccs.append(cc_of(study))
            if n == 2:
                wall2, again = run_study(base, added, options, args.timeout)
                out["resubmission_s"] = round(wall2, 1)
                out["resubmission_reused"] = [d["reused"] for d in again["days"]]
                ccs.append({k: v for k, v in cc_of(again).items() if k in ccs[0]})
        finally:
            for p in reversed(procs):
                stop(p)
            drop_database(args.pg_admin, url)
    out["speedup_2_vs_1"] = round(out["workers_1_s"] / out["workers_2_s"], 2)
    out["mean_day_1_worker_s"] = round(out["workers_1_s"] / len(first), 1)
    out["same_cc_in_every_run"] = all(c == ccs[0] for c in ccs)
    out["cc"] = ccs[-1]
    print(json.dumps(out, indent=1))
    return 0 if out["same_cc_in_every_run"] and out["workers_2_status"] == "succeeded" else 1


if __name__ == "__main__":
    raise SystemExit(main())
