"""The solver processes' CPU priority, below the API's.

``os.nice`` alone does not do it on Linux with autogroup scheduling (``/proc/sys/kernel/sched_autogroup_enabled``
= 1, the default of many kernels, this machine's included): the scheduler first shares the CPU equally between
sessions (one autogroup per session), and only then by nice within a session. A Celery worker started in a
session of its own (by systemd-less scripts, `setsid`, or a supervisor that starts each program apart) so
competed with the API as an equal, whatever its nice. Measured here (`bench/bench_load.py` topology, three
busy processes at nice +10 in their own sessions): a 5 ms probe took p50 34.7 / p99 55.8 ms with nice alone,
10.1 / 22.8 ms with the processes' autogroup at nice +10 too.

So a solver process also lowers its autogroup, but only when the session is the worker's own (the process
or its parent, the worker's main process, leads it): an autogroup's nice applies to every process of the
session, and a worker that shares a session with the API must not lower the API with it.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

log = logging.getLogger("ccong.jobs.priority")

#: how much lower than the API the solver processes run (os.nice increment), Celery's and the embedded pool's
SOLVER_NICENESS = 10

AUTOGROUP_ENABLED = Path("/proc/sys/kernel/sched_autogroup_enabled")
OWN_AUTOGROUP = Path("/proc/self/autogroup")


def autogroup_nice(pid: int | str = "self") -> int | None:
    """The nice value of a process's autogroup ("/autogroup-42 nice 10"), or None where there is none."""
    try:
        text = Path(f"/proc/{pid}/autogroup").read_text()
    except OSError:
        return None
    words = text.split()
    return int(words[-1]) if len(words) >= 3 and words[-2] == "nice" else None


def _autogroups_enabled() -> bool:
    try:
        return AUTOGROUP_ENABLED.read_text().strip() == "1"
    except OSError:
        return False


def lower_cpu_priority(niceness: int) -> None:
    """Run this process ``niceness`` below the API: its nice and, where the scheduler shares the CPU by
    session and the session is this worker's own, its session's autogroup. Where either is not permitted
    the process runs at the priority it has, and the log says why."""
    if niceness <= 0:
        return
    try:
        os.nice(niceness)
    except OSError:
        log.warning("could not lower the solver process's CPU priority (os.nice %d not permitted)", niceness)
        return
    if not _autogroups_enabled():
        return
    session = os.getsid(0)
    if session not in (os.getpid(), os.getppid()):
        log.warning("the solver process shares session %d with other programs: with autogroup scheduling its "
                    "nice does not lower it below an API in another session; start the worker in a session of "
                    "its own (`setsid celery -A worker.celery_app worker ...`)", session)
        return
    current = autogroup_nice()
    if current is not None and current >= niceness:
        return
    try:
        OWN_AUTOGROUP.write_text(str(niceness))
    except OSError as e:
        log.warning("could not lower the worker session's autogroup priority: %s", e)
