"""A flight with everything around it: links, mocap, recorder, web view and signals.

`fly(cfg, FlyOptions(...))` connects to the configuration's vehicles, builds the
`Flight` (gcs.flight.lifecycle) and its observers, runs it, and closes everything in one
place whatever happened (an AsyncExitStack, last opened first closed); it returns the
summary with every vehicle's outcome. SIGINT and SIGTERM land all (a second one reports
and keeps landing). `sim_layout` describes a simulated swarm for `swarmcap sim` and the
tests.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from gcs.config import GcsConfig, MocapConfig, VehicleConfig, arena_for
from gcs.flight.ekf import mocap_rules
from gcs.flight.hosted import close_hosted, connect_hosted
from gcs.flight.lifecycle import Flight
from gcs.flight.px4params import failsafe_rules
from mission.params import from_dict as mission_from_dict
from sitl.ports import PX4_BASE_PORT
from sitl.priority import LOOP_PRIORITY, normal_priority, realtime

__all__ = ["FlyOptions", "SIM_MOCAP", "ViewOptions", "fly", "sim_layout", "sim_mocap"]

# s a thread may hold the GIL while another waits (Python's default 5 ms). Every MAVSDK call
# of the control loop releases it, and MAVSDK's callback threads take it: with 33 vehicles
# each of the loop's sends could wait 5 ms for it back.
SWITCH_INTERVAL = 0.0005
SIM_MOCAP = MocapConfig(system="sim", noise=0.001, latency=0.005)


@dataclass(frozen=True)
class ViewOptions:
    """Where the web view serves, and who may command through it (web.view)."""

    host: str = "127.0.0.1"
    port: int = 8080
    allow_remote_control: bool = False
    token: str | None = None  # None: a new secret for this run


@dataclass(frozen=True)
class FlyOptions:
    """How to fly: how long, with or without the view, recorded where, and the rest."""

    duration: float | None = None  # s of mission; None: until the operator or a signal
    stop_on_capture: bool = False
    view: ViewOptions | None = None  # None: headless
    wait_start: bool = False  # with a view: take-off waits for the operator's start
    exclude: tuple[str, ...] = ()
    record: str | Path | None = None
    config_text: str | None = None
    command: str = ""
    set_params: bool = False  # write PX4's failsafe (and, with mocap, EKF2's) parameters
    status_every: float = 0.0  # s between status lines in the log (0: none)
    preflight_timeout: float = 20.0
    mocap_source: object = field(default=None, compare=False)  # SimMocap for sim --mocap
    # what flies in Offboard instead of the control loop (Flight.run's `mission`)
    mission: object = field(default=None, compare=False)


async def fly(cfg: GcsConfig, opts: FlyOptions = FlyOptions(), log=print) -> dict:
    """The whole flight; returns the summary. Raises RuntimeError (LinkError, ...) when
    it cannot start: nothing was armed then."""
    unknown = [x for x in opts.exclude if x not in {v.name for v in cfg.captures}]
    if unknown:
        raise RuntimeError(f"--exclude {', '.join(unknown)}: not a capture vehicle of the "
                           f"configuration ({', '.join(v.name for v in cfg.captures)})")
    def say(text: str) -> None:
        print(text, file=sys.stdout if log else sys.stderr, flush=True)

    sys.setswitchinterval(SWITCH_INTERVAL)
    started = time.time()

    # MAVSDK in link processes (its callbacks off this interpreter's GIL); one MAVSDK
    # instance per link with mocap, so each vision pose reaches its own vehicle only
    hosts, links = await connect_hosted(cfg, isolated=cfg.mocap is not None)
    rec = None
    async with contextlib.AsyncExitStack() as stack:
        stack.push_async_callback(close_hosted, hosts)
        fusion = _mocap(cfg, opts, links, stack)
        target = None
        if fusion is not None and cfg.target.name not in links:
            from gcs.flight.mocap_io import ObservedTarget

            target = ObservedTarget(fusion, cfg.target)
        flight = Flight(cfg, links, log=log, target=target)
        flight.set_params = opts.set_params
        flight.control.excluded.update(opts.exclude)
        if fusion is not None:
            from gcs.flight.mocap_health import watch

            stack.callback(watch(flight, fusion, opts.set_params).stop)
        if opts.record is not None:
            from gcs.log.recorder import Recorder

            try:
                recorder = Recorder(opts.record, cfg, config_text=opts.config_text,
                                    command=opts.command, log=log)
            except OSError as e:
                raise RuntimeError(f"recording: cannot write {opts.record}: "
                                   f"{e.strerror or e}") from None
            flight.observe(recorder)
            if fusion is not None:
                fusion.on_frame = recorder.mocap
            say(f"recording: {recorder.path}")

            def finish() -> None:
                nonlocal rec
                if fusion is not None:
                    fusion.on_frame = None
                if logs := ulogs(cfg, started):  # PX4 opened them at arming
                    recorder.metadata("ulogs", {k: json.dumps(v) for k, v in logs.items()})
                rec = recorder.close()
                if rec["error"]:
                    print(f"recording: {rec['error']}", file=sys.stderr, flush=True)

            stack.callback(finish)
        if opts.view is not None:
            from web.view import LiveView

            view = LiveView(flight.view_setup(), control=flight, host=opts.view.host,
                            port=opts.view.port,
                            allow_remote_control=opts.view.allow_remote_control,
                            token=opts.view.token)
            url = view.start()
            flight.observe(view)

            def view_stats() -> None:
                stats = view.stats()
                flight.summary_extra.update(stats)
                print(f"web view: {stats}", file=sys.stderr, flush=True)

            stack.callback(view_stats)
            stack.callback(view.stop)
            say(f"web view: open {url}{view.note}")
        _signals(flight, stack)
        if opts.view is not None:
            stack.enter_context(_operator_console(flight))
        # the loop (and the threads it starts from here: the watchdog's) at real-time
        # priority where allowed; the view's and the recorder's stay as they are
        flight.summary_extra["realtime"] = realtime(cfg.flight.realtime, LOOP_PRIORITY)
        if flight.summary_extra["realtime"]:
            stack.callback(normal_priority)
        await flight.run(opts.duration, opts.stop_on_capture,
                         wait_start=opts.wait_start and opts.view is not None,
                         preflight_timeout=opts.preflight_timeout,
                         status_every=opts.status_every, mission=opts.mission)
        if fusion is not None:
            flight.summary_extra.update(fusion.summary())
    summary = flight.summary()
    logs = ulogs(cfg, started)
    if logs:
        summary["ulogs"] = logs
    if rec is not None:
        summary.update({"recording": rec["path"], "recording_bytes": rec["bytes"],
                        "recording_tick_cost_p50_ms": rec["tick_cost_p50_ms"],
                        "recording_tick_cost_p99_ms": rec["tick_cost_p99_ms"]})
    return summary


def ulogs(cfg: GcsConfig, since: float) -> dict[str, list[str]]:
    """Each vehicle's ULogs (in its `ulog_dir`, PX4's log/<date>/*.ulg) written since
    `since` (epoch s): {name: paths}; vehicles without a ulog_dir are left out."""
    out = {}
    for v in cfg.vehicles:
        if v.ulog_dir:
            logs = sorted(Path(v.ulog_dir).glob("*/*.ulg"))
            out[v.name] = [str(p) for p in logs if p.stat().st_mtime >= since]
    return out


