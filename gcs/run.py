"""`swarmcap sim` and `swarmcap fly`: connect, check, take off, fly the mission, land.

`sim` starts simulated PX4 vehicles (sitl.SimSwarm: 4 capture + 1 target by default) on
the PX4 SITL ports and flies them through the same MAVSDK path as `fly` does a real or
SITL swarm from its configuration file. Ctrl-C lands every vehicle and waits for them to
disarm. `--headless --duration T --json` prints the flight's summary as JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import math
import signal
import sys
import time
from pathlib import Path

from gcs.config import (
    ConfigError,
    GcsConfig,
    MocapConfig,
    SafetyConfig,
    VehicleConfig,
    load_config,
)
from gcs.flight import Flight
from gcs.link import LinkError, connect
from mission.params import MissionParams

# EKF2 for mocap as the position source (gcs.ekf): vision position, height and yaw, no GPS.
SIM_VISION_PARAMS = {"EKF2_GPS_CTRL": 0, "EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3,
                     "EKF2_EV_DELAY": 5.0}
SIM_MOCAP = MocapConfig(system="sim", noise=0.001, latency=0.005)


def sim_layout(pursuers: int, base_port: int = 14540, host: str = "127.0.0.1",
               ports: list[int] | None = None, mocap: MocapConfig | bool | None = None,
               vision_params: bool = True, **spec_kw):
    """(GcsConfig, [VehicleSpec]) of a simulated swarm: capture UAVs spawned in a row on
    the west side of the arena, the target on the east side, 2 m apart. PX4 SITL's ports
    from `base_port`, or one ground-station port per vehicle from `ports` (tests). With
    `mocap` (True: SIM_MOCAP), the simulated mocap is every vehicle's position source and
    the target's state comes from it; vision_params: the vehicles boot with EKF2 set for
    it (False: as PX4 boots, for `--set-params` to write)."""
    from sitl.spec import VehicleSpec

    mocap = SIM_MOCAP if mocap is True else mocap or None
    if mocap is not None and vision_params:
        spec_kw = {**spec_kw, "params": {**SIM_VISION_PARAMS, **spec_kw.get("params", {})}}

    specs, vehicles = [], []
    n = pursuers + 1
    for i in range(n):
        if i < pursuers:
            spawn = (-7.0, -2.0 * (pursuers - 1) / 2 + 2.0 * i, 0.0)
            name, role = f"c{i + 1}", "capture"
        else:
            spawn, name, role = (6.0, 0.0, 0.0), "target", "target"
        kw = {"remote_port": ports[i], "local_port": 0} if ports else {}
        spec = VehicleSpec(instance=i, spawn=spawn, base_port=base_port, host=host,
                           **{"boot_time": 0.5, **kw, **spec_kw})
        specs.append(spec)
        vehicles.append(VehicleConfig(name, role, f"udpin://{host}:{spec.remote}", spec.sysid,
                                      spawn))
    half = max(10.0, 2.0 * pursuers / 2 + 4)
    safety = SafetyConfig(geofence_lo=(-half, -half, 0.5), geofence_hi=(half, half, 6.5))
    mission = MissionParams().replace(arena={"lo": [-half, -half, 0.5],
                                             "hi": [half, half, 6.5]})
    return GcsConfig(tuple(vehicles), safety, mission, mocap=mocap), specs


def sim_mocap(cfg: GcsConfig, swarm, **kw):
    """The simulated mocap (sitl.mocap_sim.SimMocap) of `swarm` for cfg's vehicles, with
    cfg.mocap's axes, noise and latency (kw: drop, seed, ...)."""
    from sitl.mocap_sim import SimMocap

    m = cfg.mocap
    return SimMocap(swarm, {v.rigid_body: v.system_id for v in cfg.vehicles if v.linked},
                    **{"rate": m.rate, "axes": m.axes, "noise": m.noise,
                       "latency": m.latency, **kw})


def _start_mocap(cfg: GcsConfig, flight: Flight, source, set_params: bool):
    """The mocap path of cfg's [mocap] hooked into `flight` and started (None without)."""
    if cfg.mocap is None:
        if set_params:
            raise RuntimeError("--set-params: the configuration has no [mocap] table (the "
                               "parameters written are EKF2's for a mocap flight)")
        return None
    from gcs.mocap import MocapFusion, attach_mocap, open_source

    fusion = MocapFusion.from_config(cfg, open_source(cfg.mocap, sim=source))
    fusion.set_params = set_params
    attach_mocap(flight, fusion)
    return fusion.start()


