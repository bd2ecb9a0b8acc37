"""Loop-detector stations (Caltrans PeMS 5-minute station files) -> observed fields on a segment grid.

**Station file** (PeMS "Station 5-Minute", comma-separated, no header; a header row naming the columns
is accepted too): ``Timestamp, Station, District, Freeway, Direction, Lane Type, Station Length,
Samples, % Observed, Total Flow, Avg Occupancy, Avg Speed``, then per lane ``Samples, Flow, Avg Occ,
Avg Speed, Observed``. Units are PeMS's: timestamps are local ``MM/DD/YYYY HH:MM:SS`` at the start of the
5-minute interval, flow is vehicles per interval (all lanes), occupancy a fraction (0..1), speed mph.
An empty field is a missing sample. The per-lane columns are not needed and not read.

**Metadata file** (PeMS station metadata, tab- or comma-separated, with a header): ``ID``, ``Abs_PM``
(absolute postmile, miles), ``Lanes``, ``Type`` (``ML`` mainline, ``OR`` on-ramp, ``FR`` off-ramp;
others, e.g. HOV ``HV``, are ignored) and optionally ``Dir``.

**To fields**: mile and mph in, metric inside. The grid runs in the direction of travel over
``[from_mile, to_mile]`` (north/east: increasing postmile; south/west: decreasing), cells of ``cell_m``
and steps of ``step_s``; each 5-minute value sits at its interval's midpoint and is interpolated
linearly in time (held beyond the first and last). Flow and speed are interpolated linearly in
space between mainline stations (held beyond the end stations); lanes are the nearest station's.
Density is flow / speed, or, with ``density_from="occupancy"`` (or where a station reports no speed),
occupancy / effective vehicle length (:data:`EFFECTIVE_VEHICLE_LENGTH_M`, 6.7 m = 22 ft, vehicle plus
detector) per lane; speed is then flow / density. Ramp stations give each on-ramp cell its inflow
series (veh/h) and each off-ramp cell its split ratio exit / (mainline flow of the cell + exit), written
to ``ramps.csv``. ``% observed`` (PeMS's share of samples that were measured, not imputed) is carried
to every cell and step (the smaller of the two stations it was interpolated from) in ``pct_observed.npy``;
``meta.json`` lists the stations below :data:`LOW_OBSERVED_PCT`.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from ccong.io.csv_columns import NUL_FIX, nul_at
from ccong.io.errors import DataFormatError
from ccong.io.observed import ObservedFields, save_observed
from ccong.units import KM_PER_MI

EFFECTIVE_VEHICLE_LENGTH_M = 6.7
INTERVAL_S = 300.0
LOW_OBSERVED_PCT = 50.0
#: the leading columns of a PeMS station 5-minute file, in order
PEMS_COLUMNS = ("timestamp", "station", "district", "freeway", "direction", "lane_type", "station_length",
                "samples", "pct_observed", "total_flow", "avg_occupancy", "avg_speed")
_ALIASES = {"% observed": "pct_observed", "percent_observed": "pct_observed", "observed": "pct_observed",
            "flow": "total_flow", "occupancy": "avg_occupancy", "speed": "avg_speed", "avg occ": "avg_occupancy",
            "time": "timestamp", "station_id": "station", "id": "station", "freeway #": "freeway",
            "direction of travel": "direction"}
TYPES = {"ML": "mainline", "OR": "on-ramp", "FR": "off-ramp"}


@dataclass
class StationSeries:
    """One station's 5-minute series (interval start times in s since the first interval)."""

    station: str
    time_s: np.ndarray
    flow_veh_h: np.ndarray  # all lanes; NaN = missing
    occupancy: np.ndarray  # fraction
    speed_kmh: np.ndarray  # NaN = not reported
    pct_observed: np.ndarray  # 0..100


@dataclass
class StationMeta:
    station: str
    abs_pm: float  # miles
    lanes: float
    kind: str  # mainline, on-ramp, off-ramp


@dataclass
class StationFields:
    """Fields built from stations plus what was observed and how."""

    observed: ObservedFields
    pct_observed: np.ndarray  # (T, C) percent
    on_ramp_flow: dict[int, np.ndarray] = field(default_factory=dict)  # cell -> (T,) veh/h
    off_ramp_split: dict[int, np.ndarray] = field(default_factory=dict)  # cell -> (T,) share
    notes: list[str] = field(default_factory=list)


