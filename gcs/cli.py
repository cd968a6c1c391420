"""The `swarmcap` command line: one subcommand per job, each in its own module."""

from __future__ import annotations

import argparse
import sys


def _bench(args: argparse.Namespace) -> int:
    from gcs.bench import main

    return main(args)


def _eval(args: argparse.Namespace) -> int:
    from gcs.evaluate import main

    return main(args)


def _sim(args: argparse.Namespace) -> int:
    from gcs.run import main_sim

    return main_sim(args)


def _fly(args: argparse.Namespace) -> int:
    from gcs.run import main_fly

    return main_fly(args)


def _sitl(args: argparse.Namespace) -> int:
    from sitl.cli import main

    return main(args)


def _px4(args: argparse.Namespace) -> int:
    from sitl.px4 import main

    return main(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="swarmcap",
        description="Fly a PX4 swarm to capture a moving target UAV (differential game + "
        "closed circular pipeline).",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    from gcs.run import add_fly_arguments, add_sim_arguments

    s = sub.add_parser("sim", help="fly the mission with simulated PX4 vehicles (MAVSDK)")
    add_sim_arguments(s)
    s.set_defaults(func=_sim)
    f = sub.add_parser("fly", help="fly the mission with the vehicles of a configuration")
    add_fly_arguments(f)
    f.set_defaults(func=_fly)
    from sitl.cli import add_arguments as add_sitl_arguments

    v = sub.add_parser("sitl", help="simulated PX4 vehicles on PX4 SITL's ports (no PX4 needed)")
    add_sitl_arguments(v)
    v.set_defaults(func=_sitl)
    from sitl.px4 import add_arguments as add_px4_arguments

    x = sub.add_parser("px4", help="start N PX4 SITL (SIH) instances from a PX4-Autopilot build")
    add_px4_arguments(x)
    x.set_defaults(func=_px4)

    b = sub.add_parser("bench", help="time one full mission step, numba vs plain numpy")
    b.add_argument("--n", type=int, nargs="+", default=[4, 16, 64, 100, 256],
                   help="capture-UAV counts (default: 4 16 64 100 256)")
    b.add_argument("--ticks", type=int, default=300, help="timed ticks per size")
    b.add_argument("--json", action="store_true", help="print JSON instead of a table")
    b.set_defaults(func=_bench)

    e = sub.add_parser("eval", help="evaluate methods over many simulated episodes")
    from gcs.evaluate import add_arguments

    add_arguments(e)
    e.set_defaults(func=_eval)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
