"""Plotly figures: time-space diagrams, the speed-limit field, every control kind's field side by side,
the ramp queues with their limit and metering rates, the delay bars of a sweep, the sensitivity curves and
the congestion-vs-controllability decision chart.

Time on x, distance on y (direction of travel upward), speed as colour with red = slow on one fixed
range across the panels being compared.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ccong.analysis.result import AnalysisResult
from ccong.units import units as units_of

#: red = slow, green = free flow
SPEED_COLORSCALE = "RdYlGn"
#: decision-chart thresholds (paper's decision framework): congested above, controllable above
DELAY_THRESHOLD_MIN_PER_VEH = 1.0
CC_THRESHOLD = 0.3
NAMES = ("time-space", "speed-limits", "control-fields", "ramp-queues")
#: what each figure shows, for screen readers and ``GET /api/v1/meta``
TITLES = {
    "time-space": "Speed without and with control (time-space diagrams)",
    "speed-limits": "Applied speed limits (control zone)",
    "control-fields": "Applied controls side by side: speed limits and ramp metering rates",
    "ramp-queues": "On-ramp queues without and with control, the maximum queue, and the metering rates",
}


def build(name: str, result: AnalysisResult, units: str = "metric") -> go.Figure:
    if name == "time-space":
        return time_space(result, units)
    if name == "speed-limits":
        return speed_limits(result, units)
    if name == "control-fields":
        return control_fields(result, units)
    if name == "ramp-queues":
        return ramp_queues(result, units)
    raise ValueError(f"figure {name!r} is unknown; use one of {', '.join(NAMES)}")


def as_text(fig: go.Figure) -> bytes:
    """A figure as the plotly JSON text the API serves."""
    return fig.to_json().encode()  # type: ignore[no-any-return]


def figure_text(name: str, result: AnalysisResult, units: str = "metric") -> bytes:
    """The analysis figure ``name`` as the plotly JSON text the API serves."""
    return as_text(build(name, result, units))


def figure_texts(result: AnalysisResult, units: str = "metric") -> dict[str, bytes]:
    """Every figure of an analysis (``NAMES``), for the worker to store with the result."""
    return {name: figure_text(name, result, units) for name in NAMES}


def _axes(result: AnalysisResult, units: str) -> tuple[np.ndarray, np.ndarray, Any]:
    u = units_of(units)
    g = result.geometry
    pos: Any = g.position_km + np.asarray(g.length_km) / 2
    steps = result.fields["speed_uncontrolled"].shape[0]
    minutes = np.arange(steps) * g.step_s / 60.0
    return minutes, u.distance(pos), u


def _markers(fig: go.Figure, result: AnalysisResult, u: Any, cols: int) -> None:
    g = result.geometry
    start = float(g.position_km[g.control_first])
    marks = [(u.distance(start), "control zone starts", "blue")]
    marks += [(u.distance(x), "lane drop", "black") for x in g.lane_drops_km]
    for col in range(1, cols + 1):
        for y, label, colour in marks:
            text = {"annotation_text": label, "annotation_position": "top left"} if col == 1 else {}
            fig.add_hline(y=y, line_dash="dash", line_color=colour, row=1, col=col, **text)  # type: ignore[arg-type]


def _speed_panels(panels: list[tuple[str, np.ndarray]], result: AnalysisResult, units: str) -> go.Figure:
    """Speed fields side by side, time on x and distance on y, on one colour scale, with the corridor's
    markers: ``panels`` = (title, (T+1, n) km/h) pairs."""
    minutes, dist, u = _axes(result, units)
    vmax = u.speed(float(max(np.nanmax(f) for _, f in panels)))
    fig = make_subplots(rows=1, cols=len(panels), shared_yaxes=True, subplot_titles=[t for t, _ in panels],
                        horizontal_spacing=0.04)
    for i, (_, field) in enumerate(panels, start=1):
        fig.add_trace(
            go.Heatmap(x=minutes[: field.shape[0]], y=dist, z=u.speed(np.asarray(field)).T, zmin=0, zmax=vmax,
                       colorscale=SPEED_COLORSCALE, showscale=i == len(panels),
                       colorbar={"title": {"text": f"speed ({u.speed_label})"}},
                       hovertemplate=f"t %{{x:.1f}} min<br>x %{{y:.2f}} {u.distance_label}"
                                     f"<br>%{{z:.0f}} {u.speed_label}<extra></extra>"),
            row=1, col=i,
        )
        fig.update_xaxes(title_text="time (min)", row=1, col=i)
    fig.update_yaxes(title_text=f"distance ({u.distance_label}, direction of travel up)", row=1, col=1)
    _markers(fig, result, u, len(panels))
    return fig


def time_space(result: AnalysisResult, units: str = "metric") -> go.Figure:
    """Speed fields without and with control (and observed, when given) on one colour scale."""
    candidates: list[tuple[str, Any]] = [("observed", (result.observed or {}).get("speed"))]
    candidates += [("without control", result.fields["speed_uncontrolled"]),
                   (_controlled_title(result), result.fields.get("speed_controlled"))]
    panels: list[tuple[str, np.ndarray]] = [(t, np.asarray(f)) for t, f in candidates if f is not None]
    fig = _speed_panels(panels, result, units)
    s = result.summary
    if "controllable_congestion" in s:
        title = f"Speed, {s.get('scenario', '')}: controllable congestion {100 * s['controllable_congestion']:.1f} %"
    else:  # an observed day against its uncontrolled model (ccong simulate --observed)
        title = (f"Speed, {s.get('scenario', '')}: observed | model, MAPE speed {100 * s.get('mape_speed', 0):.1f} %, "
                 f"TTS error {100 * s.get('tts_error', 0):.1f} %")
    fig.update_layout(title=title, height=480)
    return fig


def _controlled_title(result: AnalysisResult) -> str:
    """The controlled panel's title: speed limits, as before, unless ramp metering was applied too."""
    names = result.summary.get("interventions") or ["vsl"]
    if list(names) == ["vsl"]:
        return "with speed-limit control"
    return "with " + " + ".join(_kind_text(n, "phrase") for n in names)


