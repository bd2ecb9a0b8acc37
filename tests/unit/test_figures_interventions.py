"""Figures of issue 13 on a real (short) VSL + ramp-metering analysis of synthetic-merge: the ramp-queue
figure draws each queued ramp's queues with its maximum-queue limit and the metering rates, the control
fields are drawn from the control kinds, and the decision chart groups by intervention set and measure."""

from __future__ import annotations

import numpy as np
import pytest

from ccong import figures
from ccong.analysis.engine import run_analysis
from ccong.analysis.options import AnalysisOptions, RampMeteringOptions
from ccong.analysis.result import AnalysisResult
from ccong.builtin import synthetic_merge
from ccong.interventions import CONTROLS
from ccong.units import KM_PER_MI

MAX_QUEUE_VEH = 15.0


@pytest.fixture(scope="module")
def merge_result() -> AnalysisResult:
    options = AnalysisOptions(np=8, nc=4, interventions=["vsl", "rm"],
                              ramp_metering=RampMeteringOptions(max_queue_veh=MAX_QUEUE_VEH, min_rate_veh_h=200))
    return run_analysis(synthetic_merge(1200.0, 48), options)


def test_ramp_figure_has_queues_limit_and_rates(merge_result: AnalysisResult) -> None:
    fig = figures.build("ramp-queues", merge_result)
    names = [t.name for t in fig.data]
    assert any("without control" in n for n in names) and any("with control" in n for n in names)
    limit = [t for t in fig.data if t.meta == "max-queue"]
    assert len(limit) == 1 and set(limit[0].y) == {MAX_QUEUE_VEH}
    queue = next(t for t in fig.data if t.name.endswith("with control"))
    np.testing.assert_allclose(queue.y, merge_result.fields["ramp_queue_controlled"][:, 0])
    rate = next(t for t in fig.data if t.name.endswith("metering rate"))
    np.testing.assert_allclose(rate.y, merge_result.fields["ramp_rates"][:, 0])
    assert rate.yaxis == "y2"  # the rates are drawn below the queues
    capacity = next(t for t in fig.data if t.meta == "capacity")
    assert set(capacity.y) == {merge_result.summary["ramps"][0]["capacity_veh_h"]}


def test_control_fields_follow_the_control_kinds(merge_result: AnalysisResult) -> None:
    metric = figures.build("control-fields", merge_result)
    assert [t.name for t in metric.data] == [CONTROLS["vsl"].label, CONTROLS["rm"].label]
    assert [t.colorscale for t in metric.data] == [
        figures.go.Heatmap(colorscale=CONTROLS[k].colorscale).colorscale for k in ("vsl", "rm")]
    titles = [a.text for a in metric.layout.annotations]
    assert "Speed limits (km/h)" in titles and "Ramp metering rates (veh/h)" in titles
    us = figures.build("control-fields", merge_result, "us")
    # only km/h converts: the speed limits are shown in mph, the metering rates stay veh/h
    np.testing.assert_allclose(np.asarray(us.data[0].z), np.asarray(metric.data[0].z) / KM_PER_MI)
    np.testing.assert_allclose(np.asarray(us.data[1].z), np.asarray(metric.data[1].z))
    assert "Speed limits (mph)" in [a.text for a in us.layout.annotations]


def test_time_space_names_the_interventions(merge_result: AnalysisResult) -> None:
    titles = [a.text for a in figures.build("time-space", merge_result).layout.annotations]
    assert "with speed limits + ramp metering" in titles


def test_figures_register_and_skip_what_a_result_lacks(merge_result: AnalysisResult) -> None:
    assert {"control-fields", "ramp-queues"} <= set(figures.NAMES)
    assert all(figures.has_figure(n, merge_result) for n in figures.NAMES)
    no_ramps = AnalysisResult(summary={}, windows=[], geometry=merge_result.geometry,
                              fields={k: v for k, v in merge_result.fields.items() if not k.startswith("ramp_")})
    assert not figures.has_figure("ramp-queues", no_ramps)
    assert "no queued on-ramp" in figures.ramp_queues(no_ramps).layout.annotations[0].text


def test_decision_chart_groups_by_intervention_and_measure() -> None:
    points = [
        {"id": "a", "label": "vsl", "delay_per_vehicle_min": 2.0, "controllable_congestion": 0.4,
         "interventions": ["vsl"], "measure": "tts"},
        {"id": "b", "label": "both", "delay_per_vehicle_min": 2.0, "controllable_congestion": 0.5,
         "interventions": ["vsl", "rm"], "measure": "tts"},
        {"id": "c", "label": "co2", "delay_per_vehicle_min": 2.0, "controllable_congestion": 0.3,
         "interventions": ["vsl", "rm"], "measure": "co2"},
    ]
    fig = figures.decision_chart(points)
    assert [t.name for t in fig.data] == ["VSL", "VSL + RM", "VSL + RM, CO2-optimal"]
    assert len({t.marker.color for t in fig.data}) == 3
    assert [list(t.customdata) for t in fig.data] == [["a"], ["b"], ["c"]]
    # one group (or points that predate interventions): one trace, as before
    assert [t.name for t in figures.decision_chart(points[:1]).data] == ["analyses"]


def test_a_points_range_over_an_ensemble_is_drawn_as_error_bars() -> None:
    """Issue 29: a point with controllable_congestion_range (a study day fitted K times) gets an error bar from
    its range's min to its max; a point without one gets none, and a chart without any has no error bars."""
    from ccong.figures import decision_chart

    points = [{"id": "a", "delay_per_vehicle_min": 1.2, "controllable_congestion": 0.6,
               "controllable_congestion_range": {"min": 0.5, "median": 0.6, "max": 0.7, "members": []}},
              {"id": "b", "delay_per_vehicle_min": 0.8, "controllable_congestion": 0.3}]
    (trace,) = decision_chart(points).data
    assert list(trace.error_y.array) == pytest.approx([10.0, 0.0])
    assert list(trace.error_y.arrayminus) == pytest.approx([10.0, 0.0]) and trace.error_y.symmetric is False
    (plain,) = decision_chart(points[1:]).data
    assert plain.error_y.array is None
