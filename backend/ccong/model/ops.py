"""Arithmetic back-ends for the METANET equations.

The equations in :mod:`ccong.model.metanet` are written once over numpy-like arrays and an ``ops``
object that supplies the few operations that differ between engines: ``exp``, ``sqrt``, ``min`` and
``concat``. Numeric engines use float arrays; symbolic engines (CasADi, Pyomo) use numpy *object*
arrays whose elements are that engine's scalar expressions, so the same lines of algebra build the
exact plant, the smoothed plant and every optimizer formulation.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

#: smoothing parameter of the paper (sm(a, b) deviates from min(a, b) by at most sqrt(eps)/2)
SMOOTH_EPS = 1e-4


def smooth_min(a: Any, b: Any, sqrt: Callable[[Any], Any] = np.sqrt, eps: float = SMOOTH_EPS) -> Any:
    """Chen-Harker-Kanzow-Smale smooth minimum: (a + b - sqrt((a - b)^2 + eps)) / 2 (paper, eq. smoothops).

    0 <= min(a, b) - sm(a, b) <= sqrt(eps) / 2 for all a, b.
    """
    return (a + b - sqrt((a - b) ** 2 + eps)) / 2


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

    def concat(self, *parts: Any) -> np.ndarray:
        return np.concatenate([np.atleast_1d(p) for p in parts])

    def cap(self, desired: Any, limit: Any) -> Any:
        """The desired speed under a speed limit: min(V(rho), u) (smoothed when ``smooth``)."""
        return self.min(desired, limit)


class SymbolicOps(Ops):
    """Operations on object arrays of an engine's scalar expressions (always smoothed).

    With ``cap_as_constraint`` the speed-limit cap is not an operator but a choice: ``cap`` returns the
    decision variable itself (the desired speed the limit imposes) and records the pair
    (V(rho), decision) in ``cap_pairs``, for the formulation to add ``decision <= V(rho)``. The exact
    min(V, u) with u free in [0, 150] reaches exactly the desired speeds in [0, V(rho)], so this is the
    same set of controls without the kink of sm (see ``ccong.optimize.formulation``).
    """

    symbolic = True

    def __init__(
        self,
        exp: Callable[[Any], Any],
        sqrt: Callable[[Any], Any],
        eps: float = SMOOTH_EPS,
        cap_as_constraint: bool = False,
    ) -> None:
        super().__init__(smooth=True, eps=eps)
        self._exp = np.frompyfunc(exp, 1, 1)
        self._sqrt = np.frompyfunc(sqrt, 1, 1)
        self._sqrt_scalar = sqrt
        self.cap_as_constraint = cap_as_constraint
        self.cap_pairs: list[tuple[Any, Any]] = []

    def cap(self, desired: Any, limit: Any) -> Any:
        if not self.cap_as_constraint:
            return self.min(desired, limit)
        self.cap_pairs.extend(zip(desired, limit, strict=True))
        return limit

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


def casadi_ops(cap_as_constraint: bool = False) -> SymbolicOps:
    import casadi as ca

    return SymbolicOps(ca.exp, ca.sqrt, cap_as_constraint=cap_as_constraint)


def pyomo_ops(cap_as_constraint: bool = False) -> SymbolicOps:
    import pyomo.environ as pyo

    return SymbolicOps(pyo.exp, pyo.sqrt, cap_as_constraint=cap_as_constraint)


def as_objects(values: Any) -> np.ndarray:
    """A 1-D object array holding the given scalars (symbolic variables)."""
    seq = list(values)
    out = np.empty(len(seq), dtype=object)
    for i, x in enumerate(seq):
        out[i] = x
    return out
