"""I-24 MOTION trajectories -> macroscopic fields with Edie's generalized definitions.

The trajectory file is a JSON array of records with ``timestamp`` (s since the epoch), ``x_position``
and ``y_position`` (feet) arrays, ``direction`` (-1 westbound, +1 eastbound) and ``length`` (feet). It is
streamed with ijson (files are gigabytes), filtered by direction and by the mile-marker range, and
each vehicle's piecewise-linear path in (time, distance) is cut exactly at the cell boundaries. For a
cell of length dx and duration dt (area A = dx dt), with D the total distance and T the total time
travelled inside it by all vehicles:

    flow q = D / A (veh/h), density rho = T / A (veh/km, all lanes), speed v = D / T (km/h).

``x_position`` is the distance along the road in feet (mile marker = x / 5280); westbound traffic
travels toward decreasing x, so the westbound grid starts (cell 0, upstream) at ``to_mile`` and the
eastbound grid at ``from_mile``. A partial cell at the downstream end of the range is dropped.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import numpy as np

from ccong.io.errors import DataFormatError

FT_M = 0.3048
MI_FT = 5280.0
BATCH_PIECES = 2_000_000


@dataclass
class FieldGrid:
    """Edie fields (steps x cells) and the totals they come from."""

    flow_veh_h: np.ndarray
    density_veh_km: np.ndarray
    speed_kmh: np.ndarray  # NaN where no vehicle was seen
    time_h: np.ndarray  # total time travelled per cell, veh-h
    distance_km: np.ndarray  # total distance travelled per cell, veh-km
    cell_m: float
    step_s: float
    vehicles: int
    meta: dict[str, Any]


def parse_time(value: str | float) -> float:
    """Seconds since the epoch from an ISO 8601 time (no offset = UTC) or a number."""
    if isinstance(value, int | float):
        return float(value)
    try:
        return float(value)
    except ValueError:
        pass
    try:
        dt = datetime.fromisoformat(value)
    except ValueError as e:
        raise ValueError(f"'{value}' is not an ISO 8601 time; write e.g. 2022-11-30T08:00:00-06:00") from e
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    return dt.timestamp()


def _direction_sign(direction: str | int) -> int:
    if isinstance(direction, int):
        if direction in (-1, 1):
            return direction
    else:
        d = direction.strip().lower()
        if d in ("west", "westbound", "w", "-1"):
            return -1
        if d in ("east", "eastbound", "e", "1", "+1"):
            return 1
    raise ValueError(f"direction {direction!r}: use 'west' (-1) or 'east' (+1)")


class EdieAccumulator:
    """Accumulates total time and distance per (step, cell) from piecewise-linear vehicle paths.

    Coordinates: ``tau`` seconds from the start of the grid, ``s`` metres downstream from its upstream end.
    """

    def __init__(self, n_steps: int, n_cells: int, step_s: float, cell_m: float) -> None:
        self.n_steps, self.n_cells = n_steps, n_cells
        self.step_s, self.cell_m = step_s, cell_m
        self.time_s = np.zeros(n_steps * n_cells)
        self.dist_m = np.zeros(n_steps * n_cells)
        self._pieces: list[tuple[np.ndarray, np.ndarray]] = []
        self._pending = 0
        self.vehicles = 0

    def add_vehicle(self, tau: np.ndarray, s: np.ndarray) -> None:
        """One vehicle's samples (time-ordered) in grid coordinates."""
        if tau.size < 2:
            return
        horizon, length = self.n_steps * self.step_s, self.n_cells * self.cell_m
        if tau[-1] <= 0 or tau[0] >= horizon or s.max() <= 0 or s.min() >= length:
            return
        self.vehicles += 1
        self._pieces.append((tau, s))
        self._pending += tau.size
        if self._pending >= BATCH_PIECES:
            self.flush()

    def flush(self) -> None:
        if not self._pieces:
            return
        t0 = np.concatenate([p[0][:-1] for p in self._pieces])
        t1 = np.concatenate([p[0][1:] for p in self._pieces])
        s0 = np.concatenate([p[1][:-1] for p in self._pieces])
        s1 = np.concatenate([p[1][1:] for p in self._pieces])
        self._pieces, self._pending = [], 0
        self._accumulate(t0, t1, s0, s1)

    def _accumulate(self, t0: np.ndarray, t1: np.ndarray, s0: np.ndarray, s1: np.ndarray) -> None:
        dt, dx = self.step_s, self.cell_m
        horizon, length = self.n_steps * dt, self.n_cells * dx
        keep = (t1 > t0) & (t1 > 0) & (t0 < horizon) & (np.maximum(s0, s1) > 0) & (np.minimum(s0, s1) < length)
        t0, t1, s0, s1 = t0[keep], t1[keep], s0[keep], s1[keep]
        if t0.size == 0:
            return
        # clip each piece to the grid's bounding box first (bounds the number of crossings)
        lo = np.zeros_like(t0)
        hi = np.ones_like(t0)
        span_t = t1 - t0
        lo = np.maximum(lo, np.where(t0 < 0, -t0 / span_t, 0.0))
        hi = np.minimum(hi, np.where(t1 > horizon, (horizon - t0) / span_t, 1.0))
        ds = s1 - s0
        moving = ds != 0
        with np.errstate(divide="ignore", invalid="ignore"):
            la = np.where(moving, (0.0 - s0) / ds, -np.inf)
            lb = np.where(moving, (length - s0) / ds, np.inf)
        lo = np.maximum(lo, np.where(moving, np.minimum(la, lb), 0.0))
        hi = np.minimum(hi, np.where(moving, np.maximum(la, lb), 1.0))
        ok = hi > lo
        t0, t1, s0, s1, lo, hi = t0[ok], t1[ok], s0[ok], s1[ok], lo[ok], hi[ok]
        t0, t1, s0, s1 = t0 + lo * (t1 - t0), t0 + hi * (t1 - t0), s0 + lo * (s1 - s0), s0 + hi * (s1 - s0)
        n = t0.size
        if n == 0:
            return
        # crossings of time lines k*dt and space lines j*dx inside each piece
        it0 = np.floor(t0 / dt).astype(np.int64)
        it1 = np.floor(t1 / dt).astype(np.int64)
        is0 = np.floor(s0 / dx).astype(np.int64)
        is1 = np.floor(s1 / dx).astype(np.int64)
        nt = it1 - it0
        ns = np.abs(is1 - is0)
        piece = np.arange(n)
        lam_parts = [np.zeros(n), np.ones(n)]
        id_parts = [piece, piece]
        if nt.sum():
            ids = np.repeat(piece, nt)
            k = _ragged_arange(nt) + 1 + it0[ids]
            lam_parts.append((k * dt - t0[ids]) / (t1[ids] - t0[ids]))
            id_parts.append(ids)
        if ns.sum():
            ids = np.repeat(piece, ns)
            step = np.sign(is1 - is0)[ids]
            j = np.where(step > 0, is0[ids] + 1 + _ragged_arange(ns), is0[ids] - _ragged_arange(ns))
            lam_parts.append((j * dx - s0[ids]) / (s1[ids] - s0[ids]))
            id_parts.append(ids)
        lam = np.clip(np.concatenate(lam_parts), 0.0, 1.0)
        pid = np.concatenate(id_parts)
        order = np.lexsort((lam, pid))
        lam, pid = lam[order], pid[order]
        same = pid[1:] == pid[:-1]
        la, lb, p = lam[:-1][same], lam[1:][same], pid[:-1][same]
        w = lb - la
        mid = (la + lb) / 2
        tm = t0[p] + mid * (t1[p] - t0[p])
        sm = s0[p] + mid * (s1[p] - s0[p])
        row = np.floor(tm / dt).astype(np.int64)
        col = np.floor(sm / dx).astype(np.int64)
        inside = (row >= 0) & (row < self.n_steps) & (col >= 0) & (col < self.n_cells) & (w > 0)
        flat = row[inside] * self.n_cells + col[inside]
        size = self.n_steps * self.n_cells
        self.time_s += np.bincount(flat, weights=(w * (t1[p] - t0[p]))[inside], minlength=size)
        self.dist_m += np.bincount(flat, weights=(w * (s1[p] - s0[p]))[inside], minlength=size)

    def fields(self, meta: dict[str, Any] | None = None) -> FieldGrid:
        self.flush()
        shape = (self.n_steps, self.n_cells)
        time_h = self.time_s.reshape(shape) / 3600.0
        dist_km = self.dist_m.reshape(shape) / 1000.0
        area = self.cell_m / 1000.0 * self.step_s / 3600.0  # km h
        with np.errstate(divide="ignore", invalid="ignore"):
            speed = np.where(time_h > 0, dist_km / time_h, np.nan)
        return FieldGrid(
            flow_veh_h=dist_km / area, density_veh_km=time_h / area, speed_kmh=speed, time_h=time_h,
            distance_km=dist_km, cell_m=self.cell_m, step_s=self.step_s, vehicles=self.vehicles,
            meta=dict(meta or {}),
        )


