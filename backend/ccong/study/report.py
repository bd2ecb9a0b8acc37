"""A study written out: the day table as CSV and JSON, every day's parameters, result and fields, and one
HTML report that opens offline (plotly.js inside it) for a planner to send on.

The output folder is written beside itself and moved into place at the end, so a study that fails leaves
nothing half-written there (and an earlier study in the folder stays until the new one is complete).
"""

from __future__ import annotations

import csv
import html
import io
import json
import os
import shutil
from pathlib import Path
from typing import Any

import plotly.graph_objects as go

from ccong import figures
from ccong.analysis.screen import screen_text
from ccong.study.run import FIT_TTS_ERROR_BAR, NO_CONGESTION_DELAY_MIN_PER_VEH, DayOutcome, StudyOptions
from ccong.study.summary import COLUMNS, FLAGS

TABLE_STEM = "study"
REPORT_NAME = "report.html"


def _cell(value: Any) -> Any:
    if isinstance(value, list):
        return " ".join(str(v) for v in value)
    return "" if value is None else value


def write_table_csv(rows: list[dict[str, Any]], path: Path) -> None:
    with open(path, "w", newline="") as f:
        f.write(table_csv_text(rows))


def table_csv_text(rows: list[dict[str, Any]]) -> str:
    """The day table as CSV text (units in the header)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\r\n")
    w.writerow([f"{k} ({u})" if u else k for k, u in COLUMNS.items()])
    for r in rows:
        w.writerow([_cell(r.get(k)) for k in COLUMNS])
    return buf.getvalue()


def tick_label(row: dict[str, Any]) -> str:
    """A bar's label: month/day (weekday), and 'synthetic' under it for a generated day."""
    text = f"{row['date'][5:7]}/{row['date'][8:10]} ({row['weekday']})"
    return text + "<br>synthetic" if row["synthetic"] else text


def bar_chart(rows: list[dict[str, Any]], units: str = "metric") -> go.Figure:
    """The paper's bar chart: delay per vehicle per day, the part control removes in green, CC above each bar."""
    ok = sorted((r for r in rows if "failed" not in r["flags"]), key=lambda r: r["date"])
    # the sweep's bar chart, one bar per day at its position in date order, labelled with the date
    fig = figures.delay_bars([{**r, "position": i} for i, r in enumerate(ok)], units, x_key="position", x_label="day")
    fig.update_xaxes(tickvals=list(range(len(ok))), ticktext=[tick_label(r) for r in ok])
    fig.update_layout(title="Delay per vehicle by day; green: removed by optimal speed limits, CC above each bar")
    return fig


def pair_figures(outcomes: list[DayOutcome], pair: dict[str, Any] | None, units: str) -> list[go.Figure]:
    """The pair's time-space diagrams (observed, without control, with control), one row per day."""
    if pair is None:
        return []
    by_date = {o.day.label: o for o in outcomes}
    out = []
    for date in pair["dates"]:
        o = by_date[date]
        fig = figures.time_space(o.result(), units)
        tag = " (synthetic day)" if o.day.synthetic else ""
        cc = o.record["summary"]["controllable_congestion"] if o.record else 0.0
        fig.update_layout(title=f"{date} ({o.day.weekday}){tag}: controllable congestion {100 * cc:.0f} %")
        out.append(fig)
    return out


def _pct(x: float | None, digits: int = 1) -> str:
    return "n/a" if x is None else f"{100 * x:.{digits}f} %"


def _num(x: float | None, digits: int = 1) -> str:
    return "n/a" if x is None else f"{x:,.{digits}f}"


def band_text(row: dict[str, Any]) -> str:
    """The day's CC band over its kept fits (a study with --ensemble K), as the table and the CLI show it; ''
    without."""
    if row.get("controllable_congestion_min") is None:
        return ""
    return (f" ({100 * row['controllable_congestion_min']:.0f}-{100 * row['controllable_congestion_max']:.0f} % "
            f"over {row['ensemble_kept']} fits)")


def _table_html(rows: list[dict[str, Any]]) -> str:
    head = ("<tr><th>date</th><th>flags</th><th>TTS error</th><th>MAPE speed</th><th>MAPE density</th>"
            "<th>uncontrolled TTS (veh-h)</th><th>controlled TTS (veh-h)</th><th>delay per vehicle (min)</th>"
            "<th>controllable congestion</th><th>TT reduced per vehicle (min)</th><th>note</th></tr>")
    body = []
    for r in rows:
        flags = ", ".join(r["flags"])
        note = r["error"] or r["reason"] or ""
        style = ' class="synthetic"' if r["synthetic"] else ""
        body.append(
            f"<tr{style}><td>{html.escape(r['date'])} ({r['weekday']})</td><td>{html.escape(flags)}</td>"
            f"<td>{_pct(r['tts_error'])}</td><td>{_pct(r['mape_speed'])}</td><td>{_pct(r['mape_density'])}</td>"
            f"<td>{_num(r['uncontrolled_tts_veh_h'], 0)}</td><td>{_num(r['controlled_tts_veh_h'], 0)}</td>"
            f"<td>{_num(r['delay_per_vehicle_min'], 2)}</td><td><b>{_pct(r['controllable_congestion'], 0)}</b>"
            f"{band_text(r)}{html.escape(screen_text(r))}</td>"
            f"<td>{_num(r['tt_reduced_per_vehicle_min'], 1)}</td><td>{html.escape(note)}</td></tr>")
    return f"<table>{head}{''.join(body)}</table>"