def _norm(name: str) -> str:
    n = name.strip().lower()
    n = _ALIASES.get(n, n)
    return n.replace(" ", "_").replace("%", "pct")


def _parse_time(raw: str, path: str, row: int) -> datetime:
    for fmt in ("%m/%d/%Y %H:%M:%S", "%m/%d/%Y %H:%M", "%Y-%m-%d %H:%M:%S", "%Y-%m-%dT%H:%M:%S"):
        try:
            return datetime.strptime(raw.strip(), fmt)
        except ValueError:
            continue
    raise DataFormatError(path, f"'{raw}' is not a timestamp", "write MM/DD/YYYY HH:MM:SS (PeMS) or ISO 8601",
                          row=row, column="timestamp")


def _num(raw: str, path: str, row: int, column: str) -> float:
    if raw.strip() == "":
        return float("nan")
    try:
        return float(raw)
    except ValueError:
        raise DataFormatError(path, f"'{raw}' is not a number", f"give a number (or leave it empty if missing) in "
                              f"{column}", row=row, column=column) from None


def _refuse_nul(name: str, text: str, delimiter: str) -> None:
    found = nul_at(text, delimiter)
    if found is not None:
        raise DataFormatError(name, f"a NUL character (\\x00) in line {found[0]}, column {found[1]}", NUL_FIX)


