"""`swarmcap sitl` and `swarmcap px4`: vehicles for the ground station to fly.

    swarmcap sitl --vehicles 5 [--spawn-spacing 2.0] [--base-port 14540] ...
    swarmcap px4 --vehicles 5 [--px4-dir DIR] [--fresh]

`sitl` runs our simulated PX4 vehicles (sitl.swarm) until Ctrl-C: instance i has system id
i + 1 and sends to 127.0.0.1:14540 + i (instances 10 and up share 14549); connect MAVSDK
with udpin://127.0.0.1:14540 (one connection per port). `px4` starts real PX4 SITL (SIH)
instances from a PX4-Autopilot build (sitl.px4). Both write the ground station's
configuration for the swarm they started.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import signal
import sys
import threading
import time
from pathlib import Path

from mission.frames import GeoRef
from sitl.ports import PX4_BASE_PORT, offboard_port
from sitl.px4 import Px4NotFound, px4_build, quiet_links, start_instances, stop_instances

# The vehicles' modules (numba's kernels) are imported when a command runs, not when the
# command line is parsed.

__all__ = ["add_arguments", "add_px4_arguments", "main", "main_px4"]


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
    parser.add_argument("--fault", action="append", default=[], metavar="SYSID:KIND@T",
                        help="a fault of one vehicle from T s after start (default 0): cut "
                             "(silent both ways), mute (no telemetry, still obeys), deaf "
                             "(telemetry, ignores commands), weak (cannot climb above 1 m), "
                             "battery (drains to PX4's low-battery failsafe); repeatable")
    parser.add_argument("--faults-from-stdin", action="store_true",
                        help="also take faults from standard input, one SYSID:KIND a line, "
                             "applied at once (for scripts that fault a vehicle mid-flight)")
    parser.add_argument("--states", metavar="FILE", default=None,
                        help="write the vehicles' ground truth twice a second, one JSON object "
                             "per line: t, and each vehicle's sysid, position_enu (the world "
                             "frame of --config-out, z up), armed and mode")
    parser.add_argument("--alt-bias", type=float, nargs="+", default=None, metavar="M",
                        help="m of height-estimate error per vehicle (PX4's barometer), one "
                             "value for all or one per vehicle")
    parser.add_argument("--vehicle", metavar="VEHICLE.toml", default=None,
                        help="the vehicles' response model (swarmcap fit --out)")
    parser.add_argument("--ekf-wander", action="store_true",
                        help="velocity estimates wander as PX4 SIH's EKF2 did (0.27 / 0.135 / "
                             "0.16 m/s east / north / up, 3-4 s correlation; with GPS)")
    parser.add_argument("--duration", type=float, default=None,
                        help="stop after this many s (default: run until Ctrl-C)")
    parser.add_argument("--config-out", metavar="TOML", default=None,
                        help="write the ground station's configuration for this swarm (the "
                             "last vehicle is the target) for `swarmcap fly`")


def _specs(args: argparse.Namespace):
    """The vehicles the arguments describe (ValueError naming what is wrong)."""
    from sitl.faults import Faults, parse_fault
    from sitl.spec import px4_specs

    scheduled: dict[int, list[tuple[str, float]]] = {}
    for text in args.fault:
        sid, kind, t = parse_fault(text)
        if not 1 <= sid <= args.vehicles:
            raise ValueError(f"--fault {text!r}: no vehicle with system id {sid} "
                             f"(have 1..{args.vehicles})")
        scheduled.setdefault(sid, []).append((kind, t))
    bias = args.alt_bias or [0.0]
    if len(bias) not in (1, args.vehicles):
        raise ValueError(f"--alt-bias: give 1 or {args.vehicles} values, not {len(bias)}")
    model = {}
    if args.vehicle:
        from gcs.config import ConfigError, load_vehicle

        try:
            model = {"model": load_vehicle(args.vehicle)}
        except ConfigError as e:
            raise ValueError(f"--vehicle: {e}") from None
    specs = px4_specs(args.vehicles, args.spawn_spacing, args.base_port, host=args.host,
                      boot_time=args.boot_time, physics_rate=args.physics_rate,
                      params=dict(args.param), **model)
    out = []
    for s in specs:
        faults = Faults(loss=args.loss, latency=args.latency, battery_drain=args.battery_drain,
                        at=tuple(scheduled.get(s.sysid, ())))
        b = bias[0] if len(bias) == 1 else bias[s.instance]
        out.append(dataclasses.replace(s, faults=faults, alt_bias=float(b),
                                       ekf_wander=bool(args.ekf_wander)))
    return out


def fault_lines(lines, apply, log=print) -> None:
    """Each non-empty line of `lines` (until they end) given to `apply`, which returns what
    to log; a ValueError or KeyError it raises is logged as refused."""
    for line in lines:
        text = line.strip()
        if not text:
            continue
        try:
            log(apply(text), flush=True)
        except (ValueError, KeyError) as e:
            log(f"fault refused: {e}", flush=True)


def read_faults(swarm, lines, log=print) -> None:
    """Apply a fault `SYSID:KIND` per line of `lines` at once (until they end)."""
    from sitl.faults import parse_fault

    def apply(text: str) -> str:
        sid, kind, _ = parse_fault(text)
        v = swarm.vehicle(sid)
        now = swarm.elapsed()
        swarm.call(lambda: v.set_faults(at=v.faults.at + ((kind, now),)))
        return f"fault: vehicle {sid} {kind} from {now:.2f} s"

    fault_lines(lines, apply, log)


def write_states(swarm, f) -> None:
    """One line of ground truth: every vehicle's true world ENU position, armed, mode."""
    def read():
        return [{"sysid": v.system_id,
                 "position_enu": [round(float(c), 3) for c in v.autopilot.position],
                 "armed": bool(v.autopilot.armed), "mode": v.autopilot.nav_mode.name}
                for v in swarm.vehicles]

    line = {"t": round(swarm.elapsed(), 3), "wall": round(time.time(), 3),
            "vehicles": swarm.call(read)}
    f.write(json.dumps(line) + "\n")
    f.flush()