def _kind_text(name: Any, attr: str) -> str:
    """A control kind's ``phrase`` or ``short`` by its key (the name itself, upper-cased for ``short``,
    for a kind this version does not know)."""
    from ccong.interventions import CONTROLS

    kind = CONTROLS.get(str(name))
    if kind is not None:
        return str(getattr(kind, attr))
    return str(name).upper() if attr == "short" else str(name)


def speed_limits(result: AnalysisResult, units: str = "metric") -> go.Figure:
    """The applied speed-limit field over the control zone (limits at or above 150 km/h = none)."""
    minutes, dist, u = _axes(result, units)
    g = result.geometry
    lim = np.asarray(result.fields["speed_limits"], dtype=float)
    zone = dist[g.control_first : g.control_last + 1]
    fig = go.Figure(go.Heatmap(
        x=minutes[: lim.shape[0]], y=zone, z=u.speed(lim).T, zmin=0, zmax=u.speed(150.0),
        colorscale=SPEED_COLORSCALE, colorbar={"title": {"text": f"limit ({u.speed_label})"}},
        hovertemplate=f"t %{{x:.1f}} min<br>x %{{y:.2f}} {u.distance_label}<br>limit %{{z:.0f}} "
                      f"{u.speed_label}<extra></extra>"))
    fig.update_layout(title="Applied speed limits (control zone)", height=420,
                      xaxis_title="time (min)", yaxis_title=f"distance ({u.distance_label})")
    return fig


def _constraint_axes() -> dict[str, tuple[str, bool]]:
    from ccong.interventions import CONTROLS

    return {kind.option_path(o): (o.axis, o.unit == "km/h") for kind in CONTROLS.values() for o in kind.settings}


#: every control kind's settings (``ControlKind.settings``): axis label (metric) and whether the value is a speed
CONSTRAINT_AXES = _constraint_axes()


def constraint_axis(parameter: str, units: str = "metric") -> tuple[str, float]:
    """(axis label, factor from stored km/h to display) for a constraint option name."""
    u = units_of(units)
    label, is_speed = CONSTRAINT_AXES.get(parameter, (parameter.replace("_", " "), False))
    return label.format(speed=u.speed_label), (u.speed_factor if is_speed else 1.0)


