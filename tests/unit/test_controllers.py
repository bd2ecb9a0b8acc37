"""Deployable controllers and agencies' plans (issue 12): the posted constraints, re-simulation on the
exact plant, MTFC on a jam, the realizable share, and a plan's evaluation equal to ``ccong simulate``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ccong_testkit.scenarios import jammed
from pydantic import ValidationError

from ccong.analysis.engine import run_analysis, simulate_plan
from ccong.analysis.options import BLANK_KMH, AnalysisOptions, ConstraintOptions
from ccong.controllers import (
    CONTROLLERS,
    PostingRules,
    controller_names,
    evaluate_plan,
    parse_speed_limits_csv,
    realizable_share,
    run_controller,
)
from ccong.controllers.bottleneck import bottleneck_segment
from ccong.optimize.constraints import violations
from ccong.scenario import Scenario
from ccong.units import KM_PER_MI

RULES = (PostingRules(), PostingRules(hold_steps=5, min_speed_limit_kmh=35.0),
         PostingRules(units="us", min_speed_limit_kmh=30.0, hold_steps=4))


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
@pytest.mark.parametrize("rules", RULES, ids=["default", "hold5-min35", "us-5mph"])
def test_controllers_post_only_what_the_rules_allow(jammed_scenario: Scenario, name: str, rules: PostingRules) -> None:
    run = run_controller(jammed_scenario, name, rules)
    limits = run.limits
    assert limits.shape == (jammed_scenario.steps, jammed_scenario.params.n_controlled)  # the control zone only
    assert violations(ConstraintOptions(hold_steps=rules.hold_steps, min_speed_limit_kmh=rules.min_speed_limit_kmh), limits) == {}  # hold and minimum, the MPC's definitions
    assert rules.broken(limits) == {}  # and the display grid
    shown = limits[limits < BLANK_KMH]
    assert shown.size > 0, f"{name} posted nothing on a jam"
    assert shown.min() >= rules.min_speed_limit_kmh - 1e-9
    grid = 5 * KM_PER_MI if rules.units == "us" else 10.0
    np.testing.assert_allclose(shown / grid, np.round(shown / grid), atol=1e-9)


def test_broken_rules_are_named() -> None:
    rules = PostingRules(hold_steps=3, min_speed_limit_kmh=40.0)
    bad = np.full((6, 2), 60.0)
    bad[1, 0] = 55.0  # off the grid and inside a hold
    bad[3, 1] = 30.0  # below the minimum (at a step where the hold allows a change)
    broken = rules.broken(bad)
    assert set(broken) == {"display_step", "hold", "min_speed_limit"}


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_closed_loop_resimulates_to_the_same_trajectory(jammed_scenario: Scenario, name: str) -> None:
    run = run_controller(jammed_scenario, name)
    again = simulate_plan(jammed_scenario, run.limits)
    p = jammed_scenario.params
    np.testing.assert_allclose(run.trajectory.rho, again.rho, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.trajectory.v, again.v, rtol=0, atol=1e-9)
    assert run.trajectory.tts_veh_h(p) == pytest.approx(again.tts_veh_h(p), abs=1e-9)


def test_mtfc_reduces_delay_on_the_jammed_bottleneck(jammed_scenario: Scenario) -> None:
    ev = evaluate_plan(jammed_scenario, run_controller(jammed_scenario, "mtfc").limits)
    assert ev.metrics.congested
    assert ev.delay_veh_h < ev.metrics.uncontrolled_delay_veh_h
    assert 0 < ev.metrics.controllable_congestion < 1


def test_mtfc_regulates_the_lane_drop(jammed_scenario: Scenario) -> None:
    assert bottleneck_segment(jammed_scenario) == 20  # 4 lanes -> 2 at segment 20


def test_realizable_share() -> None:
    assert realizable_share(100.0, 70.0, 40.0) == pytest.approx(0.5)
    assert realizable_share(100.0, 120.0, 40.0) == pytest.approx(-1 / 3)
    assert realizable_share(100.0, 70.0, 100.0) is None  # the MPC removed nothing: no share
    assert realizable_share(100.0, 70.0, None) is None


def test_controller_names() -> None:
    assert controller_names("mtfc, specialist,MTFC") == ["mtfc", "thresholds"]
    with pytest.raises(ValueError, match="unknown; use one of mtfc, thresholds"):
        controller_names(["pid"])
    with pytest.raises(ValidationError, match="controllers"):
        AnalysisOptions(controllers=["pid"])


def test_analysis_reports_controllers_against_its_mpc() -> None:
    scenario = jammed(steps=30)
    result = run_analysis(scenario, AnalysisOptions(np=20, nc=5, controllers=["mtfc", "thresholds"],
                                                    posting=PostingRules(hold_steps=5)))
    s = result.summary
    assert s["controlled_delay_veh_h"] < s["uncontrolled_delay_veh_h"]  # the MPC removed some: a share exists
    assert set(s["controllers"]) == {"mtfc", "thresholds"}
    for c in s["controllers"].values():
        assert {"delay_veh_h", "controllable_congestion", "realizable_share", "constraints"} <= c.keys()
        assert c["constraints"]["broken"] == {} and c["constraints"]["hold_steps"] == 5
        assert c["mpc_delay_veh_h"] == pytest.approx(s["controlled_delay_veh_h"])
        expected = (s["uncontrolled_delay_veh_h"] - c["delay_veh_h"]) / (
            s["uncontrolled_delay_veh_h"] - s["controlled_delay_veh_h"])
        assert c["realizable_share"] == pytest.approx(expected)
    json.dumps(s)  # JSON-safe


# ---- an agency's own plan ----


def _plan_csv(limits: np.ndarray, header: bool = True) -> str:
    lines = ["# an agency's plan: rows = steps, columns = segments 10..24, km/h"]
    if header:
        lines.append(",".join(f"seg{10 + j}" for j in range(limits.shape[1])))
    lines += [",".join(f"{x:g}" for x in row) for row in limits]
    return "\n".join(lines) + "\n"


def test_plan_evaluation_equals_ccong_simulate(tmp_path: Path) -> None:
    scenario = jammed()
    plan = np.full((scenario.steps, scenario.params.n_controlled), BLANK_KMH)
    plan[5:30, :8] = 60.0
    plan[10:25, 8] = 80.0
    path = tmp_path / "plan.csv"
    path.write_text(_plan_csv(plan))
    (tmp_path / "scenario.json").write_text(scenario.model_dump_json())
    proc = subprocess.run([sys.executable, "-m", "ccong.cli", "simulate", str(tmp_path / "scenario.json"),
                           "--speed-limits", str(path), "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    cli = json.loads(proc.stdout)
    ev = evaluate_plan(scenario, parse_speed_limits_csv(path.read_bytes(), scenario, "plan.csv"))
    s = ev.summary()
    assert s["tts_veh_h"] == pytest.approx(cli["tts_veh_h"], rel=1e-12)
    assert s["delay_veh_h"] == pytest.approx(cli["delay_veh_h"], rel=1e-12)
    assert s["uncontrolled_delay_veh_h"] == pytest.approx(cli["uncontrolled_tts_veh_h"] - cli["freeflow_tts_veh_h"])
    assert s["delay_veh_h"] != pytest.approx(s["uncontrolled_delay_veh_h"])  # the plan changed something


def test_plan_csv_errors_name_line_and_fix(jammed_scenario: Scenario) -> None:
    m, steps = jammed_scenario.params.n_controlled, jammed_scenario.steps
    good = np.full((steps, m), 100.0)
    assert parse_speed_limits_csv(_plan_csv(good, header=False), jammed_scenario).shape == (steps, m)
    full = np.full((steps, jammed_scenario.n_segments), 90.0)  # every segment: the zone is kept
    np.testing.assert_array_equal(parse_speed_limits_csv(_plan_csv(full), jammed_scenario), full[:, 10:25])
    with pytest.raises(ValueError, match=rf"must be {steps} rows \(steps\) x {m} columns"):
        parse_speed_limits_csv(_plan_csv(good[:-1]), jammed_scenario)
    text = _plan_csv(good).replace("100,100", "100,fast", 1)
    with pytest.raises(ValueError, match=r"line 3, column 2: 'fast' is not a number"):
        parse_speed_limits_csv(text, jammed_scenario, "plan.csv")
    with pytest.raises(ValueError, match="row 1, column 1: a limit must be a finite number >= 0"):
        parse_speed_limits_csv(_plan_csv(np.vstack([np.full((1, m), -5.0), good[1:]])), jammed_scenario)
    with pytest.raises(ValueError, match="no rows of limits"):
        parse_speed_limits_csv("# nothing\n", jammed_scenario)


def test_decision_chart_shows_what_controllers_realize() -> None:
    from ccong.figures import decision_chart

    points = [{"id": "a", "label": "peak", "delay_per_vehicle_min": 5.0, "controllable_congestion": 0.5,
               "controllers": {"mtfc": {"controllable_congestion": 0.25, "realizable_share": 0.5},
                               "thresholds": {"controllable_congestion": -0.1, "realizable_share": -0.2}}},
              {"id": "b", "label": "quiet", "delay_per_vehicle_min": 0.5, "controllable_congestion": 0.1}]
    fig = decision_chart(points)
    realized = {t.name: t for t in fig.data[1:]}
    assert set(realized) == {"mtfc (realized)", "thresholds (realized)"}
    assert list(realized["mtfc (realized)"].y) == [25.0] and realized["mtfc (realized)"].text == ("50% of MPC",)
    assert fig.layout.yaxis.range[0] <= -10  # the negative CC of a harmful controller stays on the chart
    assert len(decision_chart(points[1:]).data) == 1  # without controllers: the chart as before


def test_ccong_run_controllers_flag() -> None:
    def ccong(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "ccong.cli", "run", "synthetic-bottleneck", "--steps", "30",
                               "--np", "10", "--nc", "5", "--quiet", *args], capture_output=True, text=True, timeout=300)

    proc = ccong("--controllers", "mtfc,specialist", "--post-hold", "5", "--units", "us", "--json")
    assert proc.returncode == 0, proc.stderr
    block = json.loads(proc.stdout)["controllers"]
    assert set(block) == {"mtfc", "thresholds"}
    assert block["mtfc"]["constraints"] == {"units": "us", "display_step": None, "min_speed_limit_kmh": 20.0,
                                            "hold_steps": 5, "broken": {}}
    bad = ccong("--controllers", "mtfc", "--post-min-limit", "200")
    assert bad.returncode == 2 and "--post-min-limit" in bad.stderr and "Traceback" not in bad.stderr
    unknown = ccong("--controllers", "pid")
    assert unknown.returncode == 2 and "unknown; use one of mtfc, thresholds" in unknown.stderr


def test_a_diverged_controller_keeps_the_fields(jammed_scenario: Scenario) -> None:
    from ccong.controllers import controllers_report, diverged_summary

    normal = controllers_report(jammed_scenario, ["mtfc"])["mtfc"]
    assert normal["error"] is None
    broken = diverged_summary("density NaN", 100.0, PostingRules(), run_controller(jammed_scenario, "mtfc").limits)
    assert set(broken) == set(normal) and broken["delay_veh_h"] is None and "diverged" in broken["error"]
