"""The result of one analysis: plain data (a summary dict, per-window records, arrays) that the CLI
writes, the database stores and the figure code reads."""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def arrays_npz(arrays: dict[str, np.ndarray]) -> bytes:
    """Named arrays as compressed npz bytes (how the database stores fields)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in arrays.items()})  # type: ignore[arg-type]
    return buf.getvalue()


def arrays_from_npz(data: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


class Cancelled(Exception):
    """The analysis was cancelled between two windows."""


class BudgetExceeded(RuntimeError):
    """The analysis ran past its wall-time budget (options.max_total_s) and stopped between windows."""


@dataclass
class Progress:
    windows_done: int
    windows_total: int
    elapsed_s: float

    @property
    def eta_s(self) -> float | None:
        if self.windows_done == 0:
            return None
        return self.elapsed_s / self.windows_done * (self.windows_total - self.windows_done)


@dataclass
class Geometry:
    """What the figures need to draw the corridor."""

    length_km: list[float]
    lanes: list[float]
    control_first: int
    control_last: int
    step_s: float
    on_ramps: list[int] = field(default_factory=list)
    off_ramps: list[int] = field(default_factory=list)

    @property
    def position_km(self) -> np.ndarray:
        """Upstream edge of each segment, km from the corridor start."""
        return np.concatenate([[0.0], np.cumsum(self.length_km)[:-1]])

    @property
    def lane_drops_km(self) -> list[float]:
        ends = np.cumsum(self.length_km)
        return [float(ends[i]) for i in range(len(self.lanes) - 1) if self.lanes[i + 1] < self.lanes[i] - 0.5]


@dataclass
class AnalysisResult:
    summary: dict[str, Any]
    windows: list[dict[str, Any]]
    #: arrays, rows = steps (``engine.state_fields`` names them): per run (``_uncontrolled``, ``_controlled``)
    #: density veh/km/lane and speed km/h (T+1, n), flow veh/h (T, n), origin queue veh (T+1,), and with
    #: ramps their queues and flows; and each applied control (``speed_limits`` km/h, T rows)
    fields: dict[str, np.ndarray]
    geometry: Geometry
    observed: dict[str, np.ndarray] | None = None  # speed/density fields the scenario came from, if any

    def fields_npz(self) -> bytes:
        arrays = dict(self.fields)
        for k, v in (self.observed or {}).items():
            arrays[f"observed_{k}"] = v
        return arrays_npz(arrays)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe description without the arrays (see :meth:`fields_npz`)."""
        return {"summary": self.summary, "windows": self.windows, "geometry": self.geometry.__dict__}

    @classmethod
    def from_stored(cls, data: dict[str, Any], npz: bytes) -> AnalysisResult:
        arrays = arrays_from_npz(npz)
        observed = {k[len("observed_"):]: v for k, v in arrays.items() if k.startswith("observed_")}
        fields = {k: v for k, v in arrays.items() if not k.startswith("observed_")}
        return cls(
            summary=data["summary"],
            windows=data["windows"],
            fields=fields,
            geometry=Geometry(**data["geometry"]),
            observed=observed or None,
        )