def _ragged_arange(counts: np.ndarray) -> np.ndarray:
    """0..c-1 for every count c, concatenated."""
    total = int(counts.sum())
    starts = np.repeat(np.cumsum(counts) - counts, counts)
    return np.arange(total) - starts


def iter_records(path: str | Path) -> Iterator[dict[str, Any]]:
    """Stream the records of a trajectory file (a JSON array of objects, or one object per line)."""
    import ijson

    p = Path(path)
    if not p.exists():
        raise DataFormatError(p, "file not found", "check the path of the trajectory file")
    with p.open("rb") as f:
        first = _first_char(f)
        if first == b"[":
            try:
                yield from ijson.items(f, "item", use_float=True)
            except ijson.JSONError as e:
                raise DataFormatError(p, f"invalid JSON ({e})", "give a JSON array of trajectory records") from e
        elif first == b"{":
            try:
                yield from ijson.items(f, "", multiple_values=True, use_float=True)
            except ijson.JSONError as e:
                raise DataFormatError(p, f"invalid JSON ({e})", "give one JSON object per record") from e
        else:
            raise DataFormatError(p, "not a JSON array of records", "give the I-24 MOTION trajectory JSON")


def _first_char(f: IO[bytes]) -> bytes:
    while True:
        c = f.read(1)
        if not c or not c.isspace():
            f.seek(f.tell() - len(c))
            return c


