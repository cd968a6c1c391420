"""`swarmcap sitl`: simulated vehicles for the ground station to fly (and what `swarmcap
px4`, gcs.cli.px4, shares with it: the faults typed at run time, the indoor options).

    swarmcap sitl --vehicles 5 [--spawn-spacing 2.0] [--base-port 14540] ...

`sitl` runs our simulated PX4 vehicles (sitl.swarm) until Ctrl-C: instance i has system id
i + 1 and sends to 127.0.0.1:14540 + i (instances 10 and up share 14549); connect MAVSDK
with udpin://127.0.0.1:14540 (one connection per port). `px4` starts real PX4 SITL (SIH)
instances from a PX4-Autopilot build (sitl.px4), `--indoor` as a motion-capture lab's
(sitl.mocap_px4). Both write the ground station's configuration for the swarm they
started.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import signal
import sys
import threading
import time
from pathlib import Path

from mission.frames import GeoRef
from sitl.ports import PX4_BASE_PORT
from sitl.px4 import indoor_params

# The vehicles' modules (numba's kernels) are imported when a command runs, not when the
# command line is parsed.

__all__ = ["add_arguments", "add_indoor_arguments", "ev_delay_ms", "fault_kind", "fault_lines",
           "main", "mocap_table"]


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=VALUE")
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: {value!r} is not a number") from None
    return name.strip().upper(), int(number) if number.is_integer() else number


def add_indoor_arguments(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--indoor", action="store_true",
                   help=f"the indoor lab: no GPS, EKF2 on motion capture (sitl.px4."
                        f"indoor_params), and a mocap of {what} streamed to the ground "
                        "station (sitl.mocap_px4), whose configuration gets the [mocap] "
                        "table for it; SYSID:unseen@T1-T2 faults hide a vehicle's body")
    p.add_argument("--mocap-rate", type=float, default=100.0, help="Hz of mocap frames")
    p.add_argument("--mocap-latency", type=float, default=0.0,
                   help="s from a pose to its frame (default 0)")
    p.add_argument("--mocap-noise", type=float, default=0.0005,
                   help="m of position noise per axis (default 0.0005)")
    p.add_argument("--mocap-drop", type=float, default=0.0,
                   help="probability that a body is missing from a frame (default 0)")
    p.add_argument("--mocap-axes", choices=("zup", "yup"), default="zup",
                   help="the mocap's up axis (yup: OptiTrack's Motive)")
    p.add_argument("--mocap-port", type=int, default=None,
                   help="the ground station's mocap port (default 17900)")
    p.add_argument("--ev-delay", type=float, default=None, metavar="MS",
                   help="EKF2_EV_DELAY set at boot, and the mocap latency the configuration "
                        "declares (default: --mocap-latency, matched)")


def ev_delay_ms(args: argparse.Namespace) -> float:
    ms = 1000.0 * args.mocap_latency if args.ev_delay is None else args.ev_delay
    if not 0.0 <= ms <= 300.0:
        raise ValueError(f"--ev-delay {ms:g}: must be in 0..300 ms")
    return ms


def mocap_table(args: argparse.Namespace, ev_delay: float) -> dict | None:
    """The [mocap] table of an --indoor swarm's configuration."""
    from sitl.mocap_px4 import MOCAP_PORT

    if not args.indoor:
        return None
    return {"system": "udp", "host": f"127.0.0.1:{args.mocap_port or MOCAP_PORT}",
            "axes": args.mocap_axes, "rate": min(max(args.mocap_rate, 50.0), 1000.0),
            "latency": round(ev_delay / 1000.0, 4)}


def fault_kind(text: str) -> str:
    return text.partition(":")[2].partition("@")[0].partition("=")[0]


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
    add_indoor_arguments(parser, "the simulator's truth (sitl.mocap_sim)")