def delay_bars(rows: list[dict[str, Any]], units: str = "metric", x_key: str = "peak_demand_veh_h",
               x_label: str = "peak demand (veh/h)", parameter: str | None = None) -> go.Figure:
    """Delay per vehicle without control, the part control removes highlighted, CC above each bar.

    With ``parameter`` (a constraint option name) the x axis is that constraint in display units."""
    rows = sorted(rows, key=lambda r: r[x_key])
    factor = 1.0
    if parameter is not None:
        x_label, factor = constraint_axis(parameter, units)
    x = [r[x_key] * factor for r in rows]
    delay = np.array([r["delay_per_vehicle_min"] for r in rows])
    removed = np.array([r["tt_reduced_per_vehicle_min"] for r in rows])
    cc = [r["controllable_congestion"] for r in rows]
    fig = go.Figure()
    fig.add_bar(x=x, y=delay - removed, name="delay left with control", marker_color="#9e9e9e")
    fig.add_bar(x=x, y=removed, name="delay removed by speed limits", marker_color="#2e7d32",
                text=[f"{100 * c:.0f}%" + _band_label(r) + _screen_label(r) for c, r in zip(cc, rows, strict=True)],
                textposition="outside")
    fig.update_layout(barmode="stack", title="Delay per vehicle and controllable congestion",
                      xaxis_title=x_label, yaxis_title="delay per vehicle (min)", height=460)
    return fig


def sensitivity(rows: list[dict[str, Any]], constraint_label: str, unconstrained_cc: float | None) -> go.Figure:
    """Controllable congestion against a constraint value; the unconstrained value dashed."""
    rows = sorted(rows, key=lambda r: r["value"])
    fig = go.Figure(go.Scatter(x=[r["value"] for r in rows],
                               y=[100 * r["controllable_congestion"] for r in rows],
                               mode="lines+markers", name="constrained"))
    if unconstrained_cc is not None:
        fig.add_hline(y=100 * unconstrained_cc, line_dash="dash", line_color="red",
                      annotation_text=f"unconstrained {100 * unconstrained_cc:.1f} %")
    fig.update_layout(title=f"Controllable congestion under {constraint_label}", xaxis_title=constraint_label,
                      yaxis_title="controllable congestion (%)", yaxis_rangemode="tozero", height=420)
    return fig


def decision_chart(points: list[dict[str, Any]], units: str = "metric",
                   delay_threshold: float = DELAY_THRESHOLD_MIN_PER_VEH, cc_threshold: float = CC_THRESHOLD
                   ) -> go.Figure:
    """Congestion (delay per vehicle) against controllability, quadrants labelled as in the paper.

    A point with ``controllers`` (an analysis run with deployable controllers: {name: {controllable_congestion,
    realizable_share}}) also shows each controller's own CC at the same delay, its realizable share (the part of
    the MPC's reduction it gets) in the hover and as a label, so the gap between the bound and what a
    standard controller realizes reads off the chart."""
    xs = [p["delay_per_vehicle_min"] for p in points]
    ys = [100 * p["controllable_congestion"] for p in points]
    x_max = max([delay_threshold * 2, *xs]) * 1.15
    y_min = min([0.0, *ys]) - (5.0 if any(y < 0 for y in ys) else 0.0)
    fig = go.Figure()
    for group, members in decision_groups(points):  # one trace per intervention set / measure (issue 13)
        # issue 30: a group's screened points are a trace of their own, open markers with their stated error
        for screen in (False, True):
            shown = [p for p in members if (p.get("fidelity") == "screen") is screen]
            if not shown:
                continue
            name = screen_trace_name(group) if screen else group
            fig.add_trace(go.Scatter(
                x=[p["delay_per_vehicle_min"] for p in shown], y=[100 * p["controllable_congestion"] for p in shown],
                mode="markers+text", text=[p.get("label", "") for p in shown], textposition="top center",
                customdata=[p.get("id") for p in shown],
                marker={"size": 12, "color": members[0]["_colour"], "symbol": "circle-open" if screen else "circle",
                        "line": {"width": 2.5 if screen else 0}},
                error_y=_range_bars(shown),
                hovertext=[_hover_note(p) for p in shown],
                hovertemplate="%{text}<br>delay %{x:.2f} min/veh<br>CC %{y:.1f} % %{hovertext}<extra>" + name + "</extra>",
                name=name, legendgroup=group))
    realized = _realized_traces(fig, points)
    y_min = min([y_min, *(y - 5.0 for y in realized if y < 0)])
    fig.add_vline(x=delay_threshold, line_dash="dot", line_color="gray")
    fig.add_shape(type="line", x0=delay_threshold, x1=x_max, y0=100 * cc_threshold, y1=100 * cc_threshold,
                  line={"dash": "dot", "color": "gray"})
    for x, y, text in [(delay_threshold / 2, 50, "no action needed"),
                       ((delay_threshold + x_max) / 2, 90, "deploy ATM (speed control)"),
                       ((delay_threshold + x_max) / 2, 100 * cc_threshold / 2, "consider capacity")]:
        fig.add_annotation(x=x, y=y, text=text, showarrow=False, font={"size": 14, "color": "#424242"})
    fig.update_layout(title="Congestion vs controllability", xaxis_title="delay per vehicle (min)",
                      yaxis_title="controllable congestion (%)", xaxis_range=[0, x_max],
                      yaxis_range=[y_min, 105], height=480, margin={"r": 80},
                      showlegend=len(fig.data) > 1 or any(p.get("fidelity") == "screen" for p in points))
    return fig


