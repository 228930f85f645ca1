"""The ``quadjax`` command line: one module per subcommand, each owning its flags (``add_arguments``) and
its command (``run``); the flag groups several share live in :mod:`quadjax.cli.arguments` (types, output
paths) and :mod:`quadjax.cli.reading` (logs), the figures in :mod:`quadjax.cli.plots`.

quadjax simulate --preset crazyflie21 --num 1024 --duration 4 --plot out/fleet.png --out out/fleet.npz
"""

from __future__ import annotations

import argparse
from typing import Sequence

from quadjax.cli import design, diagnose, evaluate, identify, optimize, simulate
from quadjax.cli.arguments import check_outputs
from quadjax.cli.cache import add_no_cache, cache_dir, enable_compilation_cache
from quadjax.cli.plots import (
    plot_design,
    plot_diagnosis,
    plot_evaluation,
    plot_fleet,
    plot_identification,
    plot_trajectory,
)

__all__ = [
    "COMMANDS",
    "build_parser",
    "cache_dir",
    "check_outputs",
    "enable_compilation_cache",
    "main",
    "plot_design",
    "plot_diagnosis",
    "plot_evaluation",
    "plot_fleet",
    "plot_identification",
    "plot_trajectory",
]

#: The subcommands in the order ``quadjax --help`` lists them, each a module with ``HELP``, ``DESCRIPTION``,
#: ``add_arguments(parser)`` and ``run(parser, args) -> exit code``.
COMMANDS = {
    "simulate": simulate,
    "identify": identify,
    "evaluate": evaluate,
    "design": design,
    "diagnose": diagnose,
    "optimize": optimize,
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="quadjax", description="A differentiable, batched quadrotor simulator in JAX."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, command in COMMANDS.items():
        p = sub.add_parser(name, help=command.HELP, description=command.DESCRIPTION)
        command.add_arguments(p)
        add_no_cache(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_outputs(parser, args)
    enable_compilation_cache(args)
    return COMMANDS[args.command].run(parser, args)