async def _watch_mocap(flight: Flight, period: float = 0.05) -> None:
    """The mocap's health events and safe actions while the control loop, which checks
    them every tick, is not running (pre-flight, take-off, landing)."""
    while True:
        await asyncio.sleep(period)
        if not flight.in_control:
            flight.mocap.tick(flight, time.monotonic())


async def fly(cfg: GcsConfig, duration: float | None, headless: bool,
              stop_on_capture: bool = False, log=print, exclude: tuple[str, ...] = (),
              view_host: str = "127.0.0.1", view_port: int = 8080,
              allow_remote_control: bool = False, wait_start: bool = False,
              record: str | Path | None = None, config_text: str | None = None,
              command: str = "", set_params: bool = False, mocap_source=None) -> dict:
    """The whole flight (with the web view unless headless); returns the summary. With
    wait_start (and a view), take-off waits for the operator's start; with `record`, the
    flight is recorded to that MCAP file."""
    unknown = [x for x in exclude if x not in {v.name for v in cfg.captures}]
    if unknown:
        raise RuntimeError(f"--exclude {', '.join(unknown)}: not a capture vehicle of the "
                           f"configuration ({', '.join(v.name for v in cfg.captures)})")
    linked = dataclasses.replace(cfg, vehicles=cfg.linked)
    if cfg.mocap is None:
        mavsdk, links = await connect(linked)
    else:  # one MAVSDK per link, so each vision pose reaches its own vehicle only
        from gcs.link import connect_isolated

        mavsdk, links = await connect_isolated(linked)
    flight = Flight(cfg, links, log=log)
    flight.excluded.update(exclude)
    try:  # with [mocap]: poses to every vehicle, health, the target from the mocap
        fusion = _start_mocap(cfg, flight, mocap_source, set_params)
    except BaseException:
        for v in links.values():
            v.close()
        mavsdk.destroy()
        raise
    recorder = None
    if record is not None:
        from gcs.record import Recorder

        try:
            recorder = flight.recorder = Recorder(record, flight, config_text=config_text,
                                                  command=command)
        except OSError as e:
            if fusion is not None:
                fusion.stop()
            for v in links.values():
                v.close()
            mavsdk.destroy()
            raise RuntimeError(f"recording: cannot write {record}: {e.strerror or e}") from None
        print(f"recording: {recorder.path}", file=sys.stdout if log else sys.stderr,
              flush=True)
    watch = None if fusion is None else asyncio.get_running_loop().create_task(
        _watch_mocap(flight), name="swarmcap-mocap-health")
    console = None
    view = None
    if not headless:
        from web.view import LiveView

        view = LiveView(flight, host=view_host, port=view_port,
                        allow_remote_control=allow_remote_control)
        url = view.start()
        note = "" if view.controls_enabled else " (controls disabled: --allow-remote-control)"
        print(f"web view: open {url}{note}", file=sys.stdout if log else sys.stderr,
              flush=True)
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    with contextlib.suppress(NotImplementedError, RuntimeError):
        loop.add_signal_handler(signal.SIGINT, task.cancel)
    try:
        problems = await flight.wait_preflight()
        if problems:
            table = "\n".join(f"  {name:<12} {what}" for name, what in problems)
            raise RuntimeError(f"pre-flight checks failed:\n{table}")
        console = None if headless else _operator_console(flight, loop)
        if wait_start and not headless:
            flight.event("operator", "pre-flight passed: start in the web view, or type s")
            await flight.wait_start()
        else:
            await flight.start()
        await flight.takeoff()
        await flight.start_offboard()
        await flight.control(duration, stop_on_capture=stop_on_capture,
                             status_every=0.0 if headless else 2.0)
        if flight.mode == "returning":
            await flight.wait_disarmed(120.0)
        elif flight.mode != "killed":
            await flight.land_and_wait()
    except asyncio.CancelledError:
        flight.event("operator", "Ctrl-C: landing all")
        await flight.land_and_wait()
    finally:
        if not headless and console is not None:
            console()
        if view is not None:
            view.stop()
            print(f"web view: {view.stats()}", file=sys.stderr, flush=True)
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.remove_signal_handler(signal.SIGINT)
        if watch is not None:
            watch.cancel()
        if fusion is not None:  # before the recorder and the links it feeds
            fusion.stop()
        if recorder is not None:
            flight.recorder = None
            rec = recorder.close()
            if rec["error"]:
                print(f"recording: {rec['error']}", file=sys.stderr, flush=True)
        for v in links.values():
            v.close()
        mavsdk.destroy()
    summary = flight.summary()
    if recorder is not None:
        summary.update({"recording": rec["path"], "recording_bytes": rec["bytes"],
                        "recording_tick_cost_p50_ms": rec["tick_cost_p50_ms"],
                        "recording_tick_cost_p99_ms": rec["tick_cost_p99_ms"]})
    return summary


