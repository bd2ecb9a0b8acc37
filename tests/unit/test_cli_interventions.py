"""``--interventions``, ``--measure`` and ``--bound`` from the command line, as other tools call them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def ccong(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "ccong.cli", *args], capture_output=True, text=True, timeout=timeout)


SHORT = ("--steps", "40", "--np", "10", "--nc", "5", "--json", "--quiet")


def test_merge_with_speed_limits_and_ramp_metering_reports_congestion_and_co2(tmp_path: Path) -> None:
    runs = {}
    for names in ("vsl", "vsl,rm"):
        proc = ccong("run", "synthetic-merge", "--interventions", names, *SHORT, "--out", str(tmp_path / names))
        assert proc.returncode == 0, proc.stderr
        runs[names] = json.loads(proc.stdout)
    for names, s in runs.items():
        assert {"controllable_congestion", "controllable_co2", "controllable_fuel", "measures", "bound"} <= s.keys()
        assert s["interventions"] == names.split(",")
        assert s["measures"]["co2"]["unit"] == "kg"
    assert (tmp_path / "vsl,rm" / "ramp_rates.csv").stat().st_size > 0
    assert (tmp_path / "vsl,rm" / "ramp_queue_controlled.csv").stat().st_size > 0
    assert not (tmp_path / "vsl" / "ramp_rates.csv").exists()


def test_measure_co2_optimises_co2() -> None:
    proc = ccong("run", "synthetic-merge", "--interventions", "vsl,rm", "--measure", "co2", *SHORT)
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["measure"] == "co2" and s["bound"]["measure"] == "co2"
    assert s["bound"]["mpc"] == s["controllable_co2"]
    # the delay-optimal plans of the same interventions are plans for CO2 too: the reported one is no worse
    labels = [c["label"] for c in s["candidates"]]
    assert labels == ["vsl,rm / co2", "vsl / co2", "rm / co2", "vsl,rm / tts", "vsl / tts", "rm / tts", "no-control"]
    assert s["controllable_co2"] >= max(c["controllable"]["co2"] for c in s["candidates"]) - 1e-12


def test_unknown_intervention_or_measure_is_refused_naming_the_choices() -> None:
    proc = ccong("run", "synthetic-merge", "--interventions", "vsl,tolls", *SHORT)
    assert proc.returncode == 2
    assert "tolls" in proc.stderr and "vsl" in proc.stderr and "Traceback" not in proc.stderr
    proc = ccong("run", "synthetic-merge", "--measure", "noise", *SHORT)
    assert proc.returncode == 2
    assert "noise" in proc.stderr and "co2" in proc.stderr and "Traceback" not in proc.stderr


def test_metering_a_corridor_without_ramp_capacities_says_which_field_to_set() -> None:
    proc = ccong("run", "synthetic-bottleneck", "--interventions", "rm", *SHORT)
    assert proc.returncode == 2
    assert "capacity_veh_h" in proc.stderr and "Traceback" not in proc.stderr