def read_station_file(data: bytes, name: str) -> tuple[dict[str, StationSeries], datetime]:
    """A PeMS station 5-minute file (bytes, ``name`` for the messages) -> series per station (times in s
    since the first interval) and that first interval's start."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise DataFormatError(name, "not text (a compressed .gz download?)",
                              "unpack it (gunzip) and give the CSV text file") from None
    _refuse_nul(name, text, ",")
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    if not rows:
        raise DataFormatError(name, "empty file", "give the PeMS station 5-minute rows")
    first = rows[0]
    header = [_norm(c) for c in first]
    has_header = "timestamp" in header or "station" in header
    if has_header:
        cols = {c: header.index(c) for c in PEMS_COLUMNS if c in header}
        need = ("timestamp", "station", "total_flow", "avg_occupancy", "avg_speed", "pct_observed")
        missing = [c for c in need if c not in cols]
        if missing:
            raise DataFormatError(name, f"no column {', '.join(missing)}",
                                  "name the columns as PeMS does (Timestamp, Station, ..., % Observed, Total Flow, "
                                  "Avg Occupancy, Avg Speed), or give the file without a header", row=0)
        body, first_row = rows[1:], 1
    else:
        if len(first) < len(PEMS_COLUMNS):
            raise DataFormatError(name, f"{len(first)} columns, a PeMS station 5-minute row has at least "
                                  f"{len(PEMS_COLUMNS)}", "give the rows as PeMS writes them: " + ", ".join(PEMS_COLUMNS),
                                  row=1)
        cols = {c: i for i, c in enumerate(PEMS_COLUMNS)}
        body, first_row = rows, 1
    raw: dict[str, list[tuple[datetime, float, float, float, float]]] = {}
    for i, r in enumerate(body, start=first_row):
        if len(r) <= max(cols.values()):
            raise DataFormatError(name, f"{len(r)} columns, expected at least {max(cols.values()) + 1}",
                                  "give every row the same PeMS columns", row=i)
        t = _parse_time(r[cols["timestamp"]], name, i)
        st = r[cols["station"]].strip()
        flow = _num(r[cols["total_flow"]], name, i, "total flow")
        occ = _num(r[cols["avg_occupancy"]], name, i, "avg occupancy")
        spd = _num(r[cols["avg_speed"]], name, i, "avg speed")
        pct = _num(r[cols["pct_observed"]], name, i, "% observed")
        if flow < 0 or occ < 0 or spd < 0:
            raise DataFormatError(name, "negative flow, occupancy or speed", "give values >= 0 (empty = missing)",
                                  row=i)
        if occ > 1.0 + 1e-9:
            raise DataFormatError(name, f"occupancy {occ:g} above 1", "give occupancy as a fraction 0..1 as PeMS "
                                  "does (not percent)", row=i, column="avg occupancy")
        raw.setdefault(st, []).append((t, flow, occ, spd, 0.0 if np.isnan(pct) else pct))
    if not raw:
        raise DataFormatError(name, "no data rows", "give the PeMS station 5-minute rows")
    t0 = min(rec[0] for recs in raw.values() for rec in recs)
    out: dict[str, StationSeries] = {}
    for st, recs in raw.items():
        recs.sort(key=lambda x: x[0])
        ts = np.array([(rec[0] - t0).total_seconds() for rec in recs])
        if np.any(np.diff(ts) <= 0):
            raise DataFormatError(name, f"station {st} has two rows for one timestamp",
                                  "give one row per station and 5-minute interval")
        arr = np.array([rec[1:] for rec in recs], dtype=float)
        out[st] = StationSeries(st, ts, arr[:, 0] * 3600.0 / INTERVAL_S, arr[:, 1], arr[:, 2] * KM_PER_MI, arr[:, 3])
    return out, t0


def read_station_meta(data: bytes, name: str) -> dict[str, StationMeta]:
    """A PeMS station metadata file (tab- or comma-separated, header ID, Abs_PM, Lanes, Type, ...)."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise DataFormatError(name, "not text", "give the station metadata as a tab- or comma-separated text file") \
            from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise DataFormatError(name, "empty file", "give a header (ID, Abs_PM, Lanes, Type) and one row per station")
    delim = "\t" if "\t" in lines[0] else ","
    _refuse_nul(name, text, delim)
    rows = list(csv.reader(lines, delimiter=delim))
    header = [c.strip().lower() for c in rows[0]]
    want = {"id": ("id", "station", "station_id"), "abs_pm": ("abs_pm", "abs pm", "absolute_postmile"),
            "lanes": ("lanes",), "type": ("type",)}
    idx: dict[str, int] = {}
    for key, names in want.items():
        found = [header.index(n) for n in names if n in header]
        if not found:
            raise DataFormatError(name, f"no column {key.upper() if key != 'abs_pm' else 'Abs_PM'}",
                                  "give the PeMS metadata header: ID, Fwy, Dir, ..., Abs_PM, ..., Type, Lanes", row=0)
        idx[key] = found[0]
    out: dict[str, StationMeta] = {}
    for i, r in enumerate(rows[1:], start=1):
        if len(r) <= max(idx.values()):
            raise DataFormatError(name, f"{len(r)} columns but the header has {len(header)}",
                                  "give one value per column", row=i)
        st = r[idx["id"]].strip()
        kind = TYPES.get(r[idx["type"]].strip().upper())
        if kind is None:
            continue  # HOV, collector-distributor, freeway-freeway: not on the modelled mainline
        try:
            pm = float(r[idx["abs_pm"]])
            lanes = float(r[idx["lanes"]])
        except ValueError:
            raise DataFormatError(name, "Abs_PM and Lanes must be numbers", "give the absolute postmile (miles) "
                                  "and the lane count", row=i) from None
        if kind == "mainline" and lanes < 1:
            raise DataFormatError(name, f"station {st}: {lanes:g} lanes", "give the mainline lane count (>= 1)",
                                  row=i, column="Lanes")
        if st in out:
            raise DataFormatError(name, f"station {st} appears twice", "give one row per station", row=i)
        out[st] = StationMeta(st, pm, lanes, kind)
    return out