HELP = ("operator: s = start, h = hold all, r = resume, l = land all, t = return all, "
        "k = kill all (asks to confirm), Ctrl-C = land all and exit")


def _operator_console(flight: Flight, loop: asyncio.AbstractEventLoop):
    """Operator commands typed on stdin, one letter a line; returns the remover."""
    if not sys.stdin or not sys.stdin.isatty():
        return None
    print(HELP)
    armed_kill = [False]

    def on_line() -> None:
        word = sys.stdin.readline().strip().lower()
        if armed_kill[0]:
            armed_kill[0] = False
            if word == "yes":
                loop.create_task(flight.kill_all(confirm=True))
            else:
                print("kill cancelled")
            return
        actions = {"s": flight.start, "h": flight.hold_all, "r": flight.resume,
                   "l": flight.land_all, "t": flight.return_all}
        if word in actions:
            loop.create_task(actions[word]())
        elif word == "k":
            armed_kill[0] = True
            print("KILL ALL: motors stop and the vehicles fall. Type yes to confirm.")
        elif word:
            print(HELP)

    loop.add_reader(sys.stdin.fileno(), on_line)
    return lambda: loop.remove_reader(sys.stdin.fileno())


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--pursuers", type=int, default=4, help="capture vehicles (default 4)")
    p.add_argument("--mocap", action="store_true",
                   help="the simulated motion capture as every vehicle's position source "
                        "(EKF2 vision, GPS off) and the target seen through it")
    _common(p)


def add_fly_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="ground-station configuration (TOML)")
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
                   help="enable the web view's controls when bound to a non-loopback host")
    p.add_argument("--record", metavar="FILE.mcap", default=None,
                   help="record the flight to this MCAP file (default: "
                        "recordings/<sim|flight>-<date>-<time>.mcap)")
    p.add_argument("--no-record", action="store_true", help="do not record the flight")
    p.add_argument("--set-params", action="store_true",
                   help="with mocap: write the EKF2 parameters a mocap flight needs where "
                        "pre-flight finds them different (EKF2_EV_CTRL, EKF2_HGT_REF, "
                        "EKF2_GPS_CTRL, EKF2_EV_DELAY)")


def _fly_options(args: argparse.Namespace, kind: str) -> dict:
    from gcs.record import default_path

    record = None if args.no_record else (args.record or default_path(kind=kind))
    return {"exclude": tuple(args.exclude), "view_host": args.host, "view_port": args.port,
            "allow_remote_control": args.allow_remote_control, "record": record,
            "command": " ".join(["swarmcap"] + sys.argv[1:]), "set_params": args.set_params}


def _report(summary: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps({k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                          for k, v in summary.items()}, indent=2))
        return
    print("\nflight summary")
    for k, v in summary.items():
        if k != "events":
            print(f"  {k:<28} {v}")


def main_sim(args: argparse.Namespace) -> int:
    from sitl.swarm import SimSwarm

    if not 1 <= args.pursuers <= 16:
        print(f"swarmcap sim: --pursuers {args.pursuers}: must be in 1..16", file=sys.stderr)
        return 2
    cfg, specs = sim_layout(args.pursuers, mocap=args.mocap)
    log = None if args.json else print
    try:
        with SimSwarm(specs) as swarm:
            source = sim_mocap(cfg, swarm) if args.mocap else None
            summary = asyncio.run(fly(cfg, args.duration, args.headless, log=log,
                                      **_fly_options(args, "sim"), mocap_source=source))
    except (OSError, LinkError, RuntimeError) as e:
        print(f"swarmcap sim: {e}", file=sys.stderr)
        return 1
    _report(summary, args.json)
    return 0


def main_fly(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
    except ConfigError as e:
        print(f"swarmcap fly: {e}", file=sys.stderr)
        return 2
    log = None if args.json else print
    try:
        summary = asyncio.run(fly(cfg, args.duration, args.headless, log=log,
                                  **_fly_options(args, "flight"), wait_start=True,
                                  config_text=Path(args.config).read_text()))
    except (LinkError, RuntimeError) as e:
        print(f"swarmcap fly: {e}", file=sys.stderr)
        return 1
    _report(summary, args.json)
    return 0
