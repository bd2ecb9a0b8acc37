"""The scenario schema: one corridor, its METANET parameters and one analysis period.

Units are metric throughout (km, h, veh/h, veh/km/lane, km/h, s); conversion to US units happens
only at the edges (figures, tables, the dashboard).
"""

from __future__ import annotations

from functools import cached_property
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ccong.model.metanet import Params, State, params_from_arrays
from ccong.model.simulate import Exogenous

#: above this the explicit METANET update was seen to oscillate (see Scenario.stability_warnings)
ANTICIPATION_NUMBER_LIMIT = 0.35


class ScenarioError(ValueError):
    """A scenario that cannot be simulated, with a message naming the field and the fix."""


class SegmentParams(BaseModel):
    """METANET parameters of one segment (paper, Table 1)."""

    model_config = ConfigDict(extra="forbid")

    v_free_kmh: float = Field(gt=0, le=200, description="free-flow speed, km/h")
    rho_cr_veh_km_lane: float = Field(gt=0, le=150, description="critical density, veh/km/lane")
    alpha: float = Field(gt=0, le=10, description="exponent of the fundamental diagram (dimensionless)")
    tau_s: float = Field(gt=0, le=600, description="relaxation time, s")
    nu_km2_h: float = Field(ge=0, le=500, description="anticipation constant, km^2/h")
    kappa_veh_km_lane: float = Field(gt=0, le=500, description="anticipation offset, veh/km/lane")


class Segment(SegmentParams):
    length_km: float = Field(gt=0, le=10, description="segment length, km")
    lanes: float = Field(ge=1, le=12, description="lanes; fractional where the count changes inside the segment")


class OnRamp(BaseModel):
    """An on-ramp. Without a capacity its series enters the segment directly (the paper's model); with one
    it has a queue and serves min(demand + queue/delta, metering rate, capacity x the merge segment's free
    share) (``model.metanet.ramp_outflow``), and ramp metering may control it."""

    model_config = ConfigDict(extra="forbid")
    segment: int = Field(ge=0, description="index of the segment the ramp joins (0 = most upstream)")
    inflow_veh_h: list[float] = Field(description="demand (arrivals) per step, veh/h (length T)")
    capacity_veh_h: float | None = Field(
        default=None, gt=0, le=6000,
        description="ramp capacity C_r, veh/h; given, the ramp queues and can be metered; omitted, the inflow "
        "series enters directly",
    )
    metered: bool = Field(default=True, description="ramp metering may control this ramp (needs capacity_veh_h)")
    max_queue_veh: float | None = Field(
        default=None, gt=0, le=10_000,
        description="longest queue the ramp may hold before it spills onto the arterial, veh (a constraint of "
        "ramp metering); ~ storage length / 7 m per vehicle and lane",
    )

    @property
    def queued(self) -> bool:
        return self.capacity_veh_h is not None


class OffRamp(BaseModel):
    model_config = ConfigDict(extra="forbid")
    segment: int = Field(ge=0, description="index of the segment the ramp leaves")
    split_ratio: list[float] = Field(description="share of the segment's outflow that exits, per step (length T), in [0, 1)")


class ControlZone(BaseModel):
    """Contiguous range of segments with speed limits, both ends included."""

    model_config = ConfigDict(extra="forbid")
    first_segment: int = Field(ge=0)
    last_segment: int = Field(ge=0)

    @model_validator(mode="after")
    def _ordered(self) -> ControlZone:
        if self.last_segment < self.first_segment:
            raise ValueError("control_zone.last_segment must be >= control_zone.first_segment")
        return self


class InitialState(BaseModel):
    model_config = ConfigDict(extra="forbid")
    density_veh_km_lane: list[float] = Field(description="per segment, veh/km/lane")
    speed_kmh: list[float] = Field(description="per segment, km/h")
    queue_veh: float = Field(default=0.0, ge=0, description="vehicles waiting at the mainline origin")


