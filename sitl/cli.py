"""`swarmcap sitl`: simulated PX4 vehicles on PX4 SITL's ports until Ctrl-C.

    swarmcap sitl --vehicles 5 [--spawn-spacing 2.0] [--base-port 14540] ...

Instance i has system id i + 1 and sends to 127.0.0.1:14540 + i (instances 10 and up
share 14549); connect MAVSDK with udpin://127.0.0.1:14540 (one connection per port).
"""

from __future__ import annotations

import argparse
import resource
import signal
import sys
import threading
import time

from sitl.faults import Faults
from sitl.frames import GeoRef
from sitl.spec import PX4_BASE_PORT, px4_specs
from sitl.swarm import SimSwarm

__all__ = ["add_arguments", "main"]


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=VALUE")
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: {value!r} is not a number") from None
    return name.strip().upper(), int(number) if number.is_integer() else number


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `swarmcap sitl`."""
    parser.add_argument("--vehicles", type=int, default=1, help="number of vehicles (1-254)")
    parser.add_argument("--spawn-spacing", type=float, default=2.0,
                        help="m between spawn points, along world east (default 2.0)")
    parser.add_argument("--base-port", type=int, default=PX4_BASE_PORT,
                        help="offboard API port of instance 0 (default 14540)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="ground station address to send to (default 127.0.0.1)")
    parser.add_argument("--lat", type=float, default=GeoRef.lat_deg,
                        help="latitude of the world origin, deg")
    parser.add_argument("--lon", type=float, default=GeoRef.lon_deg,
                        help="longitude of the world origin, deg")
    parser.add_argument("--alt", type=float, default=GeoRef.alt_m,
                        help="altitude of the world origin, m AMSL")
    parser.add_argument("--boot-time", type=float, default=1.0,
                        help="s until the vehicles are ready to arm (default 1.0)")
    parser.add_argument("--physics-rate", type=float, default=100.0,
                        help="Hz of each vehicle's fixed step (default 100)")
    parser.add_argument("--param", type=_param, action="append", default=[],
                        metavar="NAME=VALUE", help="PX4 parameter override, repeatable")
    parser.add_argument("--loss", type=float, default=0.0,
                        help="datagram loss probability, each direction (default 0)")
    parser.add_argument("--latency", type=float, default=0.0,
                        help="s added one way to every datagram (default 0)")
    parser.add_argument("--battery-drain", type=float, default=0.0,
                        help="battery %%/s used while armed (default 0)")
    parser.add_argument("--duration", type=float, default=None,
                        help="stop after this many s (default: run until Ctrl-C)")
    parser.add_argument("--config-out", metavar="TOML", default=None,
                        help="write the ground station's configuration for this swarm (the "
                             "last vehicle is the target) for `swarmcap fly`")


def main(args: argparse.Namespace) -> int:
    """Run the vehicles until Ctrl-C (or --duration); 0 on a clean stop, 2 on bad input."""
    try:
        faults = Faults(loss=args.loss, latency=args.latency,
                        battery_drain=args.battery_drain)
        specs = px4_specs(args.vehicles, args.spawn_spacing, args.base_port, host=args.host,
                          boot_time=args.boot_time, physics_rate=args.physics_rate,
                          params=dict(args.param), faults=faults)
        georef = GeoRef(args.lat, args.lon, args.alt)
        if args.duration is not None and not args.duration > 0:
            raise ValueError(f"--duration {args.duration}: must be > 0")
        swarm = SimSwarm(specs, georef)
    except ValueError as e:
        print(f"swarmcap sitl: {e}", file=sys.stderr)
        return 2
    try:
        swarm.start()
    except OSError as e:
        print(f"swarmcap sitl: cannot open the vehicles' ports: {e}", file=sys.stderr)
        return 1
    for v in swarm.vehicles:
        s = v.spec
        print(f"vehicle sysid {v.system_id:3d}  spawn ENU ({s.spawn[0]:.1f}, {s.spawn[1]:.1f}, "
              f"{s.spawn[2]:.1f}) m  -> udpin://{s.host}:{s.remote}  (bound {v.address[1]})")
    if args.config_out:
        from gcs.config import swarm_config_text, swarm_vehicles

        if len(specs) < 2:
            print("swarmcap sitl: --config-out needs at least 2 vehicles (captures + target)",
                  file=sys.stderr)
        else:
            urls = [f"udpin://{s.host}:{s.remote}" for s in specs]
            vehicles = swarm_vehicles([s.spawn for s in specs], [s.sysid for s in specs], urls)
            with open(args.config_out, "w") as f:
                f.write(swarm_config_text(vehicles))
            print(f"ground station configuration: {args.config_out}")
    print("running; Ctrl-C stops", flush=True)
    stop = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
    wall0, cpu0 = time.monotonic(), time.process_time()
    try:
        stop.wait(args.duration)
    finally:
        signal.signal(signal.SIGINT, previous)
        swarm.stop()
    wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"stopped after {wall:.1f} s: CPU {100 * cpu / wall:.1f} % of one core, "
          f"peak RSS {peak_mb:.0f} MB")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="swarmcap sitl", description=__doc__.splitlines()[0])
    add_arguments(p)
    sys.exit(main(p.parse_args()))
