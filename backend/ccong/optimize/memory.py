"""Keeping freed memory in the process for the next factorisation (glibc's ``mallopt``).

MUMPS allocates its frontal matrices anew at every factorisation and frees them after. Blocks above
glibc's mmap threshold go back to the kernel on free and come back as fresh zeroed pages on the next
allocation: on I-24 11/30's calibration NLP that was 13 s of system time in a 98 s fit. Raising the mmap
and trim thresholds keeps those blocks in the heap. The setting is process-wide and lasts until the process
ends; on a C library other than glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: blocks up to this size come from the heap and stay there once freed (above MUMPS's whole workspace for a
#: calibration); glibc versions that cap the threshold at 32 MiB get that cap
KEPT_BYTES = 1 << 30
_CAPPED_BYTES = 32 << 20


@functools.cache
def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds to :data:`KEPT_BYTES` (once per process). True if set."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    kept = bool(mallopt(_M_MMAP_THRESHOLD, KEPT_BYTES)) or bool(mallopt(_M_MMAP_THRESHOLD, _CAPPED_BYTES))
    return kept and bool(mallopt(_M_TRIM_THRESHOLD, KEPT_BYTES))
