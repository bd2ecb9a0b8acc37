"""Arithmetic back-ends for the METANET equations.

The equations in :mod:`ccong.model.metanet` are written once over numpy-like arrays and an ``ops``
object that supplies the few operations that differ between engines: ``exp``, ``sqrt``, ``min``, ``max``
(the speed floor) and ``concat``. Numeric engines use float arrays; symbolic engines (CasADi, Pyomo) use numpy *object*
arrays whose elements are that engine's scalar expressions, so the same lines of algebra build the
exact plant, the smoothed plant and every optimizer formulation.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

#: smoothing parameter of the paper (sm(a, b) deviates from min(a, b) by at most sqrt(eps)/2)
SMOOTH_EPS = 1e-4
#: how a symbolic engine writes the speed-limit cap (SymbolicOps)
CAP_MODES = ("smooth", "cap-inequality", "binding-set")
#: how a symbolic engine writes a metered ramp's served flow (SymbolicOps)
METER_MODES = ("smooth", "cap-inequality")


def smooth_min(a: Any, b: Any, sqrt: Callable[[Any], Any] = np.sqrt, eps: float = SMOOTH_EPS) -> Any:
    """Chen-Harker-Kanzow-Smale smooth minimum: (a + b - sqrt((a - b)^2 + eps)) / 2 (paper, eq. smoothops).

    0 <= min(a, b) - sm(a, b) <= sqrt(eps) / 2 for all a, b.
    """
    return (a + b - sqrt((a - b) ** 2 + eps)) / 2


def smooth_max(a: Any, b: Any, sqrt: Callable[[Any], Any] = np.sqrt, eps: float = SMOOTH_EPS) -> Any:
    """The same family's smooth maximum, -sm(-a, -b) = (a + b + sqrt((a - b)^2 + eps)) / 2.

    0 <= smax(a, b) - max(a, b) <= sqrt(eps) / 2, the largest where a = b; |a - b| = d away it is
    eps / (4 d) at most (3e-7 km/h for a speed 80 km/h above the floor, eps = 1e-4).
    """
    return -smooth_min(-a, -b, sqrt, eps)


class Ops:
    """Numeric operations on float arrays; ``smooth`` picks sm(a, b) instead of the exact minimum."""

    symbolic = False

    def __init__(self, smooth: bool = False, eps: float = SMOOTH_EPS) -> None:
        self.smooth = smooth
        self.eps = eps

    def exp(self, x: Any) -> Any:
        return np.exp(x)

    def sqrt(self, x: Any) -> Any:
        return np.sqrt(x)

    def min(self, a: Any, b: Any) -> Any:
        if self.smooth:
            return smooth_min(a, b, self.sqrt, self.eps)
        return np.minimum(a, b)

    def max(self, a: Any, b: Any) -> Any:
        if self.smooth:
            return smooth_max(a, b, self.sqrt, self.eps)
        return np.maximum(a, b)

    def concat(self, *parts: Any) -> np.ndarray:
        return np.concatenate([np.atleast_1d(p) for p in parts])

    def cap(self, desired: Any, limit: Any) -> Any:
        """The desired speed under a speed limit: min(V(rho), u) (smoothed when ``smooth``)."""
        return self.min(desired, limit)

    def meter(self, available: Any, supply: Any, rate: Any) -> Any:
        """The served flow of a metered on-ramp: min(d + w/delta, supply, rate), nested like the origin's."""
        return self.min(self.min(supply, available), rate)


