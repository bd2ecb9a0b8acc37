"""The ``ccong`` command line, run as other tools run it (a subprocess, JSON on stdout)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from ccong.analysis.screen import SCREEN_ERROR_POINTS
from ccong.analysis.sweeps import FIDELITY_KEYS, ROW_KEYS

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
RUN_KEYS = {
    "uncontrolled_tts_veh_h", "controlled_tts_veh_h", "freeflow_tts_veh_h", "uncontrolled_delay_veh_h",
    "controlled_delay_veh_h", "controllable_congestion", "tt_reduced_per_vehicle_min", "vehicles", "windows",
    "windows_failed", "backend", "wall_s",
}


def ccong(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "ccong.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_run_json_and_outputs(tmp_path: Path) -> None:
    proc = ccong("run", "synthetic-bottleneck", "--peak-demand", "5500", "--steps", "30", "--np", "10", "--nc", "5",
                 "--json", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert RUN_KEYS <= summary.keys()
    assert summary["windows"] == 6 and summary["backend"] == "casadi"
    assert "windows" in proc.stderr  # the progress bar
    assert json.loads((tmp_path / "result.json").read_text()) == summary
    for name in ("time-space.html", "speed-limits.html", "speed_controlled.csv", "speed_limits.csv"):
        assert (tmp_path / name).stat().st_size > 0
    limits = np.loadtxt(tmp_path / "speed_limits.csv", delimiter=",")
    assert limits.shape == (30, 15)


def test_simulate_an_agencys_own_plan(tmp_path: Path) -> None:
    free = json.loads(ccong("simulate", "synthetic-bottleneck", "--steps", "60", "--json").stdout)
    plan = tmp_path / "plan.csv"
    np.savetxt(plan, np.full((60, 15), 60.0), delimiter=",", header=",".join(f"seg{i}" for i in range(10, 25)))
    proc = ccong("simulate", "synthetic-bottleneck", "--steps", "60", "--speed-limits", str(plan), "--json",
                 "--out", str(tmp_path / "out"))
    assert proc.returncode == 0, proc.stderr
    slowed = json.loads(proc.stdout)
    assert slowed["tts_veh_h"] > free["tts_veh_h"] == free["uncontrolled_tts_veh_h"]
    assert (tmp_path / "out" / "time-space.html").exists()


def test_a_bad_plan_names_the_row_and_the_fix(tmp_path: Path) -> None:
    plan = tmp_path / "plan.csv"
    rows = np.full((60, 15), 80.0)
    rows[7, 3] = -5
    np.savetxt(plan, rows, delimiter=",")
    proc = ccong("simulate", "synthetic-bottleneck", "--steps", "60", "--speed-limits", str(plan))
    assert proc.returncode == 2
    assert "row 8, column 4" in proc.stderr and ">= 0" in proc.stderr and "Traceback" not in proc.stderr
    short = tmp_path / "short.csv"
    np.savetxt(short, rows[:10], delimiter=",")
    proc = ccong("simulate", "synthetic-bottleneck", "--steps", "60", "--speed-limits", str(short))
    assert proc.returncode == 2 and "60 rows" in proc.stderr


def _csv_header(path: Path) -> list[str]:
    return path.read_text().splitlines()[0].split(",")


def test_sweep_and_sensitivity_write_tables_and_figures(tmp_path: Path) -> None:
    proc = ccong("sweep", "synthetic-bottleneck", "--peak-demand", "5500:5600:100", "--steps", "30", "--np", "10",
                 "--workers", "2", "--out", str(tmp_path / "sweep"))
    assert proc.returncode == 0, proc.stderr
    rows = json.loads((tmp_path / "sweep" / "sweep.json").read_text())
    assert [r["peak_demand_veh_h"] for r in rows] == [5500.0, 5600.0]
    # the columns of ccong.analysis.sweeps.SWEEP_COLUMNS, then each row's fidelity (issue 30), last
    assert list(rows[0]) == ["peak_demand_veh_h", *ROW_KEYS, *FIDELITY_KEYS]
    assert all(r["fidelity"] == "full" and r["screen_error_points"] is None for r in rows), rows
    assert (tmp_path / "sweep" / "delay-bars.html").exists()
    assert _csv_header(tmp_path / "sweep" / "sweep.csv") == list(rows[0])
    proc = ccong("sensitivity", "synthetic-bottleneck", "--steps", "30", "--np", "10", "--constraint", "min-speed",
                 "--values", "0,60", "--workers", "2", "--units", "us", "--screen", "--out", str(tmp_path / "sens"))
    assert proc.returncode == 0, proc.stderr
    table = json.loads((tmp_path / "sens" / "sensitivity-min-speed.json").read_text())
    assert [r["value"] for r in table] == [0.0, 60.0]
    assert table[1]["value_display"] == np.float64(60.0 / 1.609344)
    # the columns it had before issue 30 keep their places: the fidelity ones come after value_display
    assert list(table[0]) == ["value", *ROW_KEYS, "value_display", *FIDELITY_KEYS]
    assert _csv_header(tmp_path / "sens" / "sensitivity-min-speed.csv") == list(table[0])
    assert all(r["fidelity"] == "screen" and r["screen_error_points"] == SCREEN_ERROR_POINTS for r in table), table
    assert "mph" in (tmp_path / "sens" / "sensitivity-min-speed.html").read_text()


def test_unknown_scenario_is_a_clear_error() -> None:
    proc = ccong("run", "no-such-corridor.json")
    assert proc.returncode == 2
    assert "no such built-in" in proc.stderr and "Traceback" not in proc.stderr


def test_run_a_csv_corridor(tmp_path: Path) -> None:
    """A segment table finds its time series beside it (NAME-series.csv) or takes it from --series."""
    segments, series = EXAMPLES / "corridor-segments.csv", EXAMPLES / "corridor-series.csv"
    proc = ccong("run", str(segments), "--np", "4", "--nc", "2", "--json", "--quiet")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert RUN_KEYS <= summary.keys()
    steps = sum(1 for line in series.read_text().splitlines() if line and not line.startswith("#")) - 1
    assert summary["steps"] == steps and summary["windows"] == steps // 2 and summary["windows_failed"] == 0
    assert summary["uncontrolled_tts_veh_h"] > summary["freeflow_tts_veh_h"] > 0
    elsewhere = tmp_path / "demand.csv"
    elsewhere.write_bytes(series.read_bytes())
    proc = ccong("run", str(segments), "--series", str(elsewhere), "--np", "4", "--nc", "2", "--json", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["uncontrolled_tts_veh_h"] == summary["uncontrolled_tts_veh_h"]


def test_run_a_json_corridor_and_its_errors(tmp_path: Path) -> None:
    proc = ccong("simulate", str(EXAMPLES / "corridor.json"), "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["tts_veh_h"] > 0
    data = json.loads((EXAMPLES / "corridor.json").read_text())
    data["segments"][2]["tau"] = data["segments"][2].pop("tau_s")
    typo = tmp_path / "typo.json"
    typo.write_text(json.dumps(data))
    proc = ccong("run", str(typo))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert str(typo) in proc.stderr and "segments[2]" in proc.stderr and "Fix:" in proc.stderr
    broken = tmp_path / "broken.json"
    broken.write_text('{"name": "x",\n "segments": [}')
    proc = ccong("run", str(broken))
    assert proc.returncode == 2 and "row 2" in proc.stderr and "invalid JSON" in proc.stderr


def test_a_corridor_file_without_its_series_or_format_says_what_to_give(tmp_path: Path) -> None:
    lonely = tmp_path / "lonely.csv"
    lonely.write_bytes((EXAMPLES / "corridor-segments.csv").read_bytes())
    proc = ccong("run", str(lonely))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "lonely.csv" in proc.stderr and "--series" in proc.stderr
    text = tmp_path / "corridor.txt"
    text.write_text("segments")
    proc = ccong("run", str(text))
    assert proc.returncode == 2 and "unknown corridor format '.txt'" in proc.stderr and ".json" in proc.stderr
    bad_row = tmp_path / "bad-segments.csv"
    bad_row.write_text((EXAMPLES / "corridor-segments.csv").read_text().replace("0,400,3,68.35", "0,4x0,3,68.35", 1))
    (tmp_path / "bad-series.csv").write_bytes((EXAMPLES / "corridor-series.csv").read_bytes())
    proc = ccong("run", str(bad_row))
    assert proc.returncode == 2 and "row 1, column 'length_m'" in proc.stderr and "not a number" in proc.stderr


def test_the_parser_lists_every_command_and_the_sweep_and_study_pools_need_no_cli() -> None:
    from ccong.cli import build_parser

    commands = build_parser()._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    assert {"run", "simulate", "sweep", "sensitivity", "study", "serve", "agency", "fields", "calibrate"} <= set(commands)
    probe = ("import sys, ccong.analysis.sweeps, ccong.study.run, ccong.study.report; "
             "print(sorted(m for m in sys.modules if m == 'ccong.cli' or m.startswith('ccong.cli.')))")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