class Scenario(BaseModel):
    """A corridor, its parameters and the series of one analysis period.

    When ``initial_state`` is omitted every segment starts at 90 km/h with density
    demand(0) / (lanes(0) x 90) veh/km/lane and the queue is empty (the default of the paper's code).
    """

    model_config = ConfigDict(extra="forbid")

    name: str = Field(default="scenario", max_length=200)
    segments: list[Segment] = Field(min_length=1, max_length=400)
    capacity_veh_h_lane: float = Field(default=2400.0, gt=0, le=4000, description="Q, veh/h/lane")
    rho_max_veh_km_lane: float = Field(default=180.0, gt=0, le=400, description="jam density, veh/km/lane")
    step_s: float = Field(default=10.0, ge=0.1, le=600, description="time step delta, s")
    steps: int = Field(ge=1, le=100_000, description="number of steps T")
    demand_veh_h: list[float] = Field(description="upstream demand per step, veh/h (length T)")
    downstream: Literal["free"] | list[float] = Field(
        default="free",
        description="downstream boundary: 'free' (density 0, free outflow) or a density series veh/km/lane (length T)",
    )
    on_ramps: list[OnRamp] = Field(default_factory=list)
    off_ramps: list[OffRamp] = Field(default_factory=list)
    control_zone: ControlZone
    initial_state: InitialState | None = None
    posted_speed_limit_kmh: float | None = Field(
        default=None, gt=0, le=200, description="posted (static) limit, for the PHED threshold; default min v_free"
    )

    @field_validator("demand_veh_h")
    @classmethod
    def _finite_nonneg(cls, v: list[float]) -> list[float]:
        arr = np.asarray(v, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise ValueError("demand_veh_h contains NaN or infinite values; give a number (veh/h) for every step")
        if np.any(arr < 0):
            raise ValueError("demand_veh_h contains negative values; demand is a flow >= 0 veh/h")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        t = self.steps
        n = len(self.segments)
        step_h = self.step_s / 3600.0

        def need_len(name: str, series: list[float]) -> None:
            if len(series) != t:
                raise ValueError(f"{name} has {len(series)} values but steps = {t}; give one value per step")
            arr = np.asarray(series, dtype=float)
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ValueError(f"{name} must be finite and >= 0 at every step")

        need_len("demand_veh_h", self.demand_veh_h)
        if self.downstream != "free":
            need_len("downstream", self.downstream)
        for i, seg in enumerate(self.segments):
            cfl = seg.length_km / step_h
            if seg.v_free_kmh > cfl + 1e-9:
                raise ValueError(
                    f"segments[{i}]: CFL condition violated: length_km / step_s = {cfl:.1f} km/h is below "
                    f"v_free_kmh = {seg.v_free_kmh:g}; use longer segments (>= {seg.v_free_kmh * step_h:.3f} km) "
                    f"or a shorter step (<= {seg.length_km / seg.v_free_kmh * 3600:.2f} s)"
                )
            if seg.rho_cr_veh_km_lane >= self.rho_max_veh_km_lane:
                raise ValueError(f"segments[{i}].rho_cr_veh_km_lane must be below rho_max_veh_km_lane")
        for j, ramp in enumerate(self.on_ramps):
            if ramp.segment >= n:
                raise ValueError(f"on_ramps[{j}].segment = {ramp.segment} is outside the corridor (0..{n - 1})")
            need_len(f"on_ramps[{j}].inflow_veh_h", ramp.inflow_veh_h)
            if ramp.max_queue_veh is not None and not ramp.queued:
                raise ValueError(f"on_ramps[{j}].max_queue_veh needs on_ramps[{j}].capacity_veh_h: only a ramp with "
                                 "a capacity has a queue; give its capacity (veh/h), e.g. 1800 per ramp lane")
        for j, off in enumerate(self.off_ramps):
            if off.segment >= n:
                raise ValueError(f"off_ramps[{j}].segment = {off.segment} is outside the corridor (0..{n - 1})")
            need_len(f"off_ramps[{j}].split_ratio", off.split_ratio)
            if max(off.split_ratio) >= 1.0:
                raise ValueError(f"off_ramps[{j}].split_ratio must be below 1 (a share of the outflow)")
        cz = self.control_zone
        if cz.last_segment >= n:
            raise ValueError(
                f"control_zone.last_segment = {cz.last_segment} is outside the corridor; segments are 0..{n - 1}"
            )
        if self.initial_state is not None:
            s = self.initial_state
            if len(s.density_veh_km_lane) != n or len(s.speed_kmh) != n:
                raise ValueError(f"initial_state needs one density and one speed per segment ({n})")
            values = np.asarray(s.density_veh_km_lane + s.speed_kmh + [s.queue_veh], dtype=float)
            if not np.all(np.isfinite(values)):
                raise ValueError("initial_state contains NaN or infinite values; give a number for every segment")
            if min(s.density_veh_km_lane) < 0 or min(s.speed_kmh) < 0:
                raise ValueError("initial_state densities and speeds must be >= 0")
            if max(s.density_veh_km_lane) > self.rho_max_veh_km_lane:
                raise ValueError("initial_state density above rho_max_veh_km_lane")
        return self

    # ---- arrays the engines read (computed once per scenario object) ----

    @property
    def n_segments(self) -> int:
        return len(self.segments)

    @property
    def step_h(self) -> float:
        return self.step_s / 3600.0

    @cached_property
    def arrays(self) -> ScenarioArrays:
        return ScenarioArrays.from_scenario(self)

    @cached_property
    def params(self) -> Params:
        return params_from_arrays(self.arrays)

    @cached_property
    def exogenous(self) -> Exogenous:
        a = self.arrays
        return Exogenous(a.demand_veh_h, a.downstream_density, a.ramp_inflow_veh_h, a.split_ratio,
                         a.ramp_demand_veh_h)

    @property
    def initial_model_state(self) -> State:
        """The state at step 0 (ramp queues start empty)."""
        a = self.arrays
        return State(a.rho0.copy(), a.v0.copy(), a.w0, np.zeros(len(a.ramp_segment)))

    def with_ramp_capacity(self, capacity_veh_h: float) -> Scenario:
        """The same scenario with every on-ramp that has no capacity given this one (so it queues and can
        be metered)."""
        data = self.model_dump()
        for ramp in data["on_ramps"]:
            if ramp.get("capacity_veh_h") is None:
                ramp["capacity_veh_h"] = capacity_veh_h
        return Scenario.model_validate(data)

    def control_mask(self) -> np.ndarray:
        mask = np.zeros(self.n_segments, dtype=bool)
        mask[self.control_zone.first_segment : self.control_zone.last_segment + 1] = True
        return mask

    def stability_warnings(self) -> list[str]:
        """Parameter sets for which the explicit update is known to oscillate or lose positivity."""
        out: list[str] = []
        a = self.arrays
        relax = self.step_s / a.tau_s
        if np.any(relax > 1.0):
            out.append(
                f"step_s / tau_s = {relax.max():.2f} > 1: the speed relaxation overshoots; use tau_s >= step_s"
            )
        # speed reacts to the density gradient (anticipation) and density to the speed gradient, so the
        # pair acts like diffusion of density with number nu*delta^2/(tau*L^2) * rho/(rho+kappa); the
        # explicit update oscillates when it is large (synthetic bottleneck at peak 5500: nu = 30 -> 0.24
        # stable, nu = 45 -> 0.36 visibly oscillating, nu = 60 -> 0.47 diverged to NaN without the speed floor and
        # oscillates to a standstill with it, nu = 80 -> 0.63 diverges).
        number = (
            a.nu_km2_h * self.step_h**2 / (a.tau_s / 3600.0) / a.length_km**2
            * self.rho_max_veh_km_lane / (self.rho_max_veh_km_lane + a.kappa_veh_km_lane)
        )
        worst = float(np.max(number))
        if worst > ANTICIPATION_NUMBER_LIMIT:
            out.append(
                f"anticipation number nu*delta^2/(tau*L^2)*rho_max/(rho_max+kappa) reaches {worst:.2f} "
                f"(> {ANTICIPATION_NUMBER_LIMIT}): the explicit update may oscillate; lower nu_km2_h, "
                "raise kappa_veh_km_lane or tau_s, or use a shorter step_s"
            )
        out += self._off_ramp_cfl_warnings(a)
        return out

    def _off_ramp_cfl_warnings(self, a: ScenarioArrays) -> list[str]:
        """A cell with an off-ramp sends v delta / (L (1 - beta)) of its content a step (the mainline's
        q / (1 - beta)), so its CFL speed is (1 - beta) L / delta, below the plain L / delta that segments are
        checked against. Where v_free exceeds it, free-flowing traffic (what speed limits upstream can
        produce even where the uncontrolled day is jammed) empties the cell: negative densities in the exact
        model and windows whose plans cannot be evaluated."""
        out: list[str] = []
        if not a.split_ratio.size:
            return out
        worst_split = a.split_ratio.max(axis=0)
        courant = a.v_free_kmh * self.step_h / a.length_km / np.maximum(1.0 - worst_split, 1e-9)
        for i in np.flatnonzero(courant > 1.0 + 1e-9):
            limit = 1.0 - a.v_free_kmh[i] * self.step_h / a.length_km[i]
            out.append(
                f"segments[{i}]: off-ramp split_ratio up to {worst_split[i]:.2f} with v_free_kmh = "
                f"{a.v_free_kmh[i]:g}: a free-flowing step sends {courant[i]:.2f} of the cell's content (the CFL "
                f"condition with an off-ramp needs <= 1), so the exact model can empty it once traffic there runs "
                f"free; keep the split below {max(limit, 0.0):.2f} or v_free_kmh below "
                f"{(1.0 - worst_split[i]) * a.length_km[i] / self.step_h:.0f} there, or use longer segments"
            )
        return out


class ScenarioArrays:
    """Per-segment parameters and per-step series as numpy arrays (rows = steps)."""

    def __init__(self, **kw: np.ndarray | float) -> None:
        self.__dict__.update(kw)

    length_km: np.ndarray
    lanes: np.ndarray
    v_free_kmh: np.ndarray
    rho_cr_veh_km_lane: np.ndarray
    alpha: np.ndarray
    tau_s: np.ndarray
    nu_km2_h: np.ndarray
    kappa_veh_km_lane: np.ndarray
    capacity_veh_h_lane: float
    rho_max_veh_km_lane: float
    step_h: float
    demand_veh_h: np.ndarray  # (T,)
    downstream_density: np.ndarray  # (T,) veh/km/lane, 0 = free outflow
    ramp_inflow_veh_h: np.ndarray  # (T, n)
    split_ratio: np.ndarray  # (T, n)
    control_mask: np.ndarray  # (n,) bool
    rho0: np.ndarray
    v0: np.ndarray
    w0: float
    ramp_demand_veh_h: np.ndarray  # (T, r) at the queued on-ramps (those with a capacity)
    ramp_segment: np.ndarray  # (r,)
    ramp_capacity_veh_h: np.ndarray  # (r,)
    ramp_metered: np.ndarray  # (r,) bool
    ramp_max_queue_veh: np.ndarray  # (r,), inf = no limit

    @classmethod
    def from_scenario(cls, s: Scenario) -> ScenarioArrays:
        n, t = s.n_segments, s.steps

        def col(name: str) -> np.ndarray:
            return np.array([getattr(seg, name) for seg in s.segments], dtype=float)

        ramps = np.zeros((t, n))
        queued = [r for r in s.on_ramps if r.queued]
        for r in s.on_ramps:
            if not r.queued:
                ramps[:, r.segment] += np.asarray(r.inflow_veh_h, dtype=float)
        ramp_demand = np.array([r.inflow_veh_h for r in queued], dtype=float).T.reshape(t, len(queued))
        split = np.zeros((t, n))
        for off in s.off_ramps:
            split[:, off.segment] = np.asarray(off.split_ratio, dtype=np.float64)
        demand = np.asarray(s.demand_veh_h, dtype=float)
        downstream = np.zeros(t) if s.downstream == "free" else np.asarray(s.downstream, dtype=float)
        lanes = col("lanes")
        if s.initial_state is None:
            v0 = np.full(n, DEFAULT_INITIAL_SPEED_KMH)
            rho0 = np.full(n, demand[0] / (lanes[0] * DEFAULT_INITIAL_SPEED_KMH))
            w0 = 0.0
        else:
            rho0 = np.asarray(s.initial_state.density_veh_km_lane, dtype=float)
            v0 = np.asarray(s.initial_state.speed_kmh, dtype=float)
            w0 = s.initial_state.queue_veh
        return cls(
            length_km=col("length_km"),
            lanes=lanes,
            v_free_kmh=col("v_free_kmh"),
            rho_cr_veh_km_lane=col("rho_cr_veh_km_lane"),
            alpha=col("alpha"),
            tau_s=col("tau_s"),
            nu_km2_h=col("nu_km2_h"),
            kappa_veh_km_lane=col("kappa_veh_km_lane"),
            capacity_veh_h_lane=s.capacity_veh_h_lane,
            rho_max_veh_km_lane=s.rho_max_veh_km_lane,
            step_h=s.step_h,
            demand_veh_h=demand,
            downstream_density=downstream,
            ramp_inflow_veh_h=ramps,
            split_ratio=split,
            control_mask=s.control_mask(),
            rho0=rho0,
            v0=v0,
            w0=float(w0),
            ramp_demand_veh_h=ramp_demand,
            ramp_segment=np.array([r.segment for r in queued], dtype=int),
            ramp_capacity_veh_h=np.array([r.capacity_veh_h for r in queued], dtype=float),
            ramp_metered=np.array([r.metered for r in queued], dtype=bool),
            ramp_max_queue_veh=np.array([np.inf if r.max_queue_veh is None else r.max_queue_veh for r in queued]),
        )


#: the paper's code starts every segment at 90 km/h with the first demand spread over the first lanes
DEFAULT_INITIAL_SPEED_KMH = 90.0
