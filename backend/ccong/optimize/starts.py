"""The ordered starts of a window (the paper's cascade), each a feasible plan forward-simulated on the
smoothed model, last a cold start."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from ccong.interventions import ControlKind
from ccong.interventions.speed_limits import SPEED_LIMIT_MAX_KMH
from ccong.optimize.feasibility import Plan, feasible_plan
from ccong.optimize.window import WindowProblem, WindowStart, make_start

#: the start with every control at its no-control value: const-150 where speed limits are controlled
LEAST_CONTROL_START = f"const-{SPEED_LIMIT_MAX_KMH:g}"
NO_CONTROL_START = "no-control"


def cascade(problem: WindowProblem, previous: Plan | None, nc: int) -> Iterator[WindowStart]:
    """The paper's ordered starts, each forward-simulated on the smoothed model; last a cold start.
    The speed limits' constant levels pair with no metering. Every start plan is first made to obey the
    operational constraints, so that it is a plan the plant could follow and (binding-set) its binding
    pattern admits a feasible point."""
    k = problem.steps
    neutral = problem.no_control()
    if previous is not None:
        shifted: Plan = {}
        for name, values in previous.items():
            rest = values[nc:]
            pad = np.repeat(values[-1:], k - len(rest), axis=0) if len(rest) < k else rest[:0]
            shifted[name] = np.vstack([rest, pad])[:k]
        yield make_start(problem, "previous", feasible_plan(problem, shifted))
    levels: list[tuple[str, ControlKind | None, np.ndarray | None]] = [
        (name, kind, level) for kind in problem.controls
        for name, level in kind.start_levels(problem.params, problem.start.v)]
    if not any(name == LEAST_CONTROL_START for name, _, _ in levels):
        levels.append((NO_CONTROL_START, None, None))
    for name, kind, level in levels:
        plan = dict(neutral)
        if kind is not None and level is not None:
            plan[kind.input] = np.tile(level, (k, 1))
        yield make_start(problem, name, feasible_plan(problem, plan))
    yield WindowStart(name="cold", plan=feasible_plan(problem, neutral), traj=None)


