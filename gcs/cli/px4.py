"""`swarmcap px4`: real PX4 SITL instances (SIH) for the ground station to fly.

    swarmcap px4 --vehicles 5 [--px4-dir DIR] [--fresh] [--indoor] [--fault ...]

Starts the instances from a PX4-Autopilot build (sitl.px4), optionally behind the fault
relay (sitl.relay), with SIH's truth as JSON lines (--states) and, --indoor, as a
motion-capture lab's (sitl.mocap_px4); writes the ground station's configuration.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from gcs.cli.sitl import add_indoor_arguments, ev_delay_ms, fault_kind, fault_lines, mocap_table
from sitl.ports import offboard_port
from sitl.px4 import (
    Px4NotFound,
    indoor_params,
    px4_build,
    quiet_links,
    start_instances,
    stop_instances,
)

__all__ = ["add_px4_arguments", "main_px4", "write_config"]


def write_config(path: Path, n: int, spacing: float, host: str = "127.0.0.1",
                 relayed: bool = False, work: Path | None = None,
                 mocap: dict | None = None) -> None:
    """The ground station's configuration: instance i offset i * spacing m east; through
    the relay, each vehicle on its own port (sitl.relay); with `work` (PX4's instance
    folders), where each instance writes its ULogs; with `mocap`, its [mocap] table."""
    from gcs.config import arena_for, swarm_config_text, swarm_vehicles
    from sitl.relay import relay_port

    spawns = [(i * spacing, 0.0, 0.0) for i in range(n)]
    urls = [f"udpin://{host}:{relay_port(i) if relayed else offboard_port(i)}"
            for i in range(n)]
    ulogs = ([str((work / f"instance_{i}" / "log").resolve()) for i in range(n)]
             if work is not None else None)
    path.write_text(swarm_config_text(swarm_vehicles(spawns, [i + 1 for i in range(n)], urls,
                                                     ulogs), arena_for(n - 1, spawns),
                                      {"mocap": mocap} if mocap else None))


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
                        "(each vehicle on its own port, RELAY_BASE_PORT + i); with "
                        "--indoor also unseen (its body missing from the mocap); repeatable")
    p.add_argument("--relay", action="store_true",
                   help="run the relay without faults (for --faults-from-stdin)")
    p.add_argument("--faults-from-stdin", action="store_true",
                   help="also take faults from standard input, one SYSID:KIND[=V][@T-T2] a "
                        "line, applied from now (times relative to now)")
    p.add_argument("--states", metavar="FILE", default=None,
                   help="write the vehicles' true state (SIH's, from its display link) twice "
                        "a second, the JSON lines of `swarmcap sitl --states`")
    add_indoor_arguments(p, "SIH's true poses")
    p.add_argument("--px4-logging", choices=("review", "default"), default="review",
                   help="what each instance logs: review (default: every setpoint PX4 got, "
                        "its estimate at 100 Hz and what Flight Review draws, for swarmcap "
                        "report --ulog and fit) or PX4's default profile (setpoints at 5 Hz)")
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
    from sitl.mocap_px4 import MOCAP_KINDS, MOCAP_PORT, Px4Mocap, parse_mocap_fault

    try:
        build = px4_build(args.px4_dir)
        faults = [parse_mocap_fault(f) if fault_kind(f) in MOCAP_KINDS
                  else parse_link_fault(f) for f in args.fault]
        for f in faults:
            if f.sysid > args.vehicles:
                raise ValueError(f"--fault: no vehicle with system id {f.sysid} (have "
                                 f"1..{args.vehicles})")
            if f.kind in MOCAP_KINDS and not args.indoor:
                raise ValueError(f"--fault {f.sysid}:{f.kind}: a mocap fault needs --indoor")
        mocap_faults = [f for f in faults if f.kind in MOCAP_KINDS]
        faults = [f for f in faults if f.kind not in MOCAP_KINDS]
        ev_delay = ev_delay_ms(args)
    except (Px4NotFound, ValueError) as e:
        print(f"swarmcap px4: {e}", file=sys.stderr)
        return 2
    relayed = bool(faults or args.relay or args.faults_from_stdin)
    spawns = [(i * args.spacing, 0.0, 0.0) for i in range(args.vehicles)]
    names = [f"c{i + 1}" for i in range(args.vehicles - 1)] + ["target"]
    port = args.mocap_port or MOCAP_PORT
    try:
        relay = Relay(args.vehicles, faults).start() if relayed else None
        truth = Truth(args.vehicles, spawns) if args.states or args.indoor else None
        states = open(args.states, "w") if args.states else None  # noqa: SIM115
        mocap = (Px4Mocap(truth, {n: i for i, n in enumerate(names)}, ("127.0.0.1", port),
                          args.mocap_rate, args.mocap_latency, args.mocap_noise,
                          args.mocap_drop, args.mocap_axes) if args.indoor else None)
    except OSError as e:
        print(f"swarmcap px4: cannot open the relay's or the display links' ports, or "
              f"--states: {e}", file=sys.stderr)
        return 1
    except ValueError as e:
        print(f"swarmcap px4: {e}", file=sys.stderr)
        return 2
    for f in mocap_faults:
        mocap.add(f)
    work = Path(args.work)
    started = time.time()
    procs = start_instances(build, args.vehicles, work, args.fresh, args.speed_factor,
                            indoor_params(ev_delay) if args.indoor else None,
                            review_logging=args.px4_logging == "review")
    write_config(Path(args.config_out), args.vehicles, args.spacing, relayed=relayed,
                 work=work, mocap=mocap_table(args, ev_delay))
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        missed = quiet_links(build, work, args.vehicles, keep_qgc=args.qgc,
                             truth_rate=max(args.mocap_rate, 25.0) if args.indoor else 25.0)
        if mocap is not None:
            mocap.start()
        if missed:
            print(f"swarmcap px4: not started within 30 s: {', '.join(missed)} (see "
                  f"{work}/instance_*/px4.log)", file=sys.stderr)
        print(f"{args.vehicles} PX4 SITL instances in {work}/instance_*; configuration: "
              f"{args.config_out}" + (" (through the fault relay)" if relayed else "")
              + (f"; indoor: mocap at {args.mocap_rate:g} Hz to udp 127.0.0.1:{port}, "
                 f"EKF2_EV_DELAY {ev_delay:g} ms" if args.indoor else "")
              + "; Ctrl-C stops them", flush=True)
        if args.faults_from_stdin and relay is not None:
            threading.Thread(target=_relay_faults, args=(relay, sys.stdin, print, mocap),
                             daemon=True, name="px4-faults").start()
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
        if mocap is not None:
            mocap.stop()
        stop_instances(procs)
        if states is not None:
            _write_truth(truth, relay, started, states)
            states.close()
        if truth is not None:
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


def _relay_faults(relay, lines, log=print, mocap=None) -> None:
    """Faults `SYSID:KIND[=V][@T1-T2]` from `lines`, their times from now: the link's to
    the relay, the mocap's (`unseen`) to `mocap`."""
    import dataclasses

    from sitl.mocap_px4 import MOCAP_KINDS, parse_mocap_fault
    from sitl.relay import parse_link_fault

    def apply(text: str) -> str:
        if fault_kind(text) in MOCAP_KINDS:
            if mocap is None:
                raise ValueError(f"{text!r}: a mocap fault needs --indoor")
            f, to = parse_mocap_fault(text), mocap
        else:
            f, to = parse_link_fault(text), relay
        now = to.elapsed()
        to.add(dataclasses.replace(f, start=now + f.start, end=now + f.end))
        return f"fault: vehicle {f.sysid} {f.kind} from {now + f.start:.2f} s"

    fault_lines(lines, apply, log)
