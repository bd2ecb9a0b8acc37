"""What the benchmarks count as a run's cost: CPU seconds of the process and of the children it waited for
(the C compiler the screen starts to compile its window functions, ``ccong.optimize.compiled``)."""

from __future__ import annotations

import os
import tempfile


def cpu_seconds() -> float:
    """User + system CPU seconds of this process (all threads) and of its finished children."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def fresh_compile_cache(keep: bool) -> str:
    """Point ``CCONG_COMPILE_CACHE`` at an empty folder (unless ``keep``), so each run pays its compiles;
    worker processes started after this inherit it. Returns the folder."""
    if keep:
        from ccong.optimize.compiled import cache_dir

        return str(cache_dir())
    folder = tempfile.mkdtemp(prefix="ccong-bench-cc-")
    os.environ["CCONG_COMPILE_CACHE"] = folder
    return folder
