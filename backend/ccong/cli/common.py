"""What the ``ccong`` commands share: the options that several of them take, loading a scenario, the
progress bar, writing results, and turning bad input into one line on stderr.

A command module adds its parser with ``register(subparsers)`` and sets ``func`` (``args -> exit
code``); options that more than one command takes belong here, as an ``add_*`` helper.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from ccong.analysis.options import MAX_CPU_S, MAX_ITER, AnalysisOptions
from ccong.analysis.result import AnalysisResult, Progress
from ccong.builtin import BUILTINS, builtin_scenario
from ccong.interventions import CONTROLS
from ccong.measures import MEASURES
from ccong.scenario import Scenario
from ccong.units import UNIT_SYSTEMS

#: the type of ``register``'s argument (argparse's ``_SubParsersAction`` is private)
Subparsers = Any
Command = Callable[[argparse.Namespace], int]


class UsageError(Exception):
    """Bad input from the command line: printed as one line, exit status 2."""


def parse_range(text: str, name: str) -> list[float]:
    """'A:B:STEP' (inclusive) or 'A,B,C' or a single number."""
    try:
        if ":" in text:
            a, b, step = (float(x) for x in text.split(":"))
            if step <= 0 or b < a:
                raise ValueError
            return [float(x) for x in np.round(np.arange(a, b + step / 2, step), 9)]
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise UsageError(f"{name} = {text!r}: give A:B:STEP with STEP > 0 and B >= A, or a comma list") from None


def load_scenario(spec: str, peak: float | None, steps: int | None, series: str | None = None) -> Scenario:
    """A built-in (``peak``, ``steps`` apply) or a corridor file in one of ``ccong.io.formats``'s formats
    (``series``: the time-series CSV of a segment table)."""
    if spec in BUILTINS:
        return builtin_scenario(spec, peak, steps or None)
    from ccong.io.formats import load_scenario_file

    path = Path(spec)
    if not path.exists():
        raise UsageError(f"scenario {spec!r}: no such built-in ({', '.join(BUILTINS)}) and no such file")
    if series is not None and not Path(series).exists():
        raise UsageError(f"--series {series!r}: no such file")
    return load_scenario_file(path, series)


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario of :func:`add_scenario_args`' arguments."""
    scenario = load_scenario(args.scenario, args.peak_demand, args.steps, getattr(args, "series", None))
    capacity = getattr(args, "ramp_capacity", None)
    return scenario if capacity is None else scenario.with_ramp_capacity(capacity)


class ProgressBar:
    """windows done / total and an ETA on stderr (only when stderr is a terminal or forced)."""

    def __init__(self, label: str, enabled: bool) -> None:
        self.label, self.enabled = label, enabled

    def __call__(self, p: Progress) -> None:
        if not self.enabled:
            return
        width = 30
        filled = int(width * p.windows_done / max(p.windows_total, 1))
        eta = f"ETA {p.eta_s:5.0f} s" if p.eta_s is not None else "ETA    ? s"
        sys.stderr.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] "
                         f"{p.windows_done}/{p.windows_total} windows  {eta}")
        if p.windows_done == p.windows_total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def analyses_progress(label: str) -> Callable[[int, int, float], None]:
    """'label: i/N analyses, T s' on stderr, for ``ccong.analysis.sweeps.run_jobs``."""

    def report(done: int, total: int, elapsed_s: float) -> None:
        sys.stderr.write(f"\r{label}: {done}/{total} analyses, {elapsed_s:.0f} s")
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return report


def options_from_args(args: argparse.Namespace) -> AnalysisOptions:
    """The analysis options of :func:`add_run_options`' arguments."""
    kinds: dict[str, Any] = {c.options_key: c.options_model(**{
        s.field: getattr(args, s.flag.replace("-", "_")) for s in c.settings
        if getattr(args, s.flag.replace("-", "_"), None) is not None}) for c in CONTROLS.values()}
    return AnalysisOptions(
        backend=args.backend, formulation=args.formulation, np=args.np, nc=args.nc, starts=args.starts,
        max_iter=args.max_iter, max_cpu_s=args.max_cpu_s,
        interventions=[x for x in args.interventions.split(",") if x.strip()], measure=args.measure,
        bound=args.bound, candidate_plans=args.candidate_plans, **kinds,
        fidelity="screen" if getattr(args, "screen", False) else "full",
    )


def write_outputs(result: AnalysisResult, out: Path, units: str) -> None:
    """result.json, windows.json, one CSV per field and the figures (HTML) in ``out``."""
    from ccong import figures

    out.mkdir(parents=True, exist_ok=True)
    (out / "result.json").write_text(json.dumps(result.summary, indent=2, default=float))
    (out / "windows.json").write_text(json.dumps(result.windows, indent=1, default=float))
    for name, arr in result.fields.items():
        a = np.asarray(arr)
        np.savetxt(out / f"{name}.csv", a.reshape(len(a), -1), delimiter=",", fmt="%.6g",
                   header=f"{name}: rows = steps, columns = segments", comments="# ")
    for name in figures.NAMES:
        if not figures.has_figure(name, result):
            continue
        figures.build(name, result, units).write_html(out / f"{name}.html", include_plotlyjs="directory")


