"""Flying the capture mission: pre-flight, take-off, offboard, the control loop, safety.

The loop ticks on a fixed-rate schedule (`gcs.timing`) at the mission's dt: it reads the
latest telemetry (world frame), drops capture vehicles whose link went silent for
`link_timeout` (the mission re-assigns the rest; PX4's own failsafe handles the vehicle),
runs the one mission step (`mission.step.Mission`, as the simulator does), and sends each
capture vehicle its velocity setpoint; a target we fly gets its strategy's command.

MAVSDK re-sends the last offboard setpoint by itself, so a stalled loop would fly the
vehicles on at their last velocity: a watchdog thread, outside the event loop, commands
hold on every vehicle when no tick has started for `watchdog_timeout`.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from mavsdk.plugins.telemetry import FlightMode

from gcs.config import GcsConfig
from gcs.link import VehicleLink
from gcs.timing import LoopStats, Schedule
from mission.capture import PHASE_NAMES
from mission.evader import evader_command, target_kernel, waypoint_array
from mission.step import Mission, StepOutput


@dataclass
class Event:
    t: float  # s since the flight object was made (monotonic)
    kind: str  # "operator", "link", "safety", "phase", "fault"
    text: str


@dataclass
class FlightState:
    """What the view and the summary read: the last tick's world state and decisions."""

    t: float = 0.0
    positions: np.ndarray | None = None
    velocities: np.ndarray | None = None
    target: np.ndarray | None = None
    target_velocity: np.ndarray | None = None
    out: StepOutput | None = None
    active: np.ndarray | None = None
    min_separation: float = math.inf  # the whole flight's
    min_sep_tick: float = math.inf  # this tick's closest pair (capture UAVs and target)
    captured: bool = False
    capture_time: float = math.nan
    events: list[Event] = field(default_factory=list)


