"""`swarmcap sim` and `swarmcap fly`: connect, check, take off, fly the mission, land.

`sim` starts simulated PX4 vehicles (sitl.SimSwarm: 4 capture + 1 target by default) on
PX4 SITL's ports and flies them through the same MAVSDK path as `fly` does a real or SITL
swarm from its configuration file. SIGINT (Ctrl-C) and SIGTERM land every vehicle and
wait for them. `--headless --duration T --json` prints the flight's summary as JSON, with
each vehicle's outcome. Exit codes (gcs.flight.outcome): 0 every vehicle ended on the
ground, 3 any did not (or is unknown), 2 bad input, 1 the flight could not start.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import sys
from pathlib import Path

from gcs.flight.outcome import EXIT_BAD_INPUT, EXIT_NOT_STARTED, exit_code
from sitl.ports import PX4_BASE_PORT, SHARED_FROM

TOKEN_ENV = "SWARMCAP_VIEW_TOKEN"  # the view's secret, out of /proc/PID/cmdline

# The flight's modules (MAVSDK, numba's kernels) are imported when a command runs, not
# when the command line is parsed: `swarmcap --help` stays quick.

__all__ = ["add_fly_arguments", "add_sim_arguments", "main_fly", "main_sim"]

MAX_PURSUERS = 32


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--pursuers", type=int, default=4,
                   help=f"capture vehicles (default 4, at most {MAX_PURSUERS})")
    p.add_argument("--mocap", action="store_true",
                   help="the simulated motion capture as every vehicle's position source "
                        "(EKF2 vision, GPS off) and the target seen through it")
    p.add_argument("--vehicle", metavar="VEHICLE.toml", default=None,
                   help="the simulated vehicles' response model (swarmcap fit --out), "
                        "which the mission also predicts with")
    p.add_argument("--ekf-wander", action="store_true",
                   help="the simulated vehicles' velocity estimates wander as PX4 SIH's EKF2 "
                        "did (0.27 / 0.135 / 0.16 m/s east / north / up, 3-4 s correlation; "
                        "with GPS, not with --mocap)")
    p.add_argument("--method", default="swarmcap", metavar="VARIANT",
                   help="the method flown, a variant of mission/methods.py (default "
                        "swarmcap; e.g. paper, swarmcap-recorded)")
    p.add_argument("--target", default=None, metavar="STRATEGY",
                   help="the target's strategy (default game; flee, straight, random, "
                        "still)")
    p.add_argument("--base-port", type=int, default=PX4_BASE_PORT,
                   help="offboard port of the first simulated vehicle (default 14540, as "
                        "PX4 SITL); another one lets two sims run side by side")
    p.add_argument("--keep-params", action="store_true",
                   help="do not write the simulated vehicles' failsafe parameters (they boot "
                        "with PX4's defaults, which pre-flight refuses)")
    _common(p)


def add_fly_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="ground-station configuration (TOML)")
    p.add_argument("--set-params", action="store_true",
                   help="write the PX4 parameters pre-flight finds unsafe or wrong: the "
                        "failsafes (land on setpoint and link loss, Return under the fence, "
                        "PX4's geofence around ours) and, with mocap, EKF2's vision settings")
    _common(p)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--headless", action="store_true", help="no web view")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds of mission flight before landing (default: until Ctrl-C)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--exclude", action="append", default=[], metavar="NAME",
                   help="leave a capture vehicle out (it stays on the ground), repeatable")
    p.add_argument("--host", default="127.0.0.1",
                   help="address the web view binds (default 127.0.0.1; elsewhere its "
                        "controls are disabled unless --allow-remote-control)")
    p.add_argument("--port", type=int, default=8080,
                   help="web view port (default 8080; the next free one if taken)")
    p.add_argument("--allow-remote-control", action="store_true",
                   help="enable the web view's controls when bound to a non-loopback host "
                        "(still only for a browser with the printed token)")
    add_token_argument(p, "give one to keep a saved address working (the variable keeps "
                          "it out of the process list)")
    p.add_argument("--record", metavar="FILE.mcap", default=None,
                   help="record the flight to this MCAP file (default: "
                        "recordings/<sim|flight>-<date>-<time>.mcap)")
    p.add_argument("--no-record", action="store_true", help="do not record the flight")


def _bad(args: argparse.Namespace) -> str | None:
    """What is wrong with the common arguments, or None."""
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        return f"--duration {args.duration}: must be a number of seconds > 0"
    if not 0 <= args.port <= 65535:
        return f"--port {args.port}: must be in 0..65535"
    return bad_token(args.token)


def add_token_argument(p: argparse.ArgumentParser, more: str = "") -> None:
    """--token, defaulting to $SWARMCAP_VIEW_TOKEN (unset or empty: a new one each run)."""
    p.add_argument("--token", default=os.environ.get(TOKEN_ENV) or None,
                   help="the web view's secret (default: $SWARMCAP_VIEW_TOKEN, else a new "
                        "one each run, printed in its address)" + (f"; {more}" if more else ""))


def bad_token(token: str | None) -> str | None:
    """What is wrong with a given view secret (--token or $SWARMCAP_VIEW_TOKEN), or None."""
    if token is not None and len(token) < 16:
        return (f"--token (or ${TOKEN_ENV}): must be at least 16 characters (it is the "
                "view's only secret)")
    return None


def redacted(argv: list[str]) -> list[str]:
    """The command line as recorded: a --token's value (the view's secret; recordings are
    shared) replaced by ***."""
    out, hide = [], False
    for a in argv:
        if hide:
            out.append("***")
            hide = False
        elif a == "--token":
            out.append(a)
            hide = True
        elif a.startswith("--token="):
            out.append("--token=***")
        else:
            out.append(a)
    return out


def _options(args: argparse.Namespace, kind: str, **kw):
    from gcs.cli.run import FlyOptions, ViewOptions
    from gcs.log.writer import default_path

    record = None if args.no_record else (args.record or default_path(kind=kind))
    view = None if args.headless else ViewOptions(args.host, args.port,
                                                  args.allow_remote_control, args.token)
    return FlyOptions(duration=args.duration, view=view, exclude=tuple(args.exclude),
                      record=record, command=" ".join(["swarmcap"] + redacted(sys.argv[1:])),
                      status_every=0.0 if args.headless else 2.0, **kw)


def _report(summary: dict, as_json: bool) -> None:
    if as_json:
        from gcs.log.markdown import jsonable  # NaN -> null

        print(json.dumps(jsonable(summary), indent=2))
        return
    print("\nflight summary")
    for k, v in summary.items():
        if k not in ("events", "outcomes"):
            print(f"  {k:<28} {v}")
    print("\nvehicles")
    for o in summary["outcomes"]:
        pos = "?" if o["position"] is None else "({:.1f}, {:.1f}, {:.1f})".format(*o["position"])
        print(f"  {o['name']:<8} {o['state']:<17} at {pos:<20} {o['what']}")


def _finish(summary: dict, as_json: bool) -> int:
    _report(summary, as_json)
    from gcs.flight.outcome import VehicleOutcome

    outcomes = [VehicleOutcome(o["name"], o["state"], o["position"], o["what"])
                for o in summary["outcomes"]]
    return exit_code(outcomes, summary["started"])


def main_sim(args: argparse.Namespace) -> int:
    from gcs.cli.run import LARGE_ABOVE, fly, sim_layout, sim_mocap
    from gcs.config import ConfigError
    from gcs.flight.link import LinkError
    from sitl.swarm import SimSwarm, SwarmProcess

    bad = _bad(args)
    if not 1 <= args.pursuers <= MAX_PURSUERS:
        bad = f"--pursuers {args.pursuers}: must be in 1..{MAX_PURSUERS}"
    spec_kw = {"ekf_wander": True} if args.ekf_wander else {}
    if args.vehicle:
        from gcs.config import load_vehicle

        try:
            spec_kw["model"] = load_vehicle(args.vehicle)
        except ConfigError as e:
            bad = f"--vehicle: {e}"
    if bad:
        print(f"swarmcap sim: {bad}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not 1024 <= args.base_port <= 65535 - 300:
        print(f"swarmcap sim: --base-port {args.base_port}: must be in 1024..65235",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    from sitl.ports import own_port

    n = args.pursuers + 1
    cfg, specs = sim_layout(args.pursuers, base_port=args.base_port, mocap=args.mocap,
                            failsafe="px4", ports=[own_port(i, args.base_port) for i in range(n)]
                            if n > SHARED_FROM else None, **spec_kw)
    if args.method != "swarmcap" or args.target or args.vehicle:
        try:
            cfg = _with_method(cfg, args.method, args.target, spec_kw.get("model"))
        except ValueError as e:
            print(f"swarmcap sim: {e}", file=sys.stderr)
            return EXIT_BAD_INPUT
    log = None if args.json else print
    try:
        # a large swarm runs in its own process (its GIL apart from MAVSDK's callbacks),
        # unless the simulated mocap must read its truth here
        separate = len(specs) > LARGE_ABOVE and not args.mocap
        with (SwarmProcess if separate else SimSwarm)(specs) as swarm:
            source = sim_mocap(cfg, swarm) if args.mocap else None
            opts = _options(args, "sim", set_params=not args.keep_params, mocap_source=source)
            summary = asyncio.run(fly(cfg, opts, log=log))
    except (OSError, LinkError, RuntimeError) as e:
        print(f"swarmcap sim: {e}", file=sys.stderr)
        return EXIT_NOT_STARTED
    return _finish(summary, args.json)


def _with_method(cfg, method: str, target: str | None, vehicle):
    """cfg with its mission replaced by the variant `method` in the same arena, against
    `target`, predicting with `vehicle` (None: the default model)."""
    import dataclasses

    from mission.methods import VARIANTS, variant_params

    if method not in VARIANTS:
        raise ValueError(f"--method {method!r}: unknown (known: {', '.join(VARIANTS)})")
    m = cfg.mission
    over = {"arena": {"lo": list(m.arena.lo), "hi": list(m.arena.hi)},
            "target": {**dataclasses.asdict(m.target), "waypoints": list(m.target.waypoints)}}
    if target is not None:
        over["target"]["strategy"] = target
    if vehicle is not None:
        over["vehicle"] = dataclasses.asdict(vehicle)
    return dataclasses.replace(cfg, mission=variant_params(method, over))  # names the field


def main_fly(args: argparse.Namespace) -> int:
    from gcs.cli.run import fly
    from gcs.config import ConfigError, load_config
    from gcs.flight.link import LinkError

    bad = _bad(args)
    if bad:
        print(f"swarmcap fly: {bad}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        cfg = load_config(args.config)
    except ConfigError as e:
        print(f"swarmcap fly: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    log = None if args.json else print
    try:
        opts = _options(args, "flight", wait_start=True, set_params=args.set_params,
                        config_text=Path(args.config).read_text())
        summary = asyncio.run(fly(cfg, opts, log=log))
    except (LinkError, RuntimeError) as e:
        print(f"swarmcap fly: {e}", file=sys.stderr)
        return EXIT_NOT_STARTED
    return _finish(summary, args.json)