def write_table(rows: list[dict[str, Any]], out: Path, stem: str) -> None:
    """A sweep's rows as ``stem``.json and ``stem``.csv in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{stem}.json").write_text(json.dumps(rows, indent=1, default=float))
    with open(out / f"{stem}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)


# ---- options more than one command takes ----


def add_run_options(p: argparse.ArgumentParser) -> None:
    """The MPC and operational-constraint options (read by :func:`options_from_args`)."""
    g = p.add_argument_group("MPC")
    g.add_argument("--backend", choices=["casadi", "pyomo"], default="casadi")
    g.add_argument("--formulation", choices=["auto", "cap-inequality", "smooth", "binding-set"], default="auto",
                   help="speed cap as inequality rows (fast), the paper's sm equality, posted limits with a "
                        "binding pattern, or auto (default): binding-set when a hold, spatial or temporal "
                        "constraint is set, else cap-inequality")
    g.add_argument("--np", type=int, default=None, help="prediction horizon, steps (default 40, or 2H)")
    g.add_argument("--nc", type=int, default=None, help="control horizon, steps (default 5, or H)")
    g.add_argument("--starts", type=int, default=1, help="solve each window from N cascade starts, keep the best")
    g.add_argument("--max-iter", type=int, default=MAX_ITER, help="IPOPT iterations per window")
    g.add_argument("--max-cpu-s", type=float, default=MAX_CPU_S, help="IPOPT CPU seconds per window")
    for kind in CONTROLS.values():  # each kind's operational rules (unset = its options' default)
        c = p.add_argument_group(f"operational constraints of {kind.phrase} ({kind.key})")
        for s in kind.settings:
            c.add_argument(f"--{s.flag}", type=s.type, default=None, help=s.help)
    i = p.add_argument_group("interventions and measures")
    kinds = ", ".join(f"{c.key} ({c.phrase})" for c in CONTROLS.values())
    i.add_argument("--interventions", default="vsl", help=f"what may be controlled: {kinds}, or several: {','.join(CONTROLS)}")
    i.add_argument("--measure", default="tts", help=f"the measure to minimise: {', '.join(MEASURES)}")
    i.add_argument("--ramp-capacity", type=float, default=None,
                   help="veh/h: give on-ramps without a capacity this one, so they queue and can be metered")
    i.add_argument("--bound", choices=["none", "full-horizon"], default="none",
                   help="also solve the whole period as one NLP and report the gap (summary.bound)")
    i.add_argument("--screen", action="store_true",
                   help="a screening estimate (options.fidelity = screen): the MPC with Np x 1.5, Nc = Np / 2 (60 / 30, "
                        "a sixth of the windows), each a condensed problem over 100 s control blocks, its plan re-simulated on the exact model; the summary carries its stated error "
                        "(screen_error_points)")
    i.add_argument("--candidate-plans", choices=["auto", "none"], default="auto",
                   help="auto (default): also run each single intervention's MPC (with several) and the "
                        "delay-optimal MPCs of those (for a measure other than tts), and keep the best plan by the "
                        "measure (summary.candidates lists each); none: this MPC only")


def add_scenario_args(p: argparse.ArgumentParser, required: bool = True) -> None:
    """SCENARIO (a built-in or a corridor file), --series, --peak-demand, --steps (read by
    :func:`scenario_from_args`)."""
    p.add_argument("scenario", nargs=None if required else "?",
                   help=f"a corridor file (scenario JSON, or a segment-table CSV) or a built-in: {', '.join(BUILTINS)}")
    p.add_argument("--series", default=None,
                   help="the time-series CSV of a segment-table CSV (default: NAME-series.csv beside "
                        "NAME-segments.csv)")
    p.add_argument("--peak-demand", type=float, default=None, help="peak demand of the built-in, veh/h")
    p.add_argument("--steps", type=int, default=None, help="truncate the built-in to this many steps")


def add_output_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="directory for the JSON, fields (CSV) and figures (HTML)")
    add_units_arg(p, "display units of figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_units_arg(p: argparse.ArgumentParser, help: str | None = None) -> None:
    p.add_argument("--units", choices=UNIT_SYSTEMS, default="metric", help=help)


def add_workers_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=2)


# ---- running a command ----


def run_command(func: Command, args: argparse.Namespace) -> int:
    """``func(args)``, with bad input printed as one line (exit status 2) instead of a traceback."""
    try:
        return int(func(args) or 0)
    except UsageError as exc:
        print(f"ccong: error: {exc}", file=sys.stderr)
        return 2
    except ValidationError as exc:
        for err in exc.errors():
            loc = ".".join(str(x) for x in err["loc"]) or "input"
            print(f"ccong: error: {loc}: {err['msg']}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as exc:
        print(f"ccong: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nccong: interrupted", file=sys.stderr)
        return 130