def screen_trace_name(group: str) -> str:
    """The legend entry of a group's screened points: "screen" beside the lone group "analyses"."""
    return "screen" if group == "analyses" else f"{group}, screen"


def _hover_note(point: dict[str, Any]) -> str:
    """The line under a point's CC in its hover: a screen's stated error; a refined study day's (drawn once, as
    its full MPC) screened CC, which the chart no longer draws (issue 30); nothing otherwise."""
    if point.get("fidelity") == "screen":
        return f"<br>screen: a faster estimate, stated error ± {_screen_error(point):g} points"
    screened = point.get("screen_controllable_congestion")
    if screened is None:
        return ""
    error = point.get("refined_screen_error_points")
    return (f"<br>refined: the full MPC; its screen gave {100 * screened:.1f} %"
            + (f" (± {error:g} points)" if error is not None else ""))


def _screen_error(point: dict[str, Any]) -> float:
    """A screened point's stated error, points (0 for a full MPC's)."""
    return float(point.get("screen_error_points") or 0.0) if point.get("fidelity") == "screen" else 0.0


def _range_bars(points: list[dict[str, Any]]) -> dict[str, Any] | None:
    """Error bars from the points' ``controllable_congestion_range`` (a calibration ensemble's kept members,
    issue 29): from the point's CC down to the range's min and up to its max, each widened by a screen's stated
    error (issue 30: ± screen_error_points, the screen's own error on top of the fit's spread); none where no
    point has either."""
    bands = [p.get("controllable_congestion_range") for p in points]
    errors = [_screen_error(p) for p in points]
    if not any(bands) and not any(errors):
        return None
    rows = list(zip(points, bands, errors, strict=True))
    up = [(100 * (b["max"] - p["controllable_congestion"]) if b else 0.0) + e for p, b, e in rows]
    down = [(100 * (p["controllable_congestion"] - b["min"]) if b else 0.0) + e for p, b, e in rows]
    return {"type": "data", "symmetric": False, "array": up, "arrayminus": down, "thickness": 1.5, "width": 6}


def _screen_label(row: dict[str, Any]) -> str:
    """'<br>screen ±0.36' under a bar's CC when its row is a screening estimate (issue 30)."""
    return f"<br>screen ±{_screen_error(row):g}" if row.get("fidelity") == "screen" else ""


def _band_label(row: dict[str, Any]) -> str:
    """' (63-70)' after a bar's CC when the row has its range over a calibration ensemble's fits."""
    if row.get("controllable_congestion_min") is None:
        return ""
    return f" ({100 * row['controllable_congestion_min']:.0f}-{100 * row['controllable_congestion_max']:.0f})"


#: colours of the decision chart's groups (intervention set, measure), the first as before issue 13
GROUP_COLOURS = ("#1565c0", "#2e7d32", "#ef6c00", "#6a1b9a", "#00838f", "#ad1457", "#5d4037")


def decision_group(point: dict[str, Any]) -> str:
    """A point's group on the decision chart: its intervention set and, when not TTS, the measure optimised
    ("VSL", "VSL + RM", "VSL, CO2-optimal"); points without either (older analyses) are speed limits for TTS.
    A study's days are grouped by their corridor instead (``group``: "study days: <corridor>")."""
    if point.get("group"):
        return str(point["group"])
    names = point.get("interventions") or ["vsl"]
    text = " + ".join(_kind_text(n, "short") for n in names)
    measure = point.get("measure") or "tts"
    return text if measure == "tts" else f"{text}, {str(measure).upper()}-optimal"


