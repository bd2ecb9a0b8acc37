"""The ``ccong`` command line: run, simulate, sweep, sensitivity, study, and the service and corridor commands.

One module per command family; each has ``register(subparsers)``, which adds its parsers and sets
``func`` (``args -> exit code``) on each. Options shared by several commands live in
:mod:`ccong.cli.common`. Command modules import the engine, the service or the solver inside their
``cmd_*`` functions, so building the parser stays fast.
"""

from __future__ import annotations

import argparse

from ccong.cli import corridor, run, sensitivity, service, simulate, study, sweep
from ccong.cli.common import UsageError, run_command

#: the command modules, in the order ``ccong --help`` lists them
COMMANDS = (run, simulate, sweep, sensitivity, study, service, corridor)

__all__ = ["COMMANDS", "UsageError", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ccong", description=__doc__.split("\n", 1)[0] if __doc__ else None)
    sub = parser.add_subparsers(dest="command", required=True)
    for module in COMMANDS:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_command(args.func, args)
