"""Entry point of the ``swarmloc`` console script.

Each package registers its own subcommands; this module only sits above them.
"""

from __future__ import annotations

import argparse
import sys

from groundstation import cli as groundstation_cli
from onboard import estimate_cli, import_cli, key_cli, measurements_cli, mission_cli
from onboard.node import cli as node_cli
from sim import cli as sim_cli
from sim import demo
from sim.experiments import cli as experiments_cli


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarmloc", description="Find a radio emitter with a drone cluster.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    estimate_cli.register(sub)
    measurements_cli.register(sub)
    import_cli.register(sub)
    mission_cli.register(sub)
    node_cli.register(sub)
    sim_cli.register(sub)
    experiments_cli.register(sub)
    demo.register(sub)
    groundstation_cli.register(sub)
    key_cli.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.handler(args))


if __name__ == "__main__":
    sys.exit(main())