def _in_time(s: StationSeries, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Interval-mean values at their midpoints, missing ones skipped, interpolated at times t (s)."""
    ok = np.isfinite(values)
    if not ok.any():
        return np.full(len(t), np.nan)
    return np.interp(t, s.time_s[ok] + INTERVAL_S / 2, values[ok])


def _in_space(x_st: np.ndarray, values: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(T, S) station values at positions x_st (increasing) -> (T, C) at positions x (held at the ends)."""
    return np.stack([np.interp(x, x_st, row) for row in values])


@dataclass(frozen=True)
class _Grid:
    """The cells of the fields along the direction of travel: km from the upstream end of the mile range."""

    direction: str  # N, S, E or W (of travel)
    from_mile: float
    to_mile: float
    cell_m: float
    cells: int

    @property
    def increasing(self) -> bool:
        """North and east: postmiles grow in the direction of travel."""
        return self.direction in "NE"

    @property
    def length_km(self) -> float:
        return (self.to_mile - self.from_mile) * KM_PER_MI

    @property
    def centres(self) -> np.ndarray:
        return (np.arange(self.cells) + 0.5) * self.cell_m / 1000.0

    @property
    def edges(self) -> np.ndarray:
        return np.arange(self.cells + 1) * self.cell_m / 1000.0

    def along(self, pm: float) -> float:
        """A postmile's position, km from the upstream end."""
        return (pm - self.from_mile) * KM_PER_MI if self.increasing else (self.to_mile - pm) * KM_PER_MI

    def cell_of(self, pm: float) -> int:
        return min(int(np.searchsorted(self.edges, self.along(pm), side="right") - 1), self.cells - 1)


@dataclass
class _MainlineStations:
    """The mainline stations that have data, upstream first, each series at the fields' times."""

    stations: list[str] = field(default_factory=list)
    flow: list[np.ndarray] = field(default_factory=list)  # veh/h, all lanes
    speed: list[np.ndarray] = field(default_factory=list)  # km/h
    density: list[np.ndarray] = field(default_factory=list)  # veh/km/lane
    pct_observed: list[np.ndarray] = field(default_factory=list)
    km: list[float] = field(default_factory=list)
    lanes: list[float] = field(default_factory=list)


def _grid(st_name: str, meta_name: str, direction: str, from_mile: float, to_mile: float, cell_m: float,
          density_from: str) -> _Grid:
    """The checked arguments as a grid; refusals name the file and the fix."""
    d = direction.strip().upper()[:1]
    if d not in "NSEW":
        raise DataFormatError(st_name, f"direction '{direction}'", "give N, S, E or W (the direction of travel)")
    if to_mile <= from_mile:
        raise DataFormatError(meta_name, f"mile range {from_mile:g}..{to_mile:g} is empty",
                              "give --from-mile below --to-mile (absolute postmiles)")
    if density_from not in ("auto", "flow-speed", "occupancy"):
        raise ValueError("density_from: give auto, flow-speed or occupancy")
    length_km = (to_mile - from_mile) * KM_PER_MI
    cells = int(np.floor(length_km * 1000.0 / cell_m + 1e-9))
    if cells < 3:
        raise DataFormatError(meta_name, f"{length_km:.2f} km makes {cells} cells of {cell_m:g} m",
                              "give a longer mile range or shorter cells (at least 3 cells: 2 boundary + 1)")
    return _Grid(d, from_mile, to_mile, cell_m, cells)


def _mainline_at_times(series: dict[str, StationSeries], info: dict[str, StationMeta], mainline: list[str],
                       t: np.ndarray, density_from: str, effective_vehicle_length_m: float, st_name: str,
                       grid: _Grid, notes: list[str]) -> _MainlineStations:
    """Each mainline station's flow, speed, density and % observed at times ``t``; density from flow / speed,
    or from occupancy (then speed = flow / density); a station without any flow is noted and left out."""
    out = _MainlineStations()
    for st in mainline:
        s, m = series[st], info[st]
        flow = _in_time(s, s.flow_veh_h, t)
        if not np.isfinite(flow).any():
            notes.append(f"station {st}: no flow at all (ignored)")
            continue
        occ = _in_time(s, s.occupancy, t)
        spd = _in_time(s, s.speed_kmh, t)
        use_occ = density_from == "occupancy" or (density_from == "auto" and not np.isfinite(spd).all())
        if use_occ:
            if not np.isfinite(occ).all():
                raise DataFormatError(st_name, f"station {st} reports neither speed nor occupancy",
                                      "give Avg Speed or Avg Occupancy for every mainline station")
            k_lane = occ / (effective_vehicle_length_m / 1000.0)
            spd = np.where(k_lane > 0, flow / np.maximum(k_lane * m.lanes, 1e-9), np.nan)
        else:
            k_lane = flow / np.maximum(spd, 1.0) / m.lanes
        out.stations.append(st)
        out.flow.append(flow)
        out.speed.append(spd)
        out.density.append(k_lane)
        out.pct_observed.append(_in_time(s, s.pct_observed, t))
        out.km.append(grid.along(m.abs_pm))
        out.lanes.append(m.lanes)
    return out


def _mainline_in_space(ml: _MainlineStations, grid: _Grid, density_from: str, st_name: str
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(T, C) flow, density (veh/km, all lanes), speed and % observed of every cell, and its (C,) lanes (the
    nearest station's): the stations' series interpolated in space."""
    centres = grid.centres
    x_arr = np.array(ml.km)
    q_cells = _in_space(x_arr, np.array(ml.flow).T, centres)
    v_raw = np.array(ml.speed).T
    if not np.isfinite(v_raw).all():
        raise DataFormatError(st_name, "a mainline station has no speed at some step (and zero occupancy)",
                              "give speeds, or use density from occupancy (--density-from occupancy)")
    v_cells = _in_space(x_arr, v_raw, centres)
    lanes = np.array([ml.lanes[int(np.argmin(np.abs(x_arr - c)))] for c in centres])
    if density_from == "occupancy":
        k_cells = _in_space(x_arr, np.array(ml.density).T, centres) * lanes
        v_cells = q_cells / np.maximum(k_cells, 1e-6)
    else:
        k_cells = q_cells / np.maximum(v_cells, 1.0)
    # each cell's % observed: the smaller of the two stations it lies between (the end station beyond them)
    pct_raw = np.array(ml.pct_observed).T
    hi = np.clip(np.searchsorted(x_arr, centres), 0, len(x_arr) - 1)
    lo = np.clip(hi - 1, 0, len(x_arr) - 1)
    lo = np.where(centres < x_arr[0], hi, lo)
    pct_cells = np.minimum(pct_raw[:, lo], pct_raw[:, hi])
    return q_cells, k_cells, v_cells, pct_cells, lanes


def _ramps(in_range: dict[str, StationMeta], series: dict[str, StationSeries], t: np.ndarray, grid: _Grid,
           q_cells: np.ndarray, notes: list[str]
           ) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray], np.ndarray, np.ndarray]:
    """Each ramp station's cell marked (on- or off-ramp), with the on-ramp cells' inflows (veh/h, summed per
    cell) and the off-ramp cells' splits exit / (mainline flow + exit); a ramp without flow is noted."""
    on_flow: dict[int, np.ndarray] = {}
    off_split: dict[int, np.ndarray] = {}
    on_map = np.zeros(grid.cells, dtype=bool)
    off_map = np.zeros(grid.cells, dtype=bool)
    for st, m in sorted(in_range.items()):
        if m.kind == "mainline":
            continue
        cell = grid.cell_of(m.abs_pm)
        measured = _in_time(series[st], series[st].flow_veh_h, t) if st in series else np.full(len(t), np.nan)
        ramp_flow = measured if np.isfinite(measured).any() else None
        if ramp_flow is None:
            notes.append(f"{m.kind} station {st}: no flow (its cell is marked, its series left to the calibration)")
        if m.kind == "on-ramp":
            on_map[cell] = True
            if ramp_flow is not None:
                on_flow[cell] = on_flow.get(cell, 0.0) + ramp_flow
        else:
            off_map[cell] = True
            if ramp_flow is not None:
                off_split[cell] = off_split.get(cell, 0.0) + ramp_flow
    for cell, exits in off_split.items():
        off_split[cell] = np.clip(exits / np.maximum(q_cells[:, cell] + exits, 1.0), 0.0, 0.95)
    return on_flow, off_split, on_map, off_map


def stations_to_fields(
    stations: tuple[str, bytes], meta: tuple[str, bytes], direction: str, from_mile: float, to_mile: float,
    cell_m: float = 400.0, step_s: float = 10.0, density_from: str = "auto",
    effective_vehicle_length_m: float = EFFECTIVE_VEHICLE_LENGTH_M, duration_s: float | None = None,
) -> StationFields:
    """Observed fields on a grid of ``cell_m`` x ``step_s`` from (name, bytes) of a station file and its
    metadata (see the module doc). ``direction``: N, S, E or W (the direction of travel). In steps: read
    both files, check the arguments into a grid, the mainline stations' series at the fields' times, then
    in space, the ramps' cells and series, and the meta of what was done."""
    st_name, meta_name = stations[0], meta[0]
    series, t0 = read_station_file(stations[1], st_name)
    info = read_station_meta(meta[1], meta_name)
    grid = _grid(st_name, meta_name, direction, from_mile, to_mile, cell_m, density_from)
    unknown = sorted(set(series) - set(info))
    notes = [f"stations without metadata (ignored): {', '.join(unknown)}"] if unknown else []
    in_range = {st: m for st, m in info.items() if 0.0 <= grid.along(m.abs_pm) <= grid.length_km + 1e-9}
    mainline = sorted((st for st, m in in_range.items() if m.kind == "mainline" and st in series),
                      key=lambda s: grid.along(info[s].abs_pm))
    t_end = max(float(s.time_s[-1]) for s in series.values()) + INTERVAL_S
    duration = duration_s if duration_s is not None else t_end
    steps = int(np.floor(duration / step_s + 1e-9))
    t = np.arange(steps) * step_s + step_s / 2

    ml = _mainline_at_times(series, info, mainline, t, density_from, effective_vehicle_length_m, st_name, grid,
                            notes)
    if len(ml.stations) < 1:
        raise DataFormatError(meta_name, f"no mainline (Type ML) station with data between postmiles {from_mile:g} "
                              f"and {to_mile:g}", "widen the mile range or check the station IDs of both files")
    q_cells, k_cells, v_cells, pct_cells, lanes = _mainline_in_space(ml, grid, density_from, st_name)
    on_flow, off_split, on_map, off_map = _ramps(in_range, series, t, grid, q_cells, notes)

    low = sorted({st for st in mainline if np.nanmean(series[st].pct_observed) < LOW_OBSERVED_PCT})
    meta_out: dict[str, Any] = {
        "source": "stations", "start": t0.isoformat(), "stations_file": st_name, "meta_file": meta_name,
        "direction": grid.direction,
        "from_mile": from_mile, "to_mile": to_mile, "cell_km": cell_m / 1000.0, "step_s": step_s,
        "density_from": "occupancy" if density_from == "occupancy" else (
            "flow/speed" if density_from == "flow-speed" else "flow/speed, occupancy where no speed"),
        "effective_vehicle_length_m": effective_vehicle_length_m,
        "mainline_stations": [{"station": st, "km": float(grid.along(info[st].abs_pm)), "lanes": info[st].lanes,
                               "mean_pct_observed": float(np.nanmean(series[st].pct_observed))} for st in mainline],
        "low_observed_stations": low, "mean_pct_observed": float(np.mean(pct_cells)),
        "notes": notes,
    }
    obs = ObservedFields(flow_veh_h=q_cells, density_veh_km=k_cells, speed_kmh=v_cells, lanes=lanes,
                         on_ramp=on_map, off_ramp=off_map, cell_km=cell_m / 1000.0, step_s=step_s, meta=meta_out,
                         source=st_name)
    obs.validate()
    return StationFields(observed=obs, pct_observed=pct_cells, on_ramp_flow=on_flow, off_ramp_split=off_split,
                         notes=notes)


def write_station_fields(sf: StationFields, directory: str | Path) -> Path:
    """The observed-fields directory (matrices + meta.json), ``pct_observed.npy`` and ``ramps.csv``."""
    d = save_observed(sf.observed, directory)
    np.save(d / "pct_observed.npy", sf.pct_observed)
    if sf.on_ramp_flow or sf.off_ramp_split:
        steps = sf.observed.steps
        cols = {"time_s": np.arange(steps) * sf.observed.step_s}
        for cell, f in sorted(sf.on_ramp_flow.items()):
            cols[f"on_ramp_cell{cell}_veh_h"] = f
        for cell, b in sorted(sf.off_ramp_split.items()):
            cols[f"off_ramp_cell{cell}_share"] = b
        lines = [",".join(cols)]
        lines += [",".join(f"{cols[c][k]:.6g}" for c in cols) for k in range(steps)]
        (d / "ramps.csv").write_text("\n".join(lines) + "\n")
    meta = json.loads((d / "meta.json").read_text())
    meta["pct_observed_file"] = "pct_observed.npy"
    (d / "meta.json").write_text(json.dumps(meta, indent=2))
    return d
