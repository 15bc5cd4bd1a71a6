"""``swarmloc sim ...``: the simulation subcommands."""

from __future__ import annotations

import argparse
import sys

from onboard.measurements import dump

from .scenario import TRAJECTORIES, ScenarioConfig, generate


def register(sub: argparse._SubParsersAction) -> None:
    sim = sub.add_parser("sim", help="simulation tools")
    sim_sub = sim.add_subparsers(dest="sim_command", required=True, metavar="SIMCOMMAND")

    d = ScenarioConfig()
    p = sim_sub.add_parser("scenario", help="write a seeded measurement set with its truth")
    p.add_argument("--uavs", type=int, default=d.n_uavs, help=f"number of UAVs ({d.n_uavs})")
    p.add_argument("--seed", type=int, default=0, help="random seed (0)")
    p.add_argument("--trajectory", choices=TRAJECTORIES, default=d.trajectory, help=f"leg shape ({d.trajectory})")
    p.add_argument("--samples", type=int, default=d.samples_per_uav, help=f"samples per UAV ({d.samples_per_uav})")
    p.add_argument("--gamma", type=float, default=d.gamma, help=f"path-loss exponent ({d.gamma:g})")
    p.add_argument("--rss-var", type=float, default=d.rss_var_db2, help=f"RSS noise variance, dB^2 ({d.rss_var_db2:g})")
    p.add_argument("--aoi-size", type=float, default=d.aoi_size_m, help=f"AOI side, m ({d.aoi_size_m:g})")
    p.add_argument("--alt", type=float, default=d.flight_alt_m, help=f"flight altitude, m ({d.flight_alt_m:g})")
    p.add_argument("--leg", type=float, default=d.leg_length_m, help=f"leg length, m ({d.leg_length_m:g})")
    p.add_argument("--speed", type=float, default=d.speed_m_s, help=f"ground speed, m/s ({d.speed_m_s:g})")
    p.add_argument("--dims", type=int, choices=(2, 3), default=d.dims, help="2: known emitter altitude; 3: free")
    p.add_argument("-o", "--output", default="-", help="output file (- for standard output)")
    p.set_defaults(handler=_scenario, parser=p)


def _scenario(args: argparse.Namespace) -> int:
    try:
        cfg = ScenarioConfig(
            n_uavs=args.uavs,
            trajectory=args.trajectory,
            samples_per_uav=args.samples,
            gamma=args.gamma,
            rss_var_db2=args.rss_var,
            aoi_size_m=args.aoi_size,
            flight_alt_m=args.alt,
            dims=args.dims,
            leg_length_m=args.leg,
            speed_m_s=args.speed,
        )
    except ValueError as exc:
        args.parser.error(str(exc))
    try:
        dump(generate(cfg, args.seed), args.output)
    except OSError as exc:
        print(f"swarmloc sim scenario: error: cannot write {args.output}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    if args.output != "-":
        print(f"wrote {args.output}", file=sys.stderr)
    return 0