def decision_groups(points: list[dict[str, Any]]) -> list[tuple[str, list[dict[str, Any]]]]:
    """Points by group, in first-seen order, each carrying its colour under ``_colour``; one group is
    named "analyses" as before (a chart of speed-limit analyses only looks as it did)."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for p in points:
        groups.setdefault(decision_group(p), []).append(p)
    out = []
    for i, (name, members) in enumerate(groups.items()):
        colour = GROUP_COLOURS[i % len(GROUP_COLOURS)]
        alone = len(groups) == 1 and not members[0].get("group")  # a study's days keep their corridor's name
        out.append(("analyses" if alone else name, [{**p, "_colour": colour} for p in members]))
    return out


#: marker of each controller on the decision chart (others get the first)
CONTROLLER_MARKERS = {"mtfc": ("diamond", "#ef6c00"), "thresholds": ("triangle-up", "#6a1b9a")}


def _realized_traces(fig: go.Figure, points: list[dict[str, Any]]) -> list[float]:
    """One trace per controller name: its CC at each analysis's delay, labelled with its realizable share;
    returns the y values drawn (for the axis range)."""
    names = sorted({name for p in points for name in (p.get("controllers") or {})})
    drawn: list[float] = []
    for name in names:
        rows = [(p, p["controllers"][name]) for p in points if name in (p.get("controllers") or {})]
        rows = [(p, c) for p, c in rows if c.get("controllable_congestion") is not None]
        if not rows:
            continue
        symbol, colour = CONTROLLER_MARKERS.get(name, ("diamond", "#ef6c00"))
        ys = [100 * c["controllable_congestion"] for _, c in rows]
        shares = [c.get("realizable_share") for _, c in rows]
        fig.add_trace(go.Scatter(
            x=[p["delay_per_vehicle_min"] for p, _ in rows], y=ys, mode="markers+text", name=f"{name} (realized)",
            text=[f"{100 * s:.0f}% of MPC" if s is not None else "" for s in shares], textposition="bottom center",
            customdata=[p.get("id") for p, _ in rows], marker={"size": 10, "symbol": symbol, "color": colour},
            hovertemplate=f"{name}<br>delay %{{x:.2f}} min/veh<br>CC %{{y:.1f}} %<br>%{{text}}<extra></extra>"))
        drawn += ys
    return drawn


def plan_time_space(panels: list[tuple[str, np.ndarray]], geometry: Any, title: str, units: str = "metric") -> go.Figure:
    """Speed fields side by side on one colour scale (without control | an agency's plan | the MPC's):
    ``panels`` = (title, (T+1, n) km/h) pairs, ``geometry`` a :class:`ccong.analysis.result.Geometry`."""
    shell = AnalysisResult(summary={}, windows=[], fields={"speed_uncontrolled": panels[0][1]}, geometry=geometry)
    fig = _speed_panels(panels, shell, units)
    fig.update_layout(title=title, height=480)
    return fig


# ---- the control kinds' fields and the ramps (issue 13) ----


def has_figure(name: str, result: AnalysisResult) -> bool:
    """Whether ``name`` has something to draw for this result (the CLI writes only those)."""
    from ccong.interventions import CONTROLS

    if name == "control-fields":
        return any(kind.field in result.fields for kind in _kinds_of(result))
    if name == "ramp-queues":  # queued ramps have queues with or without metering
        return "ramp_queue_uncontrolled" in result.fields
    owners = [kind for kind in CONTROLS.values() if kind.figure == name]  # a kind's own figure: its field
    if owners:
        return any(kind.field in result.fields for kind in owners)
    return name in NAMES


def _kinds_of(result: AnalysisResult) -> list[Any]:
    """The control kinds of the analysis (its ``interventions``; speed limits for an older result)."""
    from ccong.interventions import CONTROLS, interventions_of

    names = result.summary.get("interventions") or ["vsl"]
    try:
        return interventions_of(list(names))
    except ValueError:
        return [c for c in CONTROLS.values() if c.field in result.fields]


def ramps_of(result: AnalysisResult) -> list[dict[str, Any]]:
    """One row per queued on-ramp (the columns of ``ramp_queue_*``): segment, capacity, metered, max_queue_veh
    and a label; from the summary's ``ramps``, or numbered when the result predates it."""
    queue = result.fields.get("ramp_queue_uncontrolled")
    count = 0 if queue is None else np.asarray(queue).reshape(len(queue), -1).shape[1]
    stored = result.summary.get("ramps") or []
    g = result.geometry
    rows: list[dict[str, Any]] = []
    for j in range(count):
        row = dict(stored[j]) if j < len(stored) else {"segment": None, "capacity_veh_h": None,
                                                         "metered": True, "max_queue_veh": None}
        seg = row.get("segment")
        row["label"] = f"ramp {j + 1}" + (f" (segment {seg})" if seg is not None and seg < len(g.length_km) else "")
        rows.append(row)
    return rows


