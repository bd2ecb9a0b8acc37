"""Freed memory kept in the process (glibc's mallopt), which the fast calibration solver sets: a freed
large block stays in the process for the next allocation instead of going back to the kernel."""

from __future__ import annotations

import ctypes.util
import platform
import subprocess
import sys

import pytest

PROBE = """
import os, sys
import numpy as np
from ccong.optimize.memory import keep_freed_memory
if sys.argv[1] == "keep":
    assert keep_freed_memory() is True
page = os.sysconf("SC_PAGE_SIZE")
def rss():
    return int(open("/proc/self/statm").read().split()[1]) * page
before = rss()
block = np.ones(64 << 17)  # 64 MiB, above glibc's largest default mmap threshold (32 MiB)
del block
print((rss() - before) >> 20)
"""


def _retained_mib(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True)
    return int(out.stdout.strip())


@pytest.mark.skipif(platform.system() != "Linux" or ctypes.util.find_library("c") is None, reason="glibc only")
def test_a_freed_large_block_stays_in_the_process_only_when_asked() -> None:
    assert _retained_mib("default") < 16  # glibc hands the mmapped block back on free
    assert _retained_mib("keep") >= 48  # kept in the heap for the next factorisation