def edie_fields(
    records: Iterable[dict[str, Any]],
    direction: str | int,
    from_mile: float,
    to_mile: float,
    start: str | float,
    end: str | float,
    cell_m: float = 400.0,
    step_s: float = 10.0,
    source: str = "trajectories",
) -> FieldGrid:
    """Edie fields of the vehicles of one direction over [from_mile, to_mile] x [start, end)."""
    sign = _direction_sign(direction)
    if to_mile <= from_mile:
        raise ValueError("to_mile must be above from_mile (mile markers, whatever the direction)")
    t_start, t_end = parse_time(start), parse_time(end)
    if t_end <= t_start:
        raise ValueError("end must be after start")
    length_m = (to_mile - from_mile) * MI_FT * FT_M
    n_cells = int(np.floor(length_m / cell_m + 1e-9))
    n_steps = int(np.floor((t_end - t_start) / step_s + 1e-9))
    if n_cells < 1 or n_steps < 1:
        raise ValueError("the mile range or period is shorter than one cell or one step")
    acc = EdieAccumulator(n_steps, n_cells, step_s, cell_m)
    origin_ft = to_mile * MI_FT if sign < 0 else from_mile * MI_FT
    seen = 0
    for i, rec in enumerate(records):
        seen += 1
        try:
            d = int(rec["direction"])
            if d != sign:
                continue
            t = np.asarray(rec["timestamp"], dtype=float)
            x = np.asarray(rec["x_position"], dtype=float)
        except (KeyError, TypeError, ValueError) as e:
            raise DataFormatError(source, f"record {i} lacks a numeric {e}",
                                  "give timestamp, x_position (arrays) and direction (-1/+1) in every record",
                                  row=i + 1) from e
        if t.shape != x.shape:
            raise DataFormatError(source, f"record {i}: timestamp and x_position differ in length",
                                  "give one x_position per timestamp", row=i + 1)
        if t.size < 2:
            continue
        order = np.argsort(t, kind="stable")
        t, x = t[order], x[order]
        s = (origin_ft - x) * FT_M if sign < 0 else (x - origin_ft) * FT_M
        acc.add_vehicle(t - t_start, s)
    meta = {
        "direction": "west" if sign < 0 else "east", "from_mile": from_mile, "to_mile": to_mile,
        "start": datetime.fromtimestamp(t_start, UTC).isoformat(), "end": datetime.fromtimestamp(t_end, UTC).isoformat(),
        "cell_km": cell_m / 1000.0, "step_s": step_s, "records_read": seen,
        "upstream_mile": to_mile if sign < 0 else from_mile,
    }
    grid = acc.fields(meta)
    grid.meta["vehicles"] = grid.vehicles
    return grid


def trajectories_to_fields(
    path: str | Path, direction: str | int, from_mile: float, to_mile: float, start: str | float,
    end: str | float, cell_m: float = 400.0, step_s: float = 10.0,
) -> FieldGrid:
    return edie_fields(iter_records(path), direction, from_mile, to_mile, start, end, cell_m, step_s, str(path))


def write_fields(
    grid: FieldGrid, directory: str | Path, lanes: list[float] | None = None,
    on_ramp_cells: list[int] | None = None, off_ramp_cells: list[int] | None = None,
) -> Path:
    """Write q_hat/rho_hat/v_hat.npy and meta.json; the lane and ramp mappings when they are given."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    np.save(d / "q_hat.npy", grid.flow_veh_h)
    np.save(d / "rho_hat.npy", grid.density_veh_km)
    np.save(d / "v_hat.npy", grid.speed_kmh)
    c = grid.flow_veh_h.shape[1]
    if lanes is not None:
        if len(lanes) == 1:
            lanes = lanes * c
        if len(lanes) != c:
            raise ValueError(f"--lanes gives {len(lanes)} values for {c} cells; give one per cell or one for all")
        np.save(d / "lane_mapping.npy", np.asarray(lanes, dtype=float))
        for name, cells in (("on_ramp_mapping", on_ramp_cells), ("off_ramp_mapping", off_ramp_cells)):
            m = np.zeros(c, dtype=bool)
            for i in cells or []:
                if not 0 <= i < c:
                    raise ValueError(f"ramp cell {i} is outside 0..{c - 1}")
                m[i] = True
            np.save(d / f"{name}.npy", m)
    meta = dict(grid.meta)
    meta["empty_cells"] = int(np.isnan(grid.speed_kmh).sum())
    (d / "meta.json").write_text(json.dumps(meta, indent=2))
    return d
