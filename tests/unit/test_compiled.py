"""CasADi functions compiled to machine code (the screen's window value and gradient): the same numbers as
CasADi's interpreter, a cache on disk, and the interpreter where no compiler is at hand."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ccong.analysis.options import AnalysisOptions
from ccong.builtin import synthetic_bottleneck
from ccong.model.simulate import simulate
from ccong.optimize import compiled as compiled_module
from ccong.optimize.compiled import compiled, compiler


def _window_value_and_gradient() -> tuple[ca.Function, list[np.ndarray]]:
    """The condensed window's TTS and its gradient (60 steps of the synthetic bottleneck in a jam), as CasADi
    interprets it, and a point to evaluate it at."""
    from ccong.optimize.condensed import CONDENSED_EPS, _build, fitted_values

    scenario = synthetic_bottleneck(5800, 240)
    p, k = scenario.params, 60
    built = _build(p, AnalysisOptions(), k, 10, CONDENSED_EPS, 5, "ipopt")
    z = ca.MX.sym("z", p.n_controlled, built.blocks)
    x0 = ca.MX.sym("x0", built.states.size1_in(0))
    ex = ca.MX.sym("E", *built.states.size_in(2))
    fit = ca.MX.sym("fit", built.states.size1_in(3))
    cost = built.cost(x0, z, ex, fit)
    fn = ca.Function("test_window_fg", [ca.vec(z), x0, ex, fit], [cost, ca.gradient(cost, ca.vec(z))])
    start = simulate(p, scenario.initial_model_state, None, scenario.exogenous.window(0, 150)).state(150)
    exo = scenario.exogenous.window(150, k)
    e = np.column_stack([exo.demand, exo.rho_downstream, exo.ramp_inflow, exo.split_ratio, exo.ramp_demand]).T
    x = np.concatenate([start.rho, start.v, [start.w], np.asarray(start.ramp_queue, dtype=float)])
    zv = np.linspace(30.0, 130.0, p.n_controlled * built.blocks)
    return fn, [zv, x, e, fitted_values(p)]


@pytest.mark.skipif(compiler() is None, reason="no C compiler on this machine")
def test_a_compiled_window_gives_the_interpreters_numbers_and_is_kept_on_disk(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CCONG_COMPILE_CACHE", str(tmp_path))
    monkeypatch.setattr(compiled_module, "_LOADED", {})
    fn, args = _window_value_and_gradient()
    fast = compiled(fn)
    assert fast.class_name() == "External"
    assert len(list(tmp_path.glob("test_window_fg-*.so"))) == 1
    f_vm, g_vm = (np.asarray(x) for x in fn(*args))
    f_c, g_c = (np.asarray(x) for x in fast(*args))
    assert f_vm.item() > 0 and np.abs(g_vm).max() > 0  # a jam: the limits change the window's delay
    assert f_c.item() == f_vm.item()
    assert np.array_equal(g_c, g_vm)
    # another process (an empty in-memory table) loads the kept object instead of compiling again
    monkeypatch.setattr(compiled_module, "_LOADED", {})
    kept = next(tmp_path.glob("test_window_fg-*.so")).stat().st_mtime_ns
    again = compiled(fn)
    assert next(tmp_path.glob("test_window_fg-*.so")).stat().st_mtime_ns == kept
    assert np.array_equal(np.asarray(again(*args)[1]), g_vm)


def test_without_a_compiler_the_function_is_interpreted(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CCONG_CC", "")
    assert compiler() is None
    fn, args = _window_value_and_gradient()
    same = compiled(fn)
    assert same.class_name() == fn.class_name()
    assert np.array_equal(np.asarray(same(*args)[1]), np.asarray(fn(*args)[1]))


def test_a_compiler_that_fails_leaves_the_interpreted_function(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    failing = tmp_path / "cc-that-fails"
    failing.write_text("#!/bin/sh\necho 'cc: error' >&2\nexit 1\n")
    failing.chmod(0o755)
    monkeypatch.setenv("CCONG_CC", str(failing))
    monkeypatch.setenv("CCONG_COMPILE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(compiled_module, "_LOADED", {})
    fn, args = _window_value_and_gradient()
    same = compiled(fn)
    assert same.class_name() == fn.class_name()
    assert not list((tmp_path / "cache").glob("*.so"))
