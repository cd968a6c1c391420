"""`swarmcap fit FLIGHT.mcap|LOG.ulg... [--out vehicle.toml]`: the vehicle model fitted to
recorded flights (real vehicles or SITL) or to PX4's own logs, printed per axis; `--out`
writes the [vehicle] table that `swarmcap sim / sitl --vehicle FILE` fly. Bad arguments and
unreadable files are refused in one line (exit 2)."""

from __future__ import annotations

import argparse
import json
import math
import sys

__all__ = ["add_fit_arguments", "main_fit"]


def add_fit_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", metavar="FLIGHT.mcap|LOG.ulg",
                   help="recordings (swarmcap sim / fly --record) or PX4 ULogs (PX4's own "
                        "setpoints and velocities, any flight flown on velocity setpoints "
                        "in Offboard)")
    p.add_argument("--out", metavar="VEHICLE.toml", default=None,
                   help="write the fitted model as a [vehicle] table")
    p.add_argument("--base", metavar="VEHICLE.toml", default=None,
                   help="start from this model (default: the PX4 SIH fit)")
    p.add_argument("--vehicles", nargs="+", metavar="NAME", default=None,
                   help="fit to these vehicles only (default: every vehicle we flew)")
    p.add_argument("--window", type=float, default=3.0,
                   help="s of open-loop replay per window (default 3)")
    p.add_argument("--hop", type=float, default=1.5, help="s between windows (default 1.5)")
    p.add_argument("--warm", type=float, default=3.0,
                   help="s of warm-up before each window, velocity held to the telemetry "
                        "(default 3; 0: start in steady flight at the recorded velocity)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def main_fit(args: argparse.Namespace) -> int:
    from gcs.analysis.fit import fit_recordings, format_report, write_vehicle_toml
    from gcs.config import ConfigError, load_vehicle
    from gcs.log.reader import RecordingError
    from gcs.log.ulog import UlogError

    for name in ("window", "hop"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            print(f"swarmcap fit: --{name} {v}: must be a number of seconds > 0",
                  file=sys.stderr)
            return 2
    if not (math.isfinite(args.warm) and args.warm >= 0):
        print(f"swarmcap fit: --warm {args.warm}: must be a number of seconds >= 0",
              file=sys.stderr)
        return 2
    try:
        base = load_vehicle(args.base) if args.base else None
        report = fit_recordings(args.files, base, args.window, args.hop, args.warm,
                                args.vehicles)
    except (RecordingError, UlogError, ConfigError, ValueError) as e:
        print(f"swarmcap fit: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({
            "files": report.files, "windows": report.windows, "vehicles": report.vehicles,
            "rms_before": dict(zip(("east", "north", "up"), map(float, report.rms_before),
                                   strict=True)),
            "rms_after": dict(zip(("east", "north", "up"), map(float, report.rms_after),
                                  strict=True)),
            "vehicle": {k: float(v) for k, v in vars(report.fitted).items()},
            "groups": [{"free": list(g.free), "axes": list(g.axes),
                        "rms_before": g.rms_before, "rms_after": g.rms_after,
                        "unidentified": list(g.unidentified)} for g in report.groups],
        }, indent=2))
    else:
        print(format_report(report))
    if args.out:
        try:
            write_vehicle_toml(args.out, report.fitted,
                               f"swarmcap fit of {' '.join(report.files)}\n"
                               f"{report.windows} windows; velocity RMS east/north/up "
                               + " / ".join(f"{x:.3f}" for x in report.rms_after) + " m/s")
        except OSError as e:
            print(f"swarmcap fit: {args.out}: cannot write ({e.strerror})", file=sys.stderr)
            return 2
        if not args.json:
            print(f"\nwrote {args.out} (swarmcap sim --vehicle {args.out})")
    return 0