def main(args: argparse.Namespace) -> int:
    """Run the vehicles until Ctrl-C / SIGTERM (or --duration); 0 on a clean stop, 2 on
    bad input, 1 when the ports cannot be opened."""
    from gcs.config import arena_for, swarm_config_text, swarm_vehicles
    from sitl.swarm import SimSwarm

    try:
        specs = _specs(args)
        georef = GeoRef(args.lat, args.lon, args.alt)
        if args.duration is not None and not args.duration > 0:
            raise ValueError(f"--duration {args.duration}: must be > 0")
        swarm = SimSwarm(specs, georef)
    except ValueError as e:
        print(f"swarmcap sitl: {e}", file=sys.stderr)
        return 2
    try:
        states = open(args.states, "w") if args.states else None  # noqa: SIM115
    except OSError as e:
        print(f"swarmcap sitl: cannot write {args.states}: {e.strerror}", file=sys.stderr)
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
        if len(specs) < 2:
            print("swarmcap sitl: --config-out needs at least 2 vehicles (captures + target)",
                  file=sys.stderr)
        else:
            urls = [f"udpin://{s.host}:{s.remote}" for s in specs]
            spawns = [s.spawn for s in specs]
            vehicles = swarm_vehicles(spawns, [s.sysid for s in specs], urls)
            out = Path(args.config_out)
            tmp = out.with_name(out.name + ".part")  # whole or not at all for a reader
            tmp.write_text(swarm_config_text(vehicles, arena_for(len(specs) - 1, spawns)))
            tmp.replace(out)
            print(f"ground station configuration: {args.config_out}")
    print("running; Ctrl-C stops", flush=True)
    if args.faults_from_stdin:
        threading.Thread(target=read_faults, args=(swarm, sys.stdin), daemon=True,
                         name="sitl-faults").start()
    stop = threading.Event()
    handlers = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    wall0, cpu0 = time.monotonic(), time.process_time()
    deadline = None if args.duration is None else wall0 + args.duration
    try:
        while not stop.wait(0.5 if states else 0.2):
            if states is not None:
                write_states(swarm, states)
            if deadline is not None and time.monotonic() >= deadline:
                break
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)
        if states is not None:
            write_states(swarm, states)
            states.close()
        swarm.stop()
    wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"stopped after {wall:.1f} s: CPU {100 * cpu / wall:.1f} % of one core, "
          f"peak RSS {peak_mb:.0f} MB")
    return 0


# -- swarmcap px4 ------------------------------------------------------------------------


def write_config(path: Path, n: int, spacing: float, host: str = "127.0.0.1",
                 relayed: bool = False, work: Path | None = None) -> None:
    """The ground station's configuration: instance i offset i * spacing m east; through
    the relay, each vehicle on its own port (sitl.relay); with `work` (PX4's instance
    folders), where each instance writes its ULogs."""
    from gcs.config import arena_for, swarm_config_text, swarm_vehicles
    from sitl.relay import relay_port

    spawns = [(i * spacing, 0.0, 0.0) for i in range(n)]
    urls = [f"udpin://{host}:{relay_port(i) if relayed else offboard_port(i)}"
            for i in range(n)]
    ulogs = ([str((work / f"instance_{i}" / "log").resolve()) for i in range(n)]
             if work is not None else None)
    path.write_text(swarm_config_text(swarm_vehicles(spawns, [i + 1 for i in range(n)], urls,
                                                     ulogs), arena_for(n - 1, spawns)))