class Flight:
    """The mission over MAVSDK links for one configuration."""

    def __init__(self, cfg: GcsConfig, links: dict[str, VehicleLink], log=print) -> None:
        self.cfg = cfg
        self.links = links
        self.captures = [links[v.name] for v in cfg.captures]
        self.target = links.get(cfg.target.name)  # None: mocap only (gcs.mocap.attach_mocap)
        self.fly_target = cfg.target.target_mode == "fly"
        self.mission = Mission(cfg.mission, len(self.captures))
        self.stats = LoopStats(cfg.mission.dt)
        self.state = FlightState()
        self.mode = "idle"  # idle, flying, holding, landing, returning, killed
        self.excluded: set[str] = set()
        self.faulted: set[str] = set()  # out of the mission after a fault (mocap lost)
        self.mocap = None  # a gcs.mocap.MocapFusion, from gcs.mocap.attach_mocap
        self.filtered = 0  # pair corrections of the separation filter, whole flight
        self.log = log
        self._t0 = time.monotonic()
        self._schedule: Schedule | None = None
        self._stall = 0.0
        self._watchdog: threading.Thread | None = None
        self._stop_watchdog = threading.Event()
        self._kp = cfg.mission.kernel()
        self._tk = target_kernel(cfg.mission.target)
        self._wp = waypoint_array(cfg.mission.target)
        self._tstate = np.array([cfg.mission.target.heading, 0.0])
        self._tcmd = np.zeros(3)
        self._go = asyncio.Event()
        self.recorder = None  # a gcs.record.Recorder, when the flight is recorded
        self.in_control = False  # the control loop runs (it then checks the mocap's health)
        self._filter_window, self._filter_since = 0, 0.0
        self._warm_up()

    def _warm_up(self) -> None:
        """Load the compiled step and strategy before the loop, so tick 0 is on time."""
        n = len(self.captures)
        pos = np.stack([np.arange(n, dtype=float) * 3, np.zeros(n), np.full(n, 3.0)], 1)
        out = self.mission.step(0.0, pos, np.zeros((n, 3)), np.array([0.0, 9, 3]), np.zeros(3))
        evader_command(self._kp, self._tk, np.array([0.0, 9, 3]), np.zeros(3), pos,
                       np.zeros((n, 3)), np.ones(n, bool), self._wp, self._tstate.copy(),
                       self._tcmd)
        self.mission.reset()
        del out

    # -- bookkeeping -----------------------------------------------------------------------

    def event(self, kind: str, text: str, quiet: bool = False) -> None:
        """Log (unless quiet), keep and record an event."""
        e = Event(time.monotonic() - self._t0, kind, text)
        self.state.events.append(e)
        if self.recorder is not None:
            self.recorder.event(e)
        if self.log and not quiet:
            self.log(f"[{e.t:7.2f} s] {kind}: {text}")

    def _note_changes(self, t: float, out: StepOutput) -> None:
        """Events for what changed this tick: phases, geofence holds, and (quietly, every
        2 s at most) the separation filter's corrections."""
        prev = self.state.out
        if prev is not None:
            for i in np.flatnonzero(prev.phase != out.phase):
                self.event("phase", f"{self.captures[i].name}: {PHASE_NAMES[prev.phase[i]]} "
                           f"-> {PHASE_NAMES[out.phase[i]]}", quiet=True)
            if out.fenced and not prev.fenced:
                self.event("safety", f"geofence holds {out.fenced} vehicle(s) at the fence")
        self._filter_window += out.filtered
        if self._filter_window and t - self._filter_since >= 2.0:
            self.event("safety", f"separation filter corrected {self._filter_window} pair "
                       f"commands in {t - self._filter_since:.1f} s", quiet=True)
            self._filter_window, self._filter_since = 0, t
        elif not self._filter_window:
            self._filter_since = t

    def _flown(self, faulted: bool = True) -> list[VehicleLink]:
        """The vehicles we fly; without those a fault took out of the mission (a lost
        mocap body: landing) unless `faulted`, so only land and kill reach them."""
        out = [c for c in self.captures if c.name not in self.excluded]
        out += [self.target] if self.fly_target else []
        return out if faulted else [v for v in out if v.name not in self.faulted]

    # -- pre-flight ------------------------------------------------------------------------

    def preflight(self) -> list[tuple[str, str]]:
        """(vehicle, problem) for every check that fails; empty when all may fly."""
        problems = []
        low = self.cfg.safety.low_battery
        for link in self._flown():
            if not link.connected():
                problems.append((link.name, "not connected"))
                continue
            if not link.local_ok:
                problems.append((link.name, "local position not ok"))
            if not link.armable:
                problems.append((link.name, "not armable"))
            if not (link.battery >= low):
                problems.append((link.name, f"battery {link.battery:.0%} below {low:.0%}"))
            if link.age() > 1.0:
                problems.append((link.name, f"no position for {link.age():.1f} s"))
            if not np.isfinite(link.origin).all():
                problems.append((link.name, "origin from home: no home position yet"))
        if self.mocap is not None:  # every flown body and the target's seen; EKF2's params
            seen = [v.name for v in self._flown()] + [self.cfg.target.name]
            problems += self.mocap.preflight(dict.fromkeys(seen))
        return problems

    async def wait_preflight(self, timeout: float = 20.0) -> list[tuple[str, str]]:
        deadline = time.monotonic() + timeout
        if self.mocap is not None:  # EKF2's vision settings, written with --set-params
            await self.mocap.check_params(self.links, [v.name for v in self._flown()],
                                          write=self.mocap.set_params)
        while (problems := self.preflight()) and time.monotonic() < deadline:
            await asyncio.sleep(0.2)
        return problems

    # -- take-off and offboard --------------------------------------------------------------

    async def takeoff(self, timeout: float = 30.0) -> None:
        """Arm and take off every flown vehicle to the configured altitude (world z)."""
        alt = self.cfg.safety.takeoff_altitude

        async def one(link: VehicleLink) -> None:
            await link.action.set_takeoff_altitude(float(alt - link.origin[2]))
            await _retry(link.action.arm)
            await _retry(link.action.takeoff)

        await asyncio.gather(*(one(v) for v in self._flown()))
        self.event("operator", f"take-off of {len(self._flown())} vehicles to {alt:g} m")
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(v.position[2] > alt - 0.4 for v in self._flown()):
                return
            await asyncio.sleep(0.1)
        low = [v.name for v in self._flown() if v.position[2] <= alt - 0.4]
        raise RuntimeError(f"take-off: not at {alt:g} m after {timeout:g} s: {', '.join(low)}")

    async def start_offboard(self) -> None:
        """Prime zero setpoints (PX4 refuses offboard without a recent one), then start."""
        for _ in range(10):
            for v in self._flown(faulted=False):
                v.send_velocity(np.zeros(3))
            await asyncio.sleep(0.05)
        await asyncio.gather(*(_retry(v.start_offboard) for v in self._flown(faulted=False)))
        self.mode = "flying"
        self.event("operator", "offboard started")

    # -- the control loop --------------------------------------------------------------------

    def _tick(self, t: float, now: float) -> None:
        n = len(self.captures)
        pos = np.empty((n, 3))
        vel = np.empty((n, 3))
        active = np.ones(n, bool)
        oldest = 0.0
        if self.mocap is not None:  # health events; a lost body's vehicle joins faulted
            self.mocap.tick(self, now)
        for i, c in enumerate(self.captures):
            age = c.age(now)
            pos[i], vel[i] = c.position, c.velocity
            lost = (c.name in self.excluded or c.name in self.faulted
                    or age > self.cfg.safety.link_timeout
                    or not c.connected() or not np.isfinite(pos[i]).all())
            if lost:
                active[i] = False
                pos[i] = np.nan_to_num(pos[i])
                vel[i] = 0.0
            else:
                oldest = max(oldest, age)
        if self.state.active is not None:
            for i in np.flatnonzero(self.state.active & ~active):
                why = ("mocap lost" if self.captures[i].name in self.faulted
                       else f"silent {self.captures[i].age(now):.2f} s")
                self.event("link", f"{self.captures[i].name} left the mission ({why}); "
                           "re-assigning")
            for i in np.flatnonzero(~self.state.active & active):
                self.event("link", f"{self.captures[i].name} is back")
        known = True
        tracked = self.mocap is not None and self.mocap.target_body is not None
        est = self.mocap.target_estimate(now) if tracked else None
        if est is not None:  # the target filter's, from mocap
            tpos, tvel = est[0], est[1]
            known = self.mocap.state_of(self.mocap.target_body, now) != "lost"
        elif tracked:  # not seen yet: the UAVs hover (search) until it is
            tpos = self.state.target if self.state.target is not None else np.zeros(3)
            tvel, known = np.zeros(3), False
        else:
            tpos, tvel = self.target.position, self.target.velocity
        oldest = max(oldest, self.target.age(now))
        self.stats.telemetry_age.append(oldest)
        out = self.mission.step(t, pos, vel, tpos, tvel, active=active, target_known=known)
        if self.mode == "flying":
            for i, c in enumerate(self.captures):
                if active[i]:
                    c.send_velocity(out.commands[i])
            if self.fly_target and self.target.name not in self.faulted:
                evader_command(self._kp, self._tk, tpos, tvel, pos, vel, active, self._wp,
                               self._tstate, self._tcmd)
                self.target.send_velocity(self._tcmd)
        s = self.state
        allp = np.vstack([pos[active], tpos])
        if len(allp) > 1:
            d = np.linalg.norm(allp[:, None] - allp[None], axis=2)
            s.min_sep_tick = float(d[np.triu_indices(len(allp), 1)].min())
            s.min_separation = min(s.min_separation, s.min_sep_tick)
        if out.captured and not s.captured:
            s.captured, s.capture_time = True, out.capture_time
            self.event("phase", f"target captured at {out.capture_time:.2f} s")
        self.filtered += out.filtered
        self._note_changes(t, out)
        s.t, s.positions, s.velocities, s.target, s.target_velocity = t, pos, vel, tpos, tvel
        s.out, s.active = out, active

    def status_line(self) -> str:
        s = self.state
        if s.out is None:
            return "no tick yet"
        ph = ", ".join(f"{c.name} {PHASE_NAMES[p]}" for c, p in zip(self.captures, s.out.phase,
                                                                     strict=True))
        cap = f"captured at {s.capture_time:.1f} s" if s.captured else "not captured"
        return f"t {s.t:6.1f} s  {self.mode}  {cap}  [{ph}]"

    async def control(self, duration: float | None = None, stop_on_capture: bool = False,
                      status_every: float = 0.0):
        """The ~33 Hz loop until `duration` s (or capture, or a landing command); with
        status_every > 0, a status line to the log that often."""
        period = self.cfg.mission.dt
        every = max(1, round(status_every / period)) if status_every > 0 else 0
        self._schedule = Schedule(period, self.stats)
        self._start_watchdog()
        t_start = time.monotonic()
        self.in_control = True
        try:
            async for k in self._schedule:
                t0 = time.monotonic()
                t = k * period
                if self._stall:
                    time.sleep(self._stall)  # fault injection: a blocked event loop
                    self._stall = 0.0
                self._tick(t, t0)
                self.stats.compute.append(time.monotonic() - t0)
                if self.recorder is not None:
                    self.recorder.tick(t0)
                if every and k % every == 0 and self.log:
                    self.log(self.status_line())
                if duration is not None and time.monotonic() - t_start >= duration:
                    break
                if stop_on_capture and self.state.captured:
                    break
                if self.mode in ("landing", "returning", "killed"):
                    break
        finally:
            self.in_control = False
            self._stop_watchdog.set()

    # -- safety: the watchdog ------------------------------------------------------------------

    def inject_stall(self, seconds: float) -> None:
        """Block the event loop for `seconds` at the next tick (tests, demos)."""
        self._stall = seconds

    def _start_watchdog(self) -> None:
        self._stop_watchdog.clear()
        timeout = self.cfg.safety.watchdog_timeout

        def hold(v: VehicleLink, tries: dict[str, float]) -> None:
            tries[v.name] = time.monotonic()
            try:
                v.hold_now()
            except Exception as e:  # noqa: BLE001 (keep holding the others)
                self.event("safety", f"{v.name}: hold failed ({e}); retrying")

        def watch() -> None:
            tries: dict[str, float] = {}  # vehicles the watchdog holds: last attempt
            while not self._stop_watchdog.wait(timeout / 4):
                sched = self._schedule
                if sched is None:
                    continue
                if self.mode == "flying":
                    tries.clear()
                    stale = time.monotonic() - sched.last_tick
                    if stale > timeout:
                        self.mode = "holding"
                        self.event("safety",
                                   f"control loop stalled {stale:.2f} s: watchdog holds all")
                        for v in self._flown(faulted=False):
                            hold(v, tries)
                elif self.mode == "holding":
                    # Until each is seen out of offboard: a refused or lost hold is repeated.
                    for v in self._flown(faulted=False):
                        if (v.name in tries and v.flight_mode == FlightMode.OFFBOARD
                                and time.monotonic() - tries[v.name] > 1.5):
                            hold(v, tries)

        self._watchdog = threading.Thread(target=watch, name="swarmcap-watchdog", daemon=True)
        self._watchdog.start()

    # -- operator commands ---------------------------------------------------------------------

    async def start(self) -> None:
        """The operator's go: take-off may begin (see `wait_start`)."""
        if not self._go.is_set():
            self.event("operator", "start")
        self._go.set()

    async def wait_start(self) -> None:
        await self._go.wait()

    async def _all(self, mode: str, text: str, action: str) -> None:
        """One operator command to every vehicle we fly, retried, failures not blocking."""
        self.mode = mode
        self.event("operator", text)
        flown = self._flown(faulted=action == "land")  # hold / return: not the faulted
        await asyncio.gather(*(_retry(getattr(v.action, action)) for v in flown),
                             return_exceptions=True)

    async def hold_all(self) -> None:
        await self._all("holding", "hold all", "hold")

    async def resume(self) -> None:
        self.event("operator", "resume")
        await self.start_offboard()

    async def land_all(self) -> None:
        await self._all("landing", "land all", "land")

    async def return_all(self) -> None:
        await self._all("returning", "return all", "return_to_launch")

    async def kill_all(self, confirm: bool = False) -> None:
        """Motors off on every vehicle: they fall. Refused without confirm=True."""
        if not confirm:
            raise PermissionError("kill all needs confirmation (confirm=True)")
        self.mode = "killed"
        self.event("operator", "KILL ALL")
        await asyncio.gather(*(v.action.kill() for v in self._flown()), return_exceptions=True)

    async def wait_disarmed(self, timeout: float = 60.0) -> bool:
        """True once every vehicle we fly and still hear from is disarmed (a silent one is
        PX4's failsafe's to bring down, and is named in the events)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            silent = [v for v in self._flown() if v.age() > self.cfg.safety.link_timeout]
            if not any(v.armed for v in self._flown() if v not in silent):
                for v in silent:
                    self.event("link", f"{v.name} silent: left to its own failsafe")
                return True
            await asyncio.sleep(0.2)
        return False

    async def land_and_wait(self, timeout: float = 60.0) -> bool:
        await self.land_all()
        ok = await self.wait_disarmed(timeout)
        self.event("operator", "all disarmed" if ok else f"not all disarmed after {timeout:g} s")
        return ok

    # -- results ---------------------------------------------------------------------------

    def modes(self) -> dict[str, str]:
        return {v.name: FlightMode(v.flight_mode).name for v in self.links.values()}

    def summary(self) -> dict[str, Any]:
        s = self.stats.summary()
        return {
            "captured": self.state.captured,
            "capture_time_s": self.state.capture_time if self.state.captured else None,
            "min_separation_m": self.state.min_separation,
            "loop_p99_jitter_ms": s["loop_p99_jitter_ms"],
            "loop_max_jitter_ms": s["loop_max_jitter_ms"],
            "overruns": s["overruns"],
            "vehicles": len(self.links),
            "ticks": s["ticks"],
            "telemetry_age_p99_ms": s["telemetry_age_p99_ms"],
            "compute_median_ms": s["compute_median_ms"],
            "compute_p99_ms": s["compute_p99_ms"],
            "safety_filter_corrections": self.filtered,
            **({} if self.mocap is None else {"faulted": sorted(self.faulted),
                                              **self.mocap.summary()}),
            "events": [f"{e.t:.2f} {e.kind}: {e.text}" for e in self.state.events],
        }


async def _retry(call, attempts: int = 3, delay: float = 0.3):
    """A MAVSDK command retried on failure (lossy links, PX4's mode-change latency)."""
    for i in range(attempts):
        try:
            return await call()
        except Exception:  # noqa: BLE001 (MAVSDK's per-plugin error types)
            if i == attempts - 1:
                raise
            await asyncio.sleep(delay)
