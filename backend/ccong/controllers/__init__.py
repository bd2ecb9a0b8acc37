"""Deployable speed-limit controllers and agencies' own plans, run on the exact model.

Controllers (each a feedback law run closed-loop by :func:`~ccong.controllers.closed_loop.run_closed_loop`
under :class:`~ccong.analysis.options.PostingRules`):

- ``mtfc``: mainstream traffic flow control, the PI regulator of the bottleneck density (Carlson et al.
  2010, 2011), :mod:`ccong.controllers.mtfc`;
- ``thresholds``: the speed-threshold logic of deployed systems (MCS/AZS-like), :mod:`ccong.controllers.thresholds`.

:func:`controllers_report` gives the ``controllers`` block of a result: each controller's delay,
controllable congestion, realizable share of the MPC's reduction and the posted constraints.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ccong.analysis.options import CONTROLLER_ALIASES, CONTROLLER_NAMES, PostingRules, controller_names
from ccong.controllers.closed_loop import Controller, ControllerRun, run_closed_loop
from ccong.controllers.mtfc import MTFC
from ccong.controllers.plans import PlanEvaluation, evaluate_plan, parse_speed_limits_csv, realizable_share
from ccong.controllers.thresholds import SpeedThresholds
from ccong.model.simulate import Trajectory
from ccong.scenario import Scenario, ScenarioError

#: every controller, by the name ``--controllers`` and the API take (``ccong.analysis.options.CONTROLLER_NAMES``, which
#: the analysis options check names against)
CONTROLLERS: dict[str, Callable[[], Controller]] = {"mtfc": MTFC, "thresholds": SpeedThresholds}
assert tuple(CONTROLLERS) == CONTROLLER_NAMES
def run_controller(scenario: Scenario, name: str, rules: PostingRules | None = None) -> ControllerRun:
    return run_closed_loop(scenario, CONTROLLERS[controller_names([name])[0]](), rules or PostingRules())


def controllers_report(scenario: Scenario, names: list[str], rules: PostingRules | None = None,
                       mpc_delay_veh_h: float | None = None, uncontrolled: Trajectory | None = None
                       ) -> dict[str, dict[str, Any]]:
    """``{name: {delay_veh_h, controllable_congestion, realizable_share, constraints, ...}}`` of each
    controller run closed-loop and re-simulated on the exact plant."""
    rules = rules or PostingRules()
    out: dict[str, dict[str, Any]] = {}
    for name in controller_names(names):
        run = run_controller(scenario, name, rules)
        try:
            ev = evaluate_plan(scenario, run.limits, uncontrolled)
        except ScenarioError as exc:  # the posted field drives the model out of its stable range
            out[name] = diverged_summary(str(exc), mpc_delay_veh_h, rules, run.limits)
            continue
        out[name] = {**ev.summary(mpc_delay_veh_h, rules), "error": None}
    return out


def diverged_summary(message: str, mpc_delay_veh_h: float | None, rules: PostingRules, limits: Any) -> dict[str, Any]:
    """The entry of a controller whose posted limits make the model diverge: the same keys, numbers null,
    ``error`` saying why (the analysis itself goes on)."""
    keys = ("tts_veh_h", "delay_veh_h", "uncontrolled_delay_veh_h", "freeflow_tts_veh_h", "controllable_congestion",
            "delay_per_vehicle_min", "realizable_share")
    return {**dict.fromkeys(keys), "mpc_delay_veh_h": mpc_delay_veh_h,
            "constraints": {**rules.model_dump(), "broken": rules.broken(limits)},
            "error": f"the model diverged under this controller's limits: {message}"}


__all__ = ["CONTROLLERS", "CONTROLLER_ALIASES", "CONTROLLER_NAMES", "MTFC", "Controller", "ControllerRun", "PlanEvaluation", "PostingRules", "SpeedThresholds",
           "diverged_summary",
           "controller_names", "controllers_report", "evaluate_plan", "parse_speed_limits_csv", "realizable_share",
           "run_closed_loop", "run_controller"]
