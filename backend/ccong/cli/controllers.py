"""``--controllers`` and the posting rules of the deployable controllers (``ccong run``)."""

from __future__ import annotations

import argparse

from pydantic import ValidationError

from ccong.analysis.options import AnalysisOptions
from ccong.cli.common import UsageError

#: the flag of each posting rule, for error messages
FLAGS = {"display_step": "--post-step", "min_speed_limit_kmh": "--post-min-limit", "hold_steps": "--post-hold"}


def add_controller_args(p: argparse.ArgumentParser) -> None:
    """--controllers NAMES and what they post (read by :func:`with_controllers`)."""
    g = p.add_argument_group("deployable controllers (the result gains `controllers`)")
    g.add_argument("--controllers", default="",
                   help="run these beside the MPC and report each one's realizable share: mtfc, thresholds "
                        "(comma list, e.g. mtfc,thresholds; specialist is an alias of thresholds)")
    g.add_argument("--post-step", type=float, default=None,
                   help="display step of the signs, in the --units unit (default 10 km/h, or 5 mph)")
    g.add_argument("--post-min-limit", type=float, default=20.0, help="lowest limit a sign shows, km/h (default 20)")
    g.add_argument("--post-hold", type=int, default=6, help="posted limits change only every H steps (default 6)")


def with_controllers(options: AnalysisOptions, args: argparse.Namespace) -> AnalysisOptions:
    """``options`` with the controllers and posting rules of :func:`add_controller_args`' arguments."""
    from ccong.controllers import PostingRules, controller_names

    names = controller_names(args.controllers or "")
    try:
        posting = PostingRules(units=getattr(args, "units", "metric"), display_step=args.post_step,
                               min_speed_limit_kmh=args.post_min_limit, hold_steps=args.post_hold)
    except ValidationError as exc:
        err = exc.errors()[0]
        flag = FLAGS.get(str(err["loc"][0]) if err["loc"] else "", "--post-*")
        raise UsageError(f"{flag}: {err['msg']}") from None
    return options.model_copy(update={"controllers": names, "posting": posting})