def _kind_display(kind: Any, values: np.ndarray, u: Any) -> tuple[np.ndarray, str]:
    """A control's values in display units and the unit's label: km/h is the only unit that converts."""
    if kind.unit == "km/h":
        return u.speed(values), u.speed_label
    return values, kind.unit


def control_fields(result: AnalysisResult, units: str = "metric") -> go.Figure:
    """The applied plan of each control kind, side by side, each with its kind's label, unit and colour
    scale: speed limits over the control zone (distance up), metering rates per metered ramp."""
    minutes, dist, u = _axes(result, units)
    g = result.geometry
    kinds = [k for k in _kinds_of(result) if k.field in result.fields]
    if not kinds:
        fig = go.Figure()
        fig.add_annotation(text="this analysis applied no control field", showarrow=False, x=0.5, y=0.5,
                           xref="paper", yref="paper")
        fig.update_layout(title="Applied controls", height=300)
        return fig
    titles = []
    for kind in kinds:
        unit = u.speed_label if kind.unit == "km/h" else kind.unit
        titles.append(f"{kind.label} ({unit})")
    # room between panels for the left panel's colour bar and the right panel's axis labels
    fig = make_subplots(rows=1, cols=len(kinds), subplot_titles=titles, horizontal_spacing=0.2)
    metered = [r for r in ramps_of(result) if r.get("metered", True)]
    for i, kind in enumerate(kinds, start=1):
        values = np.asarray(result.fields[kind.field], dtype=float)
        values = values.reshape(len(values), -1)
        z, unit = _kind_display(kind, values, u)
        t = minutes[: values.shape[0]]
        if kind.axis == "zone":
            y: Any = dist[g.control_first : g.control_last + 1][: values.shape[1]]
            y_title = f"distance ({u.distance_label})"
            zmax: Any = u.speed(150.0) if kind.unit == "km/h" else None
            hover_y = f"x %{{y:.2f}} {u.distance_label}"
        else:
            y = [f"ramp {j + 1}" for j in range(values.shape[1])]
            segs = [str(m.get("segment")) for m in metered[: values.shape[1]] if m.get("segment") is not None]
            y_title = "metered on-ramp" + (f" (segment {', '.join(segs)})" if segs else "")
            caps = [float(m["capacity_veh_h"]) for m in metered if m.get("capacity_veh_h") is not None]
            zmax = max(caps) if caps else None
            hover_y = "%{y}"
        bar_x = fig.layout[f"xaxis{'' if i == 1 else i}"].domain[1] + 0.015
        fig.add_trace(go.Heatmap(
            x=t, y=y, z=z.T, zmin=0, zmax=zmax, colorscale=kind.colorscale, name=kind.label,
            colorbar={"title": {"text": unit}, "x": bar_x, "len": 0.9, "thickness": 16},
            hovertemplate=f"t %{{x:.1f}} min<br>{hover_y}<br>%{{z:.0f}} {unit}<extra>{kind.label}</extra>"),
            row=1, col=i)
        fig.update_xaxes(title_text="time (min)", row=1, col=i)
        fig.update_yaxes(title_text=y_title, row=1, col=i)
    fig.update_layout(title="Applied controls: " + " | ".join(k.label.lower() for k in kinds), height=420)
    return fig


#: colours of the uncontrolled and controlled runs in line charts
RUN_COLOURS = {"uncontrolled": "#757575", "controlled": "#1565c0", "full_horizon": "#6a1b9a"}


