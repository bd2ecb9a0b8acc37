"""numpy's BLAS on one thread for every analysis, not only after a screen (ccong.optimize.threads): a full
analysis in a fresh process leaves it at one thread, so a worker's result does not depend on which job it ran
before (OpenBLAS's threads change the summation order)."""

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
    return sorted({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})

before = blas()
run_analysis(synthetic_bottleneck(5500, steps=20), AnalysisOptions(np=10, nc=5, fidelity="full"))
print(json.dumps([before, blas()]))
"""


def test_a_full_analysis_runs_numpys_blas_on_one_thread() -> None:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2"}  # two threads at the start, on any machine
    env.pop("OMP_NUM_THREADS", None)
    out = subprocess.run([sys.executable, "-c", CODE], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    before, after = json.loads(out.stdout.strip().splitlines()[-1])
    assert before == [2] and after == [1]