class SymbolicOps(Ops):
    """Operations on object arrays of an engine's scalar expressions (always smoothed).

    ``cap_mode`` (a formulation's name, see ``ccong.optimize.formulation``) says how the speed-limit cap
    min(V(rho), u) enters:

    - ``"smooth"``: the smoothed operator sm(V, u), the paper's formulation;
    - ``"cap-inequality"``: the cap is a choice: ``cap`` returns the decision itself (the desired speed the
      limit imposes) and records (V(rho), decision) in ``cap_pairs`` for the rows ``decision <= V(rho)``;
    - ``"binding-set"``: the decision is the posted limit u and ``binding`` (per controlled segment, 1 or 0)
      says whether it binds: the desired speed is b u + (1 - b) V(rho), the pairs and the b of each are
      recorded for the rows b = 1: u <= V(rho), b = 0: u >= V(rho), on which min(V, u) is exactly that.

    ``meter_mode`` does the same for a metered ramp's served flow min(d + w/delta, supply, r):

    - ``"smooth"``: the nested smoothed minimum with the rate r as the variable;
    - ``"cap-inequality"``: the decision is the served flow s itself, recorded with (available, supply) in
      ``meter_triples`` for the rows s <= d + w/delta and s <= supply; the rate posted is s.
    """

    symbolic = True

    def __init__(
        self,
        exp: Callable[[Any], Any],
        sqrt: Callable[[Any], Any],
        eps: float = SMOOTH_EPS,
        cap_mode: str = "smooth",
        meter_mode: str = "smooth",
    ) -> None:
        super().__init__(smooth=True, eps=eps)
        if cap_mode not in CAP_MODES:
            raise ValueError(f"cap_mode = {cap_mode!r}; use one of {', '.join(CAP_MODES)}")
        self._exp = np.frompyfunc(exp, 1, 1)
        self._sqrt = np.frompyfunc(sqrt, 1, 1)
        self._sqrt_scalar = sqrt
        if meter_mode not in METER_MODES:
            raise ValueError(f"meter_mode = {meter_mode!r}; use one of {', '.join(METER_MODES)}")
        self.cap_mode = cap_mode
        self.meter_mode = meter_mode
        self.meter_triples: list[tuple[Any, Any, Any]] = []
        self.cap_pairs: list[tuple[Any, Any]] = []
        self.cap_binding: list[Any] = []
        self.binding: Any = None

    def cap(self, desired: Any, limit: Any) -> Any:
        if self.cap_mode == "smooth":
            return self.min(desired, limit)
        self.cap_pairs.extend(zip(desired, limit, strict=True))
        if self.cap_mode == "cap-inequality":
            return limit
        b = self.binding
        self.cap_binding.extend(b)
        return b * limit + (1 - b) * desired

    def meter(self, available: Any, supply: Any, rate: Any) -> Any:
        if self.meter_mode == "smooth":
            return super().meter(available, supply, rate)
        self.meter_triples.append((available, supply, rate))
        return rate

    def exp(self, x: Any) -> Any:
        return self._exp(x)

    def sqrt(self, x: Any) -> Any:
        if isinstance(x, np.ndarray):
            return self._sqrt(x)
        return self._sqrt_scalar(x)

    def concat(self, *parts: Any) -> np.ndarray:
        arrays = []
        for p in parts:
            if isinstance(p, np.ndarray):
                arrays.append(p.astype(object))
            else:
                one = np.empty(1, dtype=object)
                one[0] = p
                arrays.append(one)
        return np.concatenate(arrays)


EXACT = Ops(smooth=False)
SMOOTH = Ops(smooth=True)


def casadi_ops(cap_mode: str = "smooth", meter_mode: str = "smooth") -> SymbolicOps:
    import casadi as ca

    return SymbolicOps(ca.exp, ca.sqrt, cap_mode=cap_mode, meter_mode=meter_mode)


def pyomo_ops(cap_mode: str = "smooth", meter_mode: str = "smooth") -> SymbolicOps:
    import pyomo.environ as pyo

    return SymbolicOps(pyo.exp, pyo.sqrt, cap_mode=cap_mode, meter_mode=meter_mode)


def as_objects(values: Any) -> np.ndarray:
    """A 1-D object array holding the given scalars (symbolic variables)."""
    seq = list(values)
    out = np.empty(len(seq), dtype=object)
    for i, x in enumerate(seq):
        out[i] = x
    return out