def _mocap(cfg: GcsConfig, opts: FlyOptions, links: dict, stack):
    """The mocap path of cfg's [mocap]: poses to every vehicle we fly, started (None
    without [mocap])."""
    if cfg.mocap is None:
        return None
    from gcs.flight.mocap import MocapFusion
    from gcs.flight.mocap_io import open_source

    fusion = MocapFusion.from_config(cfg, open_source(cfg.mocap, sim=opts.mocap_source))
    fusion.attach_links(cfg, links).start()
    stack.callback(fusion.stop)  # before the links it feeds close
    return fusion


def _signals(flight: Flight, stack) -> None:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, flight.signal, sig.name)
            stack.callback(loop.remove_signal_handler, sig)


HELP = ("operator: s = start, h = hold all, r = resume, l = land all, t = return all, "
        "k = kill all (asks to confirm), Ctrl-C = land all and exit")


@contextlib.contextmanager
def _operator_console(flight: Flight):
    """Operator commands typed on stdin, one letter a line (a terminal only)."""
    if not sys.stdin or not sys.stdin.isatty():
        yield
        return
    loop = asyncio.get_running_loop()
    print(HELP)
    armed_kill = [False]
    running: set[asyncio.Task] = set()  # the loop keeps only weak references to tasks

    def done(task: asyncio.Task) -> None:
        running.discard(task)
        if not task.cancelled() and task.exception() is not None:
            e = task.exception()
            print(f"{task.get_name()}: {type(e).__name__}: {e}", flush=True)

    def run(name: str, coro) -> None:
        task = loop.create_task(coro, name=name)
        running.add(task)
        task.add_done_callback(done)

    def on_line() -> None:
        word = sys.stdin.readline().strip().lower()
        if armed_kill[0]:
            armed_kill[0] = False
            if word == "yes":
                run("kill all", flight.kill_all(confirm=True))
            else:
                print("kill cancelled")
            return
        actions = {"s": ("start", flight.start), "h": ("hold all", flight.hold_all),
                   "r": ("resume", flight.resume), "l": ("land all", flight.land_all),
                   "t": ("return all", flight.return_all)}
        if word in actions:
            name, action = actions[word]
            run(name, action())
        elif word == "k":
            armed_kill[0] = True
            print("KILL ALL: motors stop and the vehicles fall. Type yes to confirm.")
        elif word:
            print(HELP)

    loop.add_reader(sys.stdin.fileno(), on_line)
    try:
        yield
    finally:
        loop.remove_reader(sys.stdin.fileno())


