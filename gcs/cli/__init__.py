"""The `swarmcap` command line: one subcommand per job, each in its own module."""

from __future__ import annotations

import argparse
import importlib
import sys


def _lazy(module: str, name: str = "main"):
    """The subcommand's entry point, imported only when it runs."""

    def run(args: argparse.Namespace) -> int:
        return getattr(importlib.import_module(module), name)(args)

    return run


def build_parser() -> argparse.ArgumentParser:
    from gcs.cli.analysis import add_bench_arguments, add_eval_arguments
    from gcs.cli.fit import add_fit_arguments
    from gcs.cli.flight import add_fly_arguments, add_sim_arguments
    from gcs.cli.log import add_replay_arguments, add_report_arguments
    from gcs.cli.logs import add_logs_arguments as _logs_arguments
    from gcs.cli.px4 import add_px4_arguments
    from gcs.cli.sitl import add_arguments as add_sitl_arguments

    p = argparse.ArgumentParser(
        prog="swarmcap",
        description="Fly a PX4 swarm to capture a moving target UAV (differential game + "
        "closed circular pipeline).",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    commands = [
        ("sim", "fly the mission with simulated PX4 vehicles (MAVSDK)", add_sim_arguments,
         _lazy("gcs.cli.flight", "main_sim")),
        ("fly", "fly the mission with the vehicles of a configuration", add_fly_arguments,
         _lazy("gcs.cli.flight", "main_fly")),
        ("sitl", "simulated PX4 vehicles on PX4 SITL's ports (no PX4 needed)",
         add_sitl_arguments, _lazy("gcs.cli.sitl")),
        ("px4", "start N PX4 SITL (SIH) instances from a PX4-Autopilot build",
         add_px4_arguments, _lazy("gcs.cli.px4", "main_px4")),
        ("eval", "evaluate methods over many episodes (the embedded simulator, or --backend "
                 "px4: PX4 SITL swarms on Dask workers): the Table 2 form, or --json",
         add_eval_arguments,
         _lazy("gcs.cli.analysis", "main_eval")),
        ("replay", "replay a recorded flight in the web view (timeline: play, scrub)",
         add_replay_arguments, _lazy("gcs.cli.log", "main_replay")),
        ("report", "metrics, plots and a summary of a recorded flight (several: compared)",
         add_report_arguments,
         _lazy("gcs.cli.log", "main_report")),
        ("logs", "download each vehicle's PX4 logs (ULog) over MAVLink, after landing",
         _logs_arguments, _lazy("gcs.cli.logs", "main_logs")),
        ("fit", "fit the vehicle model to recorded flights (--out vehicle.toml)",
         add_fit_arguments, _lazy("gcs.cli.fit", "main_fit")),
        ("bench", "time one full mission step, numba vs plain numpy", add_bench_arguments,
         _lazy("gcs.cli.analysis", "main_bench")),
    ]
    for name, help_text, add, func in commands:
        c = sub.add_parser(name, help=help_text)
        add(c)
        c.set_defaults(func=func)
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