def report_html(study: dict[str, Any], bars: go.Figure, pair: list[go.Figure]) -> str:
    """The report: one HTML document with plotly.js inside (opens offline)."""
    rows = study["days"]
    synthetic = study["synthetic_days"]
    warn = (f'<p class="warn"><b>{synthetic} of {len(rows)} days are synthetic</b>: generated by simulating a '
            "calibrated model (a test or benchmark fixture), not observations. Their rows are marked "
            "<i>synthetic</i>; figures that include them are not results on real data.</p>") if synthetic else ""
    y = study["yearly"]
    yearly = ""
    if y:
        def spread(d: dict[str, float], digits: int = 0) -> str:
            return (f"{_num(d['mean'], digits)} (days range {_num(d['min'], digits)} to {_num(d['max'], digits)}, "
                    f"sd {_num(d['std'], digits)})")
        yearly = (
            "<h2>Yearly figure (an extrapolation)</h2>"
            f"<p>{html.escape(y['label'])}.</p><ul>"
            f"<li>controllable delay: {spread(y['controllable_delay_veh_h'])} veh-h a year</li>"
            f"<li>its value: USD {spread(y['controllable_delay_usd'])} a year, at USD "
            f"{y['value_of_time_usd_per_veh_h']:.2f} per veh-h ({html.escape(y['value_of_time_source'])})</li>"
            f"<li>controllable CO2: {spread(y['controllable_co2_t'], 1)} t a year (the CO2 the delay-optimal plan "
            "saves, VT-macro; negative where it adds CO2)</li></ul>")
    p = study["pair"]
    pair_text = ""
    if p:
        near = "" if p["within_tolerance"] else (f" (no two days are within {100 * p['tolerance']:.0f} % of each "
                                                 "other's delay; these are the closest)")
        pair_text = (
            "<h2>The pair conventional measures cannot tell apart</h2>"
            f"<p>{p['dates'][0]} and {p['dates'][1]}: {p['delay_per_vehicle_min'][0]:.2f} and "
            f"{p['delay_per_vehicle_min'][1]:.2f} min of delay per vehicle, uncontrolled TTS "
            f"{p['uncontrolled_tts_veh_h'][0]:.0f} and {p['uncontrolled_tts_veh_h'][1]:.0f} veh-h, controllable "
            f"congestion {100 * p['controllable_congestion'][0]:.0f} % and "
            f"{100 * p['controllable_congestion'][1]:.0f} %{near}.</p>")
        pair_text += "".join(f.to_html(full_html=False, include_plotlyjs=False) for f in pair)
    flags = "".join(f"<li><i>{k}</i>: {html.escape(v)}</li>" for k, v in FLAGS.items())
    return (
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>ccong study</title><style>"
        "body{font-family:sans-serif;margin:2em;max-width:1300px}table{border-collapse:collapse}"
        "td,th{border:1px solid #bbb;padding:3px 6px;text-align:right}tr.synthetic{background:#fff3e0}"
        ".warn{background:#fff3e0;padding:.6em;border-left:4px solid #ef6c00}</style></head><body>"
        f"<h1>Controllable congestion study: {len(rows)} days</h1>{warn}"
        f"<p>TTS-weighted mean controllable congestion over the {study['congested_days']} congested days: "
        f"<b>{_pct(study['weighted_mean_cc'])}</b>; correlation of delay per vehicle with CC over those days: "
        f"<b>{'n/a' if study['correlation_delay_cc'] is None else format(study['correlation_delay_cc'], '.2f')}</b>"
        f".</p><p>Fit quality bar: TTS error at most {100 * FIT_TTS_ERROR_BAR:g} % (the quantity CC is defined on); "
        f"a day above it is kept and flagged <i>poor-fit</i>. No-congestion threshold: delay per vehicle below "
        f"{NO_CONGESTION_DELAY_MIN_PER_VEH:g} min gives CC 0 without an MPC.</p>"
        f"<h2>Days</h2>{_table_html(rows)}<p>Flags:</p><ul>{flags}</ul>"
        + bars.to_html(full_html=False, include_plotlyjs=True)
        + pair_text + yearly + "</body></html>")


def copy_day(o: DayOutcome, dest: Path) -> None:
    """A day's parameters, result and observed fields (what `ccong run --observed` reads) under ``dest``."""
    if o.folder is None or o.record is None:
        dest.mkdir(parents=True)
        (dest / "error.txt").write_text((o.error or "failed") + "\n")
        return
    shutil.copytree(o.folder, dest)
    (dest / "result.json").write_text(json.dumps(o.record["summary"], indent=2, default=float))


def write_study(out: Path, outcomes: list[DayOutcome], study: dict[str, Any], options: StudyOptions,
                units: str = "metric") -> Path:
    """Everything into ``out``: written beside it, then moved into place."""
    out = out.resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        rows = study["days"]
        doc = {**study, "options": options.as_dict(), "fit_tts_error_bar": FIT_TTS_ERROR_BAR,
               "no_congestion_delay_min": NO_CONGESTION_DELAY_MIN_PER_VEH}
        (tmp / f"{TABLE_STEM}.json").write_text(json.dumps(doc, indent=1, default=float))
        write_table_csv(rows, tmp / f"{TABLE_STEM}.csv")
        for o in outcomes:
            copy_day(o, tmp / "days" / o.day.label)
        (tmp / REPORT_NAME).write_text(report_html(study, bar_chart(rows, units),
                                                   pair_figures(outcomes, study["pair"], units)))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = out.parent / f".{out.name}.old-{os.getpid()}"
    if out.exists():
        out.rename(old)
    tmp.rename(out)
    shutil.rmtree(old, ignore_errors=True)
    return out