def ramp_queues(result: AnalysisResult, units: str = "metric") -> go.Figure:
    """Queue (veh) at each queued on-ramp without and with control, its maximum-queue limit as a red dashed
    line; below, the metering rate of each metered ramp (veh/h) with its capacity (= no metering) dotted."""
    minutes, _, _ = _axes(result, units)
    ramps = ramps_of(result)
    if not ramps:
        empty = go.Figure()
        empty.add_annotation(text="this scenario has no queued on-ramp (give an on-ramp a capacity_veh_h)",
                             showarrow=False, x=0.5, y=0.5, xref="paper", yref="paper")
        empty.update_layout(title="Ramp queues", height=300)
        return empty
    rates = result.fields.get("ramp_rates")
    rows = 2 if rates is not None else 1
    fig = make_subplots(rows=rows, cols=1, shared_xaxes=True, vertical_spacing=0.12,
                        subplot_titles=["Ramp queues (veh)", "Metering rates (veh/h)"][:rows])
    palette = ["#1565c0", "#2e7d32", "#ef6c00", "#6a1b9a", "#00838f", "#ad1457"]
    for tag, dash, label in (("uncontrolled", "dot", "without control"), ("controlled", "solid", "with control")):
        q = result.fields.get(f"ramp_queue_{tag}")
        if q is None:
            continue
        q = np.asarray(q, dtype=float).reshape(len(q), -1)
        for j, ramp in enumerate(ramps):
            fig.add_trace(go.Scatter(
                x=minutes[: q.shape[0]], y=q[:, j], mode="lines", name=f"{ramp['label']}, {label}",
                line={"dash": dash, "color": palette[j % len(palette)], "width": 2 if tag == "controlled" else 1.5},
                legendgroup=ramp["label"],
                hovertemplate=f"{ramp['label']}, {label}<br>t %{{x:.1f}} min<br>%{{y:.1f}} veh<extra></extra>"),
                row=1, col=1)
    for ramp in ramps:
        limit = ramp.get("max_queue_veh")
        if limit is not None:
            fig.add_trace(go.Scatter(
                x=[float(minutes[0]), float(minutes[-1])], y=[limit, limit], mode="lines",
                name=f"{ramp['label']}: maximum queue {limit:g} veh", line={"dash": "dash", "color": "#c62828"},
                legendgroup=ramp["label"], meta="max-queue",
                hovertemplate=f"maximum queue {limit:g} veh<extra></extra>"), row=1, col=1)
    if rates is not None:
        r = np.asarray(rates, dtype=float).reshape(len(rates), -1)
        metered = [x for x in ramps if x.get("metered", True)]
        for j in range(r.shape[1]):
            ramp = metered[j] if j < len(metered) else {"label": f"ramp {j + 1}", "capacity_veh_h": None}
            colour = palette[ramps.index(ramp) % len(palette)] if ramp in ramps else palette[0]
            fig.add_trace(go.Scatter(
                x=minutes[: r.shape[0]], y=r[:, j], mode="lines", line={"shape": "hv", "color": colour},
                name=f"{ramp['label']}: metering rate", legendgroup=ramp["label"],
                hovertemplate=f"{ramp['label']}<br>t %{{x:.1f}} min<br>rate %{{y:.0f}} veh/h<extra></extra>"),
                row=2, col=1)
            cap = ramp.get("capacity_veh_h")
            if cap is not None:
                fig.add_trace(go.Scatter(
                    x=[float(minutes[0]), float(minutes[r.shape[0] - 1])], y=[cap, cap], mode="lines",
                    name=f"{ramp['label']}: capacity {cap:g} veh/h (no metering)", legendgroup=ramp["label"],
                    line={"dash": "dot", "color": "#9e9e9e"}, meta="capacity",
                    hovertemplate=f"capacity {cap:g} veh/h<extra></extra>"), row=2, col=1)
        fig.update_yaxes(title_text="rate (veh/h)", rangemode="tozero", row=2, col=1)
    fig.update_yaxes(title_text="queue (veh)", rangemode="tozero", row=1, col=1)
    fig.update_xaxes(title_text="time (min)", row=rows, col=1)
    fig.update_layout(title="On-ramp queues and metering rates", height=560 if rows == 2 else 380,
                      legend={"orientation": "h", "y": -0.15})
    return fig