# -- simulated swarms -----------------------------------------------------------------------


# A large simulated swarm shares this machine (and, in `swarmcap sim`, one interpreter)
# with the ground station: its vehicles step at 50 Hz and stream what the ground station
# reads at the control rate (PX4 SITL streams more; 33 vehicles at those rates take the
# whole of 2 cores and starve the control loop and MAVSDK's parameter protocol).
LARGE_ABOVE = 9  # vehicles: a larger simulated swarm is "large" (sim: in its own process)
LARGE_SWARM = {"physics_rate": 50.0,
               "rates": {"ATTITUDE": 2.0, "ATTITUDE_QUATERNION": 10.0,
                         "LOCAL_POSITION_NED": 33.0, "GLOBAL_POSITION_INT": 5.0}}


def sim_layout(pursuers: int, base_port: int = PX4_BASE_PORT, host: str = "127.0.0.1",
               ports: list[int] | None = None, mocap: MocapConfig | bool | None = None,
               vision_params: bool = True, failsafe: str = "safe", **spec_kw):
    """(GcsConfig, [VehicleSpec]) of a simulated swarm: capture UAVs spawned in a row on
    the west side of the arena, the target on the east side, 2 m apart, under a geofence
    sized for the swarm. PX4 SITL's ports from `base_port`, or one ground-station port per
    vehicle from `ports` (tests). With `mocap` (True: SIM_MOCAP), the simulated mocap is
    every vehicle's position source and the target's state comes from it; vision_params:
    the vehicles boot with EKF2 set for it (False: as PX4 boots). failsafe "safe": they
    boot with the failsafe parameters pre-flight asks for (gcs.flight.px4params), "px4":
    with PX4's defaults, which pre-flight refuses unless --set-params writes them."""
    from sitl.spec import VehicleSpec

    mocap = SIM_MOCAP if mocap is True else mocap or None
    arena = arena_for(pursuers)
    specs, vehicles = [], []
    n = pursuers + 1
    for i in range(n):
        if i < pursuers:
            spawn = (-7.0, -2.0 * (pursuers - 1) / 2 + 2.0 * i, 0.0)
            name, role = f"c{i + 1}", "capture"
        else:
            spawn, name, role = (6.0, 0.0, 0.0), "target", "target"
        params = dict(spec_kw.get("params", {}))
        if mocap is not None and vision_params:
            params = {**{r.name: r.want for r in mocap_rules(mocap)}, **params}
        if failsafe == "safe":
            params = {**{r.name: r.want for r in failsafe_rules(spawn, arena["lo"],
                                                                  arena["hi"])}, **params}
        kw = {"remote_port": ports[i], "local_port": 0} if ports else {}
        spec = VehicleSpec(instance=i, spawn=spawn, base_port=base_port, host=host,
                           **{"boot_time": 0.5, **(LARGE_SWARM if n > LARGE_ABOVE else {}), **kw,
                              **spec_kw, "params": params})
        specs.append(spec)
        vehicles.append(VehicleConfig(name, role, f"udpin://{host}:{spec.remote}", spec.sysid,
                                      spawn))
    cfg = GcsConfig(tuple(vehicles), mission=mission_from_dict({"arena": arena}),
                    mocap=mocap)
    return cfg, specs


def sim_mocap(cfg: GcsConfig, swarm, **kw):
    """The simulated mocap (sitl.mocap_sim.SimMocap) of `swarm` for cfg's vehicles, with
    cfg.mocap's axes, noise and latency (kw: drop, seed, ...)."""
    from sitl.mocap_sim import SimMocap

    m = cfg.mocap
    return SimMocap(swarm, {v.rigid_body: v.system_id for v in cfg.vehicles if v.linked},
                    **{"rate": m.rate, "axes": m.axes, "noise": m.noise,
                       "latency": m.latency, **kw})

