"""METANET: the equations (written once), arithmetic back-ends and forward simulation."""

from ccong.model.metanet import Params, params_from_arrays, step
from ccong.model.ops import EXACT, SMOOTH, Ops, smooth_min
from ccong.model.simulate import Exogenous, Trajectory, simulate, vehicle_balance

__all__ = [
    "EXACT", "SMOOTH", "Exogenous", "Ops", "Params", "Trajectory",
    "params_from_arrays", "simulate", "smooth_min", "step", "vehicle_balance",
]
