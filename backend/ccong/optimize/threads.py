"""numpy's and scipy's BLAS on one thread for every engine call of a process (an analysis at either fidelity, a
calibration), set once at the first: the engine's arrays are tiny (a corridor's segments, a window's
controls), so OpenBLAS's threads only spin another core, and they change the summation order (CC 54.2923 %
against 54.2856 % on one thread at peak 5500, issue 30). Set at every entry rather than by the screen alone, a
result depends neither on the machine's core count nor on which job a worker ran before it. IPOPT's MUMPS
has its own BLAS (casadi's), whose threads each solver profile sets (``casadi_backend.set_blas_threads``)."""

from __future__ import annotations

from typing import Any

from threadpoolctl import threadpool_info, threadpool_limits

_LIMITED: list[Any] = []


def one_blas_thread() -> None:
    """numpy's and scipy's BLAS on one thread in this process, from now on. A limit reaches only the libraries
    loaded when it is set, and scipy's own OpenBLAS loads with scipy.optimize, after numpy's: so each call
    limits any BLAS library not on one thread yet (0.5 ms to look). Limited once at an analysis's start, before
    the screen had imported scipy.optimize, L-BFGS-B ran on two threads: peak 5500's screen 54.2694 % in 1.74 CPU s
    against 54.0913 % in 1.06 s."""
    if any(lib.get("user_api") == "blas" and lib.get("num_threads") != 1 for lib in threadpool_info()):
        _LIMITED.append(threadpool_limits(limits=1, user_api="blas"))
