"""CasADi functions compiled to machine code, where a C compiler is installed (issue 30, the screen).

CasADi's virtual machine interprets a function's operations one by one; the same function written out as
C by CasADi's code generator and compiled runs the same operations in the same order, so its values are
equal (tests/unit/test_compiled.py checks them to the last bit on a window of the screen). The C of one
condensed window (a loop over METANET's step and its adjoint) is ~100 KB and compiles in ~0.3 s at -O1;
the shared object is kept in a cache folder under the hash of its source, so a corridor's windows compile
once per machine. Without a compiler, or when compiling fails, the function is used as it is (slower,
the same numbers).
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

#: -O1: measured on the screen's window function (peak 5500): 0.32 s to compile against 0.44 s at -O2,
#: the same speed of evaluation (0.31 against 0.30 ms per value and gradient)
FLAGS = ("-O1", "-shared", "-fPIC")
_LOADED: dict[str, ca.Function] = {}


def compiler() -> str | None:
    """The C compiler to use: ``CCONG_CC`` (empty = none), else gcc or cc on the PATH."""
    chosen = os.environ.get("CCONG_CC")
    if chosen is not None:
        return shutil.which(chosen) if chosen else None
    return shutil.which("gcc") or shutil.which("cc")


def cache_dir() -> Path:
    """Where compiled functions are kept: ``CCONG_COMPILE_CACHE``, else the user's cache folder."""
    base = os.environ.get("CCONG_COMPILE_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "ccong", "casadi")
    return Path(base)


def compiled(fn: ca.Function) -> ca.Function:
    """``fn`` compiled (same name, inputs and outputs), or ``fn`` itself where no compiler is at hand."""
    cc = compiler()
    if cc is None:
        return fn
    with tempfile.TemporaryDirectory(prefix="ccong-cg-") as tmp:
        gen = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
        gen.add(fn)
        gen.generate(tmp + os.sep)
        source = Path(tmp, f"{fn.name()}.c").read_bytes()
    digest = hashlib.sha256(source + " ".join(FLAGS).encode()).hexdigest()[:24]
    if digest in _LOADED:
        return _LOADED[digest]
    target = cache_dir() / f"{fn.name()}-{digest}.so"
    try:
        if not target.exists():
            _build(cc, source, target, fn.name())
        loaded = ca.external(fn.name(), str(target))
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        log.warning("compiling %s failed (%s): using CasADi's interpreter", fn.name(), exc)
        return fn
    _LOADED[digest] = loaded
    return loaded


def _build(cc: str, source: bytes, target: Path, name: str) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="ccong-cc-", dir=target.parent) as tmp:
        c_file, so_file = Path(tmp, f"{name}.c"), Path(tmp, f"{name}.so")
        c_file.write_bytes(source)
        subprocess.run([cc, *FLAGS, str(c_file), "-o", str(so_file)], check=True, capture_output=True, timeout=300)
        os.replace(so_file, target)  # atomic: a concurrent worker sees the whole file or none
