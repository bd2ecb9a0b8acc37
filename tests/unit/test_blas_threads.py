"""numpy's and scipy's BLAS on one thread for every analysis, not only after a screen (ccong.optimize.threads):
in a fresh process a full analysis leaves numpy's BLAS at one thread, and a screen after it (which loads
scipy.optimize's own OpenBLAS) leaves every BLAS library at one thread, so a worker's result depends neither on
the job it ran before nor on the core count (OpenBLAS's threads change the summation order, and spun a second
core under L-BFGS-B: the screen at peak 5500 took 1.74 CPU s against 1.06 with a different CC)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

CODE = """
import json
from threadpoolctl import threadpool_info
from ccong.analysis.engine import run_analysis
from ccong.analysis.options import AnalysisOptions
from ccong.builtin import synthetic_bottleneck

def blas():
    return {i["filepath"].rsplit("/", 1)[-1]: i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

seen = [blas()]
run_analysis(synthetic_bottleneck(5500, steps=20), AnalysisOptions(np=10, nc=5, fidelity="full"))
seen.append(blas())
run_analysis(synthetic_bottleneck(5500, steps=40), AnalysisOptions(np=10, nc=5, fidelity="screen"))
seen.append(blas())
print(json.dumps(seen))
"""


def test_every_analysis_runs_numpys_and_scipys_blas_on_one_thread() -> None:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2"}  # two threads at the start, on any machine
    env.pop("OMP_NUM_THREADS", None)
    out = subprocess.run([sys.executable, "-c", CODE], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    before, after_full, after_screen = json.loads(out.stdout.strip().splitlines()[-1])
    assert before and set(before.values()) == {2}, before
    assert after_full and set(after_full.values()) == {1}, after_full
    assert len(after_screen) > len(before), after_screen  # the screen loaded scipy's own BLAS
    assert set(after_screen.values()) == {1}, after_screen