def add_px4_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicles", type=int, default=5, help="instances (the last: the target)")
    p.add_argument("--px4-dir", default=os.environ.get("PX4_DIR"),
                   help="PX4-Autopilot checkout (default: $PX4_DIR)")
    p.add_argument("--work", default="px4-sitl", help="folder of the instance_i folders")
    p.add_argument("--fresh", action="store_true", help="clear each instance's parameters/logs")
    p.add_argument("--spacing", type=float, default=2.0, help="m between places, east")
    p.add_argument("--speed-factor", type=float, default=None, help="PX4_SIM_SPEED_FACTOR")
    p.add_argument("--config-out", default="swarm.toml", help="configuration to write")
    p.add_argument("--duration", type=float, default=None, help="stop after this many s")
    p.add_argument("--fault", action="append", default=[], metavar="SYSID:KIND[=V]@T[-T2]",
                   help="break one vehicle's link from T s after start (until T2): cut (both "
                        "ways), mute (nothing from it), deaf (nothing to it), loss=P, "
                        "latency=S; through a relay between the ground station and PX4 "
                        "(each vehicle on its own port, RELAY_BASE_PORT + i); repeatable")
    p.add_argument("--relay", action="store_true",
                   help="run the relay without faults (for --faults-from-stdin)")
    p.add_argument("--faults-from-stdin", action="store_true",
                   help="also take faults from standard input, one SYSID:KIND[=V][@T-T2] a "
                        "line, applied from now (times relative to now)")
    p.add_argument("--states", metavar="FILE", default=None,
                   help="write the vehicles' true state (SIH's, from its display link) twice "
                        "a second, the JSON lines of `swarmcap sitl --states`")
    p.add_argument("--qgc", action="store_true",
                   help="keep each instance's QGroundControl link (18570 + i -> 14550) "
                        "streaming; by default it is stopped, with the camera and gimbal "
                        "links, as nobody here listens to them")


def main_px4(args: argparse.Namespace) -> int:
    """PX4 SITL instances until Ctrl-C / SIGTERM (or --duration); 0 on a clean stop, 2 on
    bad input, 1 when the ports cannot be opened."""
    from sitl.px4 import Truth, ulogs
    from sitl.relay import Relay, parse_link_fault

    if not 2 <= args.vehicles <= 254:
        print(f"swarmcap px4: --vehicles {args.vehicles}: must be in 2..254", file=sys.stderr)
        return 2
    try:
        build = px4_build(args.px4_dir)
        faults = [parse_link_fault(f) for f in args.fault]
        for f in faults:
            if f.sysid > args.vehicles:
                raise ValueError(f"--fault: no vehicle with system id {f.sysid} (have "
                                 f"1..{args.vehicles})")
    except (Px4NotFound, ValueError) as e:
        print(f"swarmcap px4: {e}", file=sys.stderr)
        return 2
    relayed = bool(faults or args.relay or args.faults_from_stdin)
    spawns = [(i * args.spacing, 0.0, 0.0) for i in range(args.vehicles)]
    try:
        relay = Relay(args.vehicles, faults).start() if relayed else None
        truth = Truth(args.vehicles, spawns) if args.states else None
        states = open(args.states, "w") if args.states else None  # noqa: SIM115
    except OSError as e:
        print(f"swarmcap px4: cannot open the relay's or the display links' ports, or "
              f"--states: {e}", file=sys.stderr)
        return 1
    work = Path(args.work)
    started = time.time()
    procs = start_instances(build, args.vehicles, work, args.fresh, args.speed_factor)
    write_config(Path(args.config_out), args.vehicles, args.spacing, relayed=relayed,
                 work=work)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        missed = quiet_links(build, work, args.vehicles, keep_qgc=args.qgc)
        if missed:
            print(f"swarmcap px4: not started within 30 s: {', '.join(missed)} (see "
                  f"{work}/instance_*/px4.log)", file=sys.stderr)
        print(f"{args.vehicles} PX4 SITL instances in {work}/instance_*; configuration: "
              f"{args.config_out}" + (" (through the fault relay)" if relayed else "")
              + "; Ctrl-C stops them", flush=True)
        if args.faults_from_stdin and relay is not None:
            threading.Thread(target=_relay_faults, args=(relay, sys.stdin), daemon=True,
                             name="px4-faults").start()
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while not stop.wait(0.5):
            if states is not None:
                _write_truth(truth, relay, started, states)
            if deadline is not None and time.monotonic() >= deadline:
                break
            dead = [i for i, p in enumerate(procs) if p.poll() is not None]
            if dead:
                print(f"swarmcap px4: instance {dead[0]} exited (see "
                      f"{work}/instance_{dead[0]}/px4.log)", file=sys.stderr)
                break
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)
        stop_instances(procs)
        if states is not None:
            _write_truth(truth, relay, started, states)
            states.close()
            truth.close()
        if relay is not None:
            relay.stop()
    print("all instances stopped")
    print("ULogs: " + json.dumps({str(k): v for k, v in
                                  ulogs(work, args.vehicles, started - 1.0).items()}))
    return 0


def _write_truth(truth, relay, started: float, f) -> None:
    now = time.time()
    line = {"t": round(now - started, 3), "wall": round(now, 3), "vehicles": truth.read()}
    f.write(json.dumps(line) + "\n")
    f.flush()


def _relay_faults(relay, lines, log=print) -> None:
    """Faults `SYSID:KIND[=V][@T1-T2]` from `lines`, their times from now."""
    import dataclasses

    from sitl.relay import parse_link_fault

    def apply(text: str) -> str:
        f = parse_link_fault(text)
        now = relay.elapsed()
        relay.add(dataclasses.replace(f, start=now + f.start, end=now + f.end))
        return f"fault: vehicle {f.sysid} {f.kind} from {now + f.start:.2f} s"

    fault_lines(lines, apply, log)
