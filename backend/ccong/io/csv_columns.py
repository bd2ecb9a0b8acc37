"""Reading CSV columns named with their unit: ``<quantity>_<unit>`` (``speed_mph``, ``length_m``), each
converted to the metric unit used inside (km, h or s, km/h, veh/km, veh/h)."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

from ccong.io.errors import DataFormatError
from ccong.units import KM_PER_MI

#: unit suffix -> factor to the internal unit of that kind
UNIT_FACTORS: dict[str, float] = {
    "": 1.0,
    # time -> s
    "s": 1.0, "min": 60.0, "h": 3600.0,
    # speed -> km/h
    "kmh": 1.0, "mph": KM_PER_MI,
    # length -> km
    "km": 1.0, "m": 1e-3, "mi": KM_PER_MI, "ft": 0.0003048,
    # densities -> veh/km (per lane where the quantity says so)
    "veh_km": 1.0, "veh_mi": 1.0 / KM_PER_MI, "veh_km_lane": 1.0, "veh_mi_lane": 1.0 / KM_PER_MI,
    # flows -> veh/h
    "veh_h": 1.0, "veh_min": 60.0, "veh_h_lane": 1.0,
    # anticipation constant
    "km2_h": 1.0,
    # split ratios
    "share": 1.0, "pct": 0.01,
}


@dataclass(frozen=True)
class Column:
    name: str
    unit: str
    factor: float


NUL_FIX = "remove it: a table is plain text, and no value, name or comment holds a NUL"


def nul_at(text: str, delimiter: str = ",") -> tuple[int, int] | None:
    """(line from 1, column from 1) of the first NUL character in a CSV text, or None (one C-speed test when
    there is none). A NUL is refused anywhere, in a cell that is read or in one that is not (a name, a
    comment): PostgreSQL cannot store it, and the docs promise its refusal everywhere."""
    if "\x00" not in text:
        return None
    for line_no, line in enumerate(text.splitlines(), start=1):
        if "\x00" in line:
            cells = next(csv.reader([line.replace("\x00", "\ufffd")], delimiter=delimiter), [])
            col = next((i for i, c in enumerate(cells, start=1) if "\ufffd" in c), 1)
            return line_no, col
    return None


def csv_rows(path: Path, data: bytes | None = None) -> tuple[list[str], list[dict[str, str]]]:
    """Header (stripped, lower-case) and rows of a CSV file, with errors that name the file and row.

    ``data`` is the file's content when it did not come from disk (an upload); ``path`` then only
    names it in the messages."""
    if data is None:
        if not path.exists():
            raise DataFormatError(path, "file not found", "check the path")
        data = path.read_bytes()
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise DataFormatError(path, "not UTF-8 text", "save the table as CSV (UTF-8)") from e
    numbered = [(i, ln) for i, ln in enumerate(text.splitlines(), start=1)
                if ln.strip() and not ln.lstrip().startswith("#")]
    nul = nul_at(text)
    if nul is not None:
        line_no, col = nul
        row = next((k for k, (i, _) in enumerate(numbered) if i == line_no), None)
        header_cells = next(csv.reader([numbered[0][1].replace("\x00", "")]), []) if numbered else []
        column = header_cells[col - 1].strip().lower() if 0 < col <= len(header_cells) else f"{col}"
        where = f"line {line_no}" + (", a comment" if row is None else "")
        raise DataFormatError(path, f"a NUL character (\\x00) in {where}", NUL_FIX, row=row,
                              column=column if row is not None else None)
    lines = [ln for _, ln in numbered]
    if not lines:
        raise DataFormatError(path, "empty file", "write a header row and one row per record")
    reader = csv.reader(lines)
    header = [h.strip().lower() for h in next(reader)]
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise DataFormatError(path, f"column '{dup}' appears twice", "give each column once", row=0, column=dup)
    rows: list[dict[str, str]] = []
    for i, values in enumerate(reader, start=1):
        if len(values) != len(header):
            raise DataFormatError(path, f"{len(values)} values but the header has {len(header)} columns",
                                  "give one value per column on every row", row=i)
        rows.append({h: v.strip() for h, v in zip(header, values, strict=True)})
    return header, rows


def find_column(
    path: Path, header: list[str], quantity: str, units: tuple[str, ...], required: bool
) -> Column | None:
    """The column for ``quantity`` in one of ``units`` (``""`` = dimensionless, bare name)."""
    for unit in units:
        name = quantity if unit == "" else f"{quantity}_{unit}"
        if name in header:
            return Column(name, unit, UNIT_FACTORS[unit])
    # the quantity is there with a unit we do not know, or without its unit
    others = [h for h in header if h == quantity or h.startswith(quantity + "_")]
    accepted = ", ".join(quantity if u == "" else f"{quantity}_{u}" for u in units)
    if others:
        raise DataFormatError(path, f"unknown unit in header '{others[0]}'",
                              f"name the column one of: {accepted}", row=0, column=others[0])
    if required:
        raise DataFormatError(path, f"no column for {quantity}", f"add a column named one of: {accepted}", row=0)
    return None


def number(path: Path, row: dict[str, str], col: Column, i: int) -> float:
    raw = row.get(col.name, "")
    try:
        value = float(raw)
    except ValueError:
        raise DataFormatError(path, f"'{raw}' is not a number", f"give a number in {col.name}",
                              row=i, column=col.name) from None
    if value != value or value in (float("inf"), float("-inf")):
        raise DataFormatError(path, f"'{raw}' is not a finite number", f"give a finite number in {col.name}",
                              row=i, column=col.name)
    return value * col.factor