def _specs(args: argparse.Namespace):
    """The vehicles the arguments describe (ValueError naming what is wrong)."""
    from sitl.faults import Faults, parse_fault
    from sitl.spec import px4_specs

    scheduled: dict[int, list[tuple[str, float]]] = {}
    for text in args.fault:
        if fault_kind(text) == "unseen":
            continue  # the mocap's (main)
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
    params = {**(indoor_params(ev_delay_ms(args)) if args.indoor else {}), **dict(args.param)}
    specs = px4_specs(args.vehicles, args.spawn_spacing, args.base_port, host=args.host,
                      boot_time=args.boot_time, physics_rate=args.physics_rate,
                      params=params, **model)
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


def read_faults(swarm, lines, log=print, mocap=None) -> None:
    """Apply a fault `SYSID:KIND` per line of `lines` at once (until they end); with
    `mocap` (a SimMocap), `SYSID:unseen[@T1-T2]` hides a body."""
    from sitl.faults import parse_fault

    def apply(text: str) -> str:
        if fault_kind(text) == "unseen":
            return _hide(mocap, swarm, text)
        sid, kind, _ = parse_fault(text)
        v = swarm.vehicle(sid)
        now = swarm.elapsed()
        swarm.call(lambda: v.set_faults(at=v.faults.at + ((kind, now),)))
        return f"fault: vehicle {sid} {kind} from {now:.2f} s"

    fault_lines(lines, apply, log)


def _hide(mocap, swarm, text: str, now: float | None = None) -> str:
    """`SYSID:unseen@T1-T2` on a SimMocap: its body missing from T1 to T2 s after `now`
    (s of the swarm's clock; default: now)."""
    from sitl.mocap_px4 import parse_mocap_fault

    f = parse_mocap_fault(text)
    if mocap is None:
        raise ValueError(f"{text!r}: a mocap fault needs --indoor")
    name = mocap.body_of(f.sysid)
    if name is None:
        raise ValueError(f"{text!r}: no body on system id {f.sysid}")
    start = (swarm.elapsed() if now is None else now) + f.start
    seconds = min(f.end - f.start, 1e6)
    delay = start - swarm.elapsed()
    if delay <= 0:
        mocap.occlude(name, seconds)
    else:
        threading.Timer(delay, mocap.occlude, (name, seconds)).start()
    return f"fault: vehicle {f.sysid} unseen from {start:.2f} s"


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
    mocap, stream = None, None
    if args.indoor:
        from sitl.mocap_px4 import MOCAP_PORT, SimMocapStream
        from sitl.mocap_sim import SimMocap

        names = [f"c{i + 1}" for i in range(len(specs) - 1)] + ["target"]
        try:
            mocap = SimMocap(swarm, {n: s.sysid for n, s in zip(names, specs, strict=True)},
                             rate=args.mocap_rate, axes=args.mocap_axes,
                             noise=args.mocap_noise, latency=args.mocap_latency,
                             drop=args.mocap_drop)
        except ValueError as e:
            swarm.stop()
            print(f"swarmcap sitl: {e}", file=sys.stderr)
            return 2
        for text in args.fault:
            if fault_kind(text) == "unseen":
                _hide(mocap, swarm, text, now=0.0)
        stream = SimMocapStream(mocap, ("127.0.0.1", args.mocap_port or MOCAP_PORT)).start()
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
            table = mocap_table(args, ev_delay_ms(args))
            tmp.write_text(swarm_config_text(vehicles, arena_for(len(specs) - 1, spawns),
                                             {"mocap": table} if table else None))
            tmp.replace(out)
            print(f"ground station configuration: {args.config_out}")
    print("running; Ctrl-C stops", flush=True)
    if args.faults_from_stdin:
        threading.Thread(target=read_faults, args=(swarm, sys.stdin, print, mocap),
                         daemon=True, name="sitl-faults").start()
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
        if stream is not None:
            stream.stop()
        swarm.stop()
    wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"stopped after {wall:.1f} s: CPU {100 * cpu / wall:.1f} % of one core, "
          f"peak RSS {peak_mb:.0f} MB")
    return 0
