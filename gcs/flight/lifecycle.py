"""A flight from pre-flight to every vehicle's outcome: the stages and the safe ending.

    pre-flight -> (the operator's start) -> arm -> take-off -> offboard -> mission
        -> landing -> done

`Flight.run()` goes through the stages. Whatever ends one (an exception, a timeout, a
refused or unanswered command, the operator, a signal) moves every airborne vehicle to
the safe ending: each is told to land; one that refuses keeps getting zero-velocity
setpoints while land is retried, then hold; one that refuses both is handed to its own
offboard-loss failsafe (pre-flight checked it is Land, Return or Hold) by stopping its
setpoints, and watched down. Each vehicle's outcome (gcs.flight.outcome) says how it ended. The
watchdog (gcs.flight.watchdog) guards every stage in which MAVSDK streams a setpoint.
Take-off is judged as PX4 judges it: in the air, PX4's Takeoff done (it switched to
Hold), and the altitude above home (where it armed) within 0.8 m of the target.

Long because the stages and the safe ending are one sequence whose every step can fail
and must fall through to the same ending; splitting it would scatter that.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Awaitable, Callable
from typing import Any

import numpy as np

from gcs.config import GcsConfig
from gcs.flight.control import Control, LinkTarget
from gcs.flight.link import CommandError
from gcs.flight.metrics import FlightMetrics
from gcs.flight.modes import AIRBORNE, Mode, ModeMachine
from gcs.flight.outcome import VehicleOutcome, classify
from gcs.flight.px4params import check_vehicles, failsafe_rules
from gcs.flight.streams import stream_rates
from gcs.flight.tick import Event, Observer
from gcs.flight.timing import LoopStats, Schedule
from gcs.flight.watchdog import Watchdog
from mission.capture import PHASE_NAMES

__all__ = ["Aborted", "Flight", "FlightError"]

TAKEOFF_TOLERANCE = 0.8  # m: PX4's NAV_MC_ALT_RAD, its take-off acceptance
LAND_TRIES, HOLD_TRIES = 3, 2
MODE_SEEN = 3.0  # s for a commanded mode to show in the heartbeat (PX4: 1 Hz)
HEARTBEAT = 0.05  # s: the watchdog's beat outside the control loop
PRIME = 0.5  # s of zero setpoints before offboard (PX4 wants a recent one)
STATUS_EVERY = 0.1  # s between status publications outside the control loop
STARVED_WINDOW = 2.0  # s: flight.starved_overruns ticks missed within it: hold all


class FlightError(RuntimeError):
    """A stage failed; the message says which vehicle and why."""


class Aborted(Exception):
    """The flight was stopped (operator, signal): go to the safe ending."""


class Flight:
    """The mission over the links of one configuration (see the module doc)."""

    def __init__(self, cfg: GcsConfig, links: dict, log: Callable[[str], None] | None = print,
                 target=None) -> None:
        self.cfg = cfg
        self.links = links
        self.captures = [links[v.name] for v in cfg.captures]
        self.target = target if target is not None else links[cfg.target.name]
        self.fly_target = cfg.target.target_mode == "fly" and cfg.target.name in links
        self.log = log
        self.observers: list[Observer] = []
        self.events: list[Event] = []
        self.metrics = FlightMetrics(cfg.mission.dt)
        self.observers.append(self.metrics)
        self.machine = ModeMachine(self._mode_changed)
        self.stats = LoopStats(cfg.mission.dt)
        self.target_source = LinkTarget(self.target, cfg.flight.link_timeout)
        self.control = Control(cfg, self.captures, self.target, self.target_source,
                               self.fly_target, self.event, self._lost)
        self.watchdog = Watchdog(cfg.flight.watchdog_timeout, self._offboard_vehicles,
                                 self._on_stall, self._on_watchdog_error)
        # link processes guard their vehicles on the flight's beats (gcs.flight.hosted)
        hosts = {id(v.host): v.host for v in links.values() if hasattr(v, "host")}
        self.watchdog.relays.extend(h.beat for h in hosts.values())
        self.preflight_checks: list[Callable[[], Awaitable[list[tuple[str, str]]]]] = []
        self.set_params = False  # write PX4's failsafe parameters where they are unsafe
        self.started = False  # the mission ran
        self.failure: str | None = None
        self.outcomes: list[VehicleOutcome] = []
        self.watchdog_hold: float | None = None  # t of a watchdog hold not resumed
        self.starved_holds = 0  # holds for a starved control loop
        self._t0 = time.monotonic()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._go = asyncio.Event()
        self._abort = asyncio.Event()
        self._abort_reason = ""
        self._signals = 0
        self._ending = False  # the safe ending has begun: nothing resumes the mission
        self._took_off: set[str] = set()
        self._home_d: dict[str, float] = {}  # local down where each vehicle armed
        self._notes: dict[str, list[str]] = {v.name: [] for v in self._flown()}
        self._left: set[str] = set()  # out of our reach at the end
        self._landing: dict[str, asyncio.Task] = {}  # a `_land` of one vehicle in flight
        self._tasks: set[asyncio.Task] = set()
        self._failed_observers: set[tuple[int, str]] = set()  # reported once each
        self._in_control = False
        self._px4_mode: dict[str, str] | None = {}
        self.summary_extra: dict[str, Any] = {}  # what others add (the mocap's figures)

    # -- events, observers, state ---------------------------------------------------------------

    def observe(self, observer: Observer) -> None:
        self.observers.append(observer)

    def event(self, kind: str, text: str, quiet: bool = False) -> Event:
        """Log (unless quiet), keep and publish an event."""
        e = Event(time.monotonic() - self._t0, kind, text)
        self.events.append(e)
        self._notify("on_event", e)
        if self.log and not quiet:
            self.log(f"[{e.t:7.2f} s] {kind}: {text}")
        return e

    def _notify(self, method: str, *args) -> None:
        """Every observer's `method`: one that raises (a bug, a full disk) must not stop
        the control loop, the heartbeat or the safe ending; its failure is a fault event,
        once per observer and method."""
        for o in self.observers:
            try:
                getattr(o, method)(*args)
            except Exception as e:  # noqa: BLE001
                key = (id(o), method)
                if key not in self._failed_observers:
                    self._failed_observers.add(key)
                    self.event("fault", f"{type(o).__name__}.{method} failed ({e!r}); the "
                               "flight goes on (further failures not reported)")

    @property
    def mode(self) -> Mode:
        return self.machine.mode

    def _mode_changed(self, old: Mode, new: Mode) -> None:
        self.event("mode", f"{old} -> {new}", quiet=True)

    def _flown(self, faulted: bool = True) -> list:
        """The vehicles we fly; without those a fault took out of the mission unless
        `faulted` (only land and kill reach those)."""
        out = [c for c in self.captures if c.name not in self.control.excluded]
        out += [self.target] if self.fly_target else []
        return out if faulted else [v for v in out if v.name not in self.control.faulted]

    def use_target_source(self, source) -> None:
        """Where the mission's target comes from (default: the target's link)."""
        self.target_source = source
        self.control.target_source = source

    def view_setup(self):
        """What the web view draws before the first tick (web.messages.ViewSetup)."""
        from web.messages import EDITABLE, ViewSetup

        p = self.control.mission.params.pipeline
        lo, hi = self.cfg.geofence
        return ViewSetup(tuple(c.name for c in self.captures), self.target.name, lo, hi,
                         float(p.r_l), float(p.r_x), self.cfg.mission.dt,
                         {k: float(getattr(p, k)) for k in EDITABLE})

    async def set_pipeline(self, name: str, value: float) -> str | None:
        """The operator's change of one pipeline value: None when applied (from the next
        tick on), else why it was refused (mission.params' message)."""
        from mission.params import ParamError

        try:
            params = self.control.mission.params.replace(pipeline={name: value})
        except ParamError as e:
            return str(e)
        self.control.set_params(params)
        self.event("operator", f"pipeline.{name} = {value:g}")
        return None

    def flown_names(self) -> list[str]:
        return [v.name for v in self._flown()]

    def note(self, name: str, text: str) -> None:
        """What happened to one vehicle, for its outcome."""
        self._notes.setdefault(name, []).append(text)

    def _spawn(self, coro) -> asyncio.Task:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    @property
    def faulted(self) -> dict[str, str]:
        """Vehicles a fault took out of the mission, and why."""
        return dict(self.control.faulted)

    def fault(self, name: str, why: str, action: str = "land", announce: bool = True) -> None:
        """Take one vehicle out of the mission after a fault (a lost mocap body, a low
        battery): it is landed (or held) and the others re-assign."""
        link = self.links.get(name)
        if name in self.control.faulted or link is None:
            return
        self.control.faulted[name] = why
        self.note(name, why)
        if announce:
            self.event("fault", f"{name}: {why}: {action} {name}, out of the mission")
        if self.mode in AIRBORNE:
            self._spawn(self._safe_action(link, action))

    async def _safe_action(self, link, action: str) -> None:
        with contextlib.suppress(Exception):
            link.send_velocity(np.zeros(3))
        try:
            await self._retry(link.hold if action == "hold" else link.land)
        except CommandError as e:
            self.event("fault", f"{link.name}: {action} failed ({e})")

    def _lost(self, link, heard: bool = False) -> None:
        """A vehicle we fly was lost mid-flight: zero its setpoint (MAVSDK would re-send
        its last one) and land it, in case it still hears us. One `heard` (again after a
        silence, or heard but not located; it stays out of the mission) is landed as the
        ending lands a vehicle: PX4 may still be in Offboard, hovering on that zero."""
        if heard and not link.armed:
            self.note(link.name, "out of the mission, heard: disarmed")
            return
        with contextlib.suppress(Exception):
            link.send_velocity(np.zeros(3))
        if heard:  # landed as in the ending: PX4 may be in Offboard still, at zero velocity
            self.note(link.name, "out of the mission, heard: landing it (as in the ending)")
            self._landing[link.name] = self._spawn(self._quiet(self._land(link)))
        else:
            self.note(link.name, "link silent in flight; land sent")
            self._spawn(self._quiet(link.land()))

    @staticmethod
    async def _quiet(coro) -> None:
        with contextlib.suppress(CommandError):
            await coro

    def _stop_all(self, flown) -> None:
        """A zero velocity setpoint to each (MAVSDK repeats the last setpoint at 20 Hz to a
        vehicle that stays in Offboard: a vehicle that does not obey a mode command must
        not go on at its mission speed). A link that cannot take it is named. Not to one
        being landed by its own task (from elsewhere than that task), which may have
        stopped its setpoints for PX4's offboard-loss failsafe: a zero would restart them."""
        for v in flown:
            task = self._landing_task(v)
            if task is not None and task is not asyncio.current_task():
                continue
            try:
                v.send_velocity(np.zeros(3))
            except Exception as e:  # noqa: BLE001 (every other vehicle still gets its zero)
                self.event("fault", f"{v.name}: zero velocity not sent ({e})")

    async def _retry(self, call, attempts: int = 3, delay: float = 0.3):
        """A command retried on failure (lossy links, PX4's mode-change latency)."""
        for i in range(attempts):
            try:
                return await call()
            except CommandError:
                if i == attempts - 1:
                    raise
                await asyncio.sleep(delay)

    # -- the whole flight -----------------------------------------------------------------------

    async def run(self, duration: float | None = None, stop_on_capture: bool = False,
                  wait_start: bool = False, preflight_timeout: float = 20.0,
                  status_every: float = 0.0,
                  mission: Callable[[Flight], Awaitable[None]] | None = None
                  ) -> list[VehicleOutcome]:
        """Every stage, then the safe ending; returns each vehicle's outcome. `mission`:
        what flies once in Offboard instead of the control loop (evaluation episodes,
        gcs.flight.episodes); whatever ends it, the safe ending follows."""
        self._running()
        try:
            problems = await self._stage(self.preflight(preflight_timeout))
            if problems:
                table = "\n".join(f"  {name:<12} {what}" for name, what in problems)
                raise FlightError(f"pre-flight checks failed:\n{table}")
            if wait_start:
                self.event("operator", "pre-flight passed: start in the web view, or type s")
                await self._stage(self._go.wait())
            await self._stage(self.arm())
            await self._stage(self.takeoff())
            await self._stage(self.start_offboard())
            self.started = True
            if mission is not None:
                await self._stage(mission(self))
            else:
                await self.fly(duration, stop_on_capture, status_every)
        except Aborted:
            pass
        except FlightError as e:
            self.failure = str(e)
            self.event("fault", str(e))
        except Exception as e:  # noqa: BLE001 (whatever broke: the safe ending still runs)
            self.failure = f"{type(e).__name__}: {e}"
            self.event("fault", f"unexpected error: {self.failure}")
        try:
            await self.safe_ending()
        finally:
            self.close()
        return self.outcomes

    def _running(self) -> None:
        """The flight's own tasks, once: the heartbeat (watchdog, status)."""
        if self._loop is None:
            self._loop = asyncio.get_running_loop()
            self._beat = self._loop.create_task(self._heartbeat(), name="swarmcap-heartbeat")

    def close(self) -> None:
        """Stop the flight's tasks and the watchdog (after the safe ending)."""
        if self._loop is not None:
            self._beat.cancel()
        self.watchdog.stop()
        for t in list(self._tasks):
            t.cancel()

    async def _stage(self, coro):
        """Run one stage; Aborted if the operator or a signal ends the flight first."""
        if self._abort.is_set():
            coro.close()
            raise Aborted(self._abort_reason)
        task = asyncio.ensure_future(coro)
        stop = asyncio.ensure_future(self._abort.wait())
        try:
            await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stop.cancel()
        if task.done():
            return task.result()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task
        raise Aborted(self._abort_reason)

    def abort(self, reason: str) -> None:
        """End the flight's plan: the current stage stops, the safe ending follows."""
        if not self._abort.is_set():
            self._abort_reason = reason
            self._abort.set()

    def signal(self, name: str) -> None:
        """SIGINT / SIGTERM: land all; a second one reports what is still flying and
        keeps landing, or lands again a landing the operator held (never an exception)."""
        self._signals += 1
        if self._ending and self.mode == Mode.HOLDING:
            # the operator held the landing: a signal lands them again
            self.event("operator", f"{name}: the landing was held: landing all again")
            self._spawn(self.land_all())
            return
        if self._signals == 1:
            self.event("operator", f"{name}: landing all")
            self.machine.to(Mode.LANDING)
            self.abort(name)
            return
        flying = [f"{v.name} ({v.position[2]:.1f} m, {v.flight_mode_name()})"
                  for v in self._flown() if v.armed]
        self.event("operator", f"{name} again: still landing "
                   + (", ".join(flying) if flying else "(nothing armed)")
                   + "; the ground station keeps landing them")

    async def _heartbeat(self) -> None:
        """Outside the control loop (which beats once a tick): beat the watchdog, and
        publish the vehicles' state every STATUS_EVERY s."""
        last = -math.inf
        while True:
            if self._px4_mode is not None:
                try:
                    self._px4_modes()
                except Exception as e:  # noqa: BLE001 (a report must not stop the beat)
                    self._px4_mode = None  # reported once, then off
                    self.event("fault", f"PX4 mode report stopped: {e!r}")
            if not self._in_control:
                self.watchdog.beat()
                now = time.monotonic()
                if now - last >= STATUS_EVERY:
                    last = now
                    try:
                        samples = tuple(v.sample(now) for v in self.captures + [self.target])
                    except Exception as e:  # noqa: BLE001 (the beat above must go on)
                        samples = None
                        if (0, "sample") not in self._failed_observers:
                            self._failed_observers.add((0, "sample"))
                            self.event("fault", f"status sample failed ({e!r})")
                    if samples is not None:
                        self._notify("on_status", str(self.mode), samples)
            await asyncio.sleep(HEARTBEAT)

    def _px4_modes(self) -> None:
        """An event when PX4 itself takes a vehicle out of Offboard in the air (a failsafe:
        setpoint loss, geofence, battery), with what PX4 said about it."""
        for v in self.captures + ([self.target] if self.fly_target else []):
            mode, was = v.flight_mode_name(), self._px4_mode.get(v.name)
            self._px4_mode[v.name] = mode
            if (was == "OFFBOARD" and mode != was and v.armed
                    and self.mode in (Mode.FLYING, Mode.OFFBOARD)):
                why = "; ".join(v.reasons(time.monotonic() - 2.0)[-2:])
                self.event("vehicle", f"{v.name}: PX4 left Offboard for {mode}"
                           + (f" ({why})" if why else ""))

    # -- pre-flight -----------------------------------------------------------------------------

    def problems(self) -> list[tuple[str, str]]:
        """(vehicle, problem) for every telemetry check that fails now."""
        out = []
        low = self.cfg.flight.low_battery
        for v in self._flown():
            if not v.connected():
                out.append((v.name, "not connected"))
                continue
            if not v.local_ok:
                out.append((v.name, "local position not ok"))
            if v.age() > 1.0:
                out.append((v.name, f"no position for {v.age():.1f} s"))
            if not np.isfinite(v.origin).all():
                out.append((v.name, "origin from home: no home position yet"))
            if not v.battery >= low:
                out.append((v.name, f"battery {v.battery:.0%} below {low:.0%}"))
            if v.armed:
                out.append((v.name, "already armed"))
            elif not v.armable:
                why = "; ".join(v.reasons(least="WARNING")[-2:])
                out.append((v.name, "not armable" + (f": PX4 says {why!r}" if why else "")))
        return out

    async def preflight(self, timeout: float = 20.0) -> list[tuple[str, str]]:
        """Wait (up to `timeout`) for every check to pass; [] when all may fly."""
        self._running()
        deadline = time.monotonic() + timeout
        await self._streams()
        while time.monotonic() < deadline:
            if not [p for p in self.problems() if "armable" not in p[1]]:
                break
            await asyncio.sleep(0.2)
        await self._armable_mode()
        if self.cfg.mocap is None:  # with mocap the height is the mocap's, exact
            for v in self._flown():
                v.zero_altitude()
        found = await self._failsafe_params()
        for check in self.preflight_checks:
            found += await check()
        while (problems := self.problems()) and time.monotonic() < deadline:
            await asyncio.sleep(0.2)
        return problems + found

    async def _streams(self) -> None:
        """Ask every linked vehicle for the streams the ground station reads, at their
        rates, and to stop the others (gcs.flight.streams); a refusal is told, not fatal:
        that vehicle streams as it did."""
        f = self.cfg.flight
        rates = stream_rates(f.state_rate, f.attitude_rate, f.quiet_streams)
        links = [v for v in self.links.values() if hasattr(v, "request_streams")]
        refused = await asyncio.gather(*(v.request_streams(rates) for v in links))
        for v, names in zip(links, refused, strict=True):
            if names:
                self.event("link", f"{v.name}: stream rates refused or unanswered for "
                           f"{', '.join(names)} (streamed as before)")

    async def _armable_mode(self) -> None:
        """After a flight PX4 returns to the mode it was last put in that allows arming,
        Offboard, and refuses to arm there without setpoints: put such a vehicle in Hold."""
        stuck = [v for v in self._flown() if not v.armed and v.connected()
                 and v.flight_mode_name() in ("OFFBOARD", "LAND", "RETURN_TO_LAUNCH")]
        for v in stuck:
            self.event("operator", f"{v.name}: in {v.flight_mode_name()} on the ground: "
                       "switching to Hold so it can arm")
            try:
                await self._retry(v.hold)
            except CommandError as e:
                self.event("fault", f"{v.name}: hold refused on the ground ({e})")
        if stuck:
            deadline = time.monotonic() + MODE_SEEN
            while (any(v.flight_mode_name() != "HOLD" for v in stuck)
                   and time.monotonic() < deadline):
                await asyncio.sleep(0.1)

    async def _failsafe_params(self) -> list[tuple[str, str]]:
        lo, hi = self.cfg.geofence
        wrote: list[tuple[str, str, float, float]] = []
        found = await check_vehicles(
            {v.name: v for v in self._flown()},
            lambda link: failsafe_rules(link.position, lo, hi), write=self.set_params,
            wrote=wrote, purpose="this geofence")
        for vehicle, name, old, new in wrote:
            self.event("operator", f"--set-params: {vehicle} {name} {old:g} -> {new:g}")
        hint = "" if self.set_params else "; --set-params writes safe ones"
        return [(m.vehicle, m.text() + hint) for m in found]

    async def start(self) -> None:
        """The operator's go: take-off may begin."""
        if not self._go.is_set():
            self.event("operator", "start")
        self._go.set()

    # -- arm, take-off, offboard ----------------------------------------------------------------

    async def arm(self) -> None:
        self._running()
        self.machine.to(Mode.ARMING)
        flown = self._flown()

        async def one(v) -> None:
            await self._retry(v.arm)
            self._home_d[v.name] = float(v.pos_ned[2])  # PX4 sets home where it arms

        results = await asyncio.gather(*(one(v) for v in flown), return_exceptions=True)
        bad = [(v, r) for v, r in zip(flown, results, strict=True) if isinstance(r, Exception)]
        if bad:
            raise FlightError("arming failed: " + "; ".join(str(r) for _, r in bad))
        self.event("operator", f"armed {len(flown)} vehicles")

    def altitude_above_home(self, v) -> float:
        """m above where the vehicle armed (PX4's home), from its local frame."""
        return self._home_d.get(v.name, math.nan) - float(v.pos_ned[2])

    async def takeoff(self) -> None:
        """Take off every flown vehicle to the configured world altitude."""
        self.machine.to(Mode.TAKEOFF)
        alt = self.cfg.flight.takeoff_altitude
        flown = self._flown()
        rel = {v.name: alt - float(v.position[2]) for v in flown}

        async def one(v) -> None:
            await self._retry(lambda: v.set_takeoff_altitude(max(rel[v.name], 0.5)))
            await self._retry(v.takeoff)
            self._took_off.add(v.name)

        results = await asyncio.gather(*(one(v) for v in flown), return_exceptions=True)
        bad = [r for r in results if isinstance(r, Exception)]
        if bad:
            raise FlightError("take-off refused: " + "; ".join(str(r) for r in bad))
        self.event("operator", f"take-off of {len(flown)} vehicles to {alt:g} m")
        seen_takeoff: set[str] = set()
        deadline = time.monotonic() + self.cfg.flight.takeoff_timeout
        while True:
            pending = []
            for v in flown:
                mode = v.flight_mode_name()
                if mode == "TAKEOFF":
                    seen_takeoff.add(v.name)
                done = (v.in_air and mode != "TAKEOFF" and v.name in seen_takeoff
                        and self.altitude_above_home(v) >= rel[v.name] - TAKEOFF_TOLERANCE)
                if not done:
                    pending.append(v)
            if not pending:
                return
            if time.monotonic() > deadline:
                raise FlightError(
                    f"take-off: not at {alt:g} m after {self.cfg.flight.takeoff_timeout:g} s: "
                    + ", ".join(f"{v.name} {self.altitude_above_home(v):.1f} m above home "
                                f"of {rel[v.name]:.1f}, {v.flight_mode_name()}"
                                + ("" if v.in_air else ", on the ground") for v in pending))
            await asyncio.sleep(0.1)

    async def start_offboard(self) -> None:
        """Prime zero setpoints (PX4 refuses offboard without a recent one), then start;
        the watchdog guards from the first setpoint on."""
        self._running()
        if not self.machine.to(Mode.OFFBOARD):  # held (the operator) during the take-off
            raise FlightError(f"offboard not started: the flight is {self.mode}")
        flown = self._flown(faulted=False)
        self.watchdog.start()
        t_end = time.monotonic() + PRIME
        while time.monotonic() < t_end:
            for v in flown:
                v.send_velocity(np.zeros(3))
            await asyncio.sleep(0.05)
        if self.mode != Mode.OFFBOARD:  # held while priming (the operator, the watchdog)
            raise FlightError(f"offboard not started: the flight is {self.mode}")
        results = await asyncio.gather(*(self._retry(v.start_offboard) for v in flown),
                                       return_exceptions=True)
        bad = [r for r in results if isinstance(r, Exception)]
        if bad:
            raise FlightError("offboard refused: " + "; ".join(str(r) for r in bad))
        self.event("operator", "offboard started")
        if self.mode == Mode.OFFBOARD:  # not if the watchdog held meanwhile: it stays held
            self.machine.to(Mode.FLYING)

    # -- the mission ----------------------------------------------------------------------------

    async def fly(self, duration: float | None = None, stop_on_capture: bool = False,
                  status_every: float = 0.0) -> None:
        """The ~33 Hz loop until `duration` s, capture (if asked), the operator's land,
        return or kill, or an abort. Holding, it keeps observing and sends nothing."""
        period = self.cfg.mission.dt
        every = max(1, round(status_every / period)) if status_every > 0 else 0
        schedule = Schedule(period, self.stats)
        t_start = time.monotonic()
        self._in_control = True
        missed: list[float] = []  # when the loop missed ticks, the last STARVED_WINDOW s
        seen = self.stats.overruns
        try:
            async for k in schedule:
                now = time.monotonic()
                self.watchdog.beat()
                if self.stats.overruns != seen:
                    seen = self.stats.overruns
                    self._starving(missed, now)
                self._check_batteries()
                rec = self.control.tick(
                    k, k * period, now, self.mode, self.mode == Mode.FLYING,
                    (self.stats.lateness[-1], self.stats.overruns))
                self.stats.compute.append(rec.compute)
                self.stats.telemetry_age.append(rec.telemetry_age)
                self._notify("on_tick", rec)
                if every and k % every == 0 and self.log:
                    self.log(self.status_line(rec))
                if (self._abort.is_set()
                        or self.mode not in (Mode.FLYING, Mode.HOLDING)
                        or (duration is not None and time.monotonic() - t_start >= duration)
                        or (stop_on_capture and rec.out.captured)):
                    break
        finally:
            self._in_control = False

    def _starving(self, missed: list[float], now: float) -> None:
        """The loop missed ticks: `starved_overruns` such within STARVED_WINDOW s and it is
        starved (a busy machine): the mission's prediction and the separation filter's
        hold budget no longer hold, so every vehicle is held (PX4's Hold), as the watchdog
        holds a stalled loop. An isolated overrun the filter plans for (mission.step's
        filter_hold)."""
        limit = self.cfg.flight.starved_overruns
        missed.append(now)
        while missed and missed[0] < now - STARVED_WINDOW:
            missed.pop(0)
        if (limit and len(missed) >= limit and self.mode == Mode.FLYING
                and self.machine.to(Mode.HOLDING)):
            self.starved_holds += 1
            missed.clear()
            self.event("safety", f"control loop starved: {limit} ticks missed within "
                       f"{STARVED_WINDOW:g} s: holding every vehicle")
            self.watchdog_hold = time.monotonic() - self._t0
            self._spawn(self._command_all("hold", "hold all (control loop starved)"))

    def _check_batteries(self) -> None:
        limit = self.cfg.flight.battery_land
        for v in self._flown(faulted=False):
            if v.battery < limit and v.armed:
                self.fault(v.name, f"battery {v.battery:.0%} below {limit:.0%}")

    def status_line(self, rec) -> str:
        ph = ", ".join(f"{c} {PHASE_NAMES[p]}" for c, p in zip(rec.captures, rec.out.phase,
                                                               strict=True))
        cap = (f"captured at {self.metrics.capture_time:.1f} s" if self.metrics.captured
               else "not captured")
        return f"t {rec.t:6.1f} s  {self.mode}  {cap}  [{ph}]"

    # -- the watchdog's side --------------------------------------------------------------------

    def _offboard_vehicles(self) -> list:
        return [v for v in self._flown() if v.flight_mode_name() == "OFFBOARD"]

    def _on_stall(self, stale: float) -> None:  # the watchdog thread
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._watchdog_held, stale)

    def _watchdog_held(self, stale: float) -> None:
        if self.mode in (Mode.FLYING, Mode.OFFBOARD):
            self.machine.to(Mode.HOLDING)
            self.watchdog_hold = time.monotonic() - self._t0
        self.event("safety", f"control loop stalled {stale:.2f} s: watchdog holds every "
                   "vehicle in Offboard")

    def _on_watchdog_error(self, name: str, error: Exception) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self.event, "safety",
                                            f"{name}: watchdog hold failed ({error}); retrying")

    # -- operator commands ----------------------------------------------------------------------

    async def _all(self, mode: Mode, text: str, command: str) -> None:
        """One operator command to every vehicle we fly, retried, failures not blocking."""
        if not self.machine.to(mode):
            self.event("operator", f"{text}: refused in mode {self.mode}")
            return
        self.event("operator", text)
        if mode in (Mode.LANDING, Mode.RETURNING, Mode.KILLED):
            self.abort(text)
        await self._command_all(command, text)

    async def _command_all(self, command: str, text: str) -> None:
        """Zero velocity to every vehicle we fly, then `command` to each, retried."""
        flown = self._flown(faulted=command in ("land", "kill"))
        self._stop_all(flown)  # the tick sends nothing from here on
        if command == "kill":
            for v in flown:
                self.note(v.name, "killed by the operator")
        calls = [self._retry(getattr(v, command)) for v in flown]
        for v, r in zip(flown, await asyncio.gather(*calls, return_exceptions=True),
                        strict=True):
            if isinstance(r, Exception):
                self.event("fault", f"{text}: {v.name}: {r}")
                if command == "hold":
                    self.note(v.name, "refused hold: kept in Offboard at zero velocity")

    async def hold_all(self) -> None:
        await self._all(Mode.HOLDING, "hold all", "hold")

    async def resume(self) -> None:
        """Offboard again after a hold in the mission."""
        if self.mode != Mode.HOLDING or not self.started or self._ending:
            self.event("operator", f"resume: refused in mode {self.mode}"
                       + ("" if self.started else " (the mission has not started)")
                       + (" (the flight is ending)" if self._ending else ""))
            return
        self.event("operator", "resume")
        self.watchdog_hold = None
        flown = self._flown(faulted=False)
        for _ in range(10):
            for v in flown:
                v.send_velocity(np.zeros(3))
            await asyncio.sleep(0.05)
        results = await asyncio.gather(*(self._retry(v.start_offboard) for v in flown),
                                       return_exceptions=True)
        for v, r in zip(flown, results, strict=True):
            if isinstance(r, Exception):
                self.event("fault", f"resume: {v.name}: {r}")
        self.machine.to(Mode.FLYING)

    async def land_all(self) -> None:
        await self._all(Mode.LANDING, "land all", "land")

    async def return_all(self) -> None:
        await self._all(Mode.RETURNING, "return all", "return_to_launch")

    async def kill_all(self, confirm: bool = False) -> None:
        """Motors off on every vehicle: they fall. Refused without confirm=True."""
        if not confirm:
            raise PermissionError("kill all needs confirmation (confirm=True)")
        await self._all(Mode.KILLED, "KILL ALL", "kill")

    # -- the safe ending -------------------------------------------------------------------------

    async def safe_ending(self) -> None:
        """Land every vehicle we fly, escalating for any that refuses; then the outcomes."""
        self._running()
        self._ending = True
        if self.mode not in (Mode.LANDING, Mode.RETURNING, Mode.KILLED, Mode.DONE):
            why = self.failure or ("mission over" if self.started else "not started")
            self.machine.to(Mode.LANDING)
            if any(v.armed for v in self._flown()):
                self.event("operator", f"landing all ({why})")
        flown = self._flown()
        if self.mode != Mode.DONE:
            self._stop_all([v for v in flown if v.armed and not self._silent(v)])
        ends = await asyncio.gather(*(self._end(v) for v in flown), return_exceptions=True)
        for v, r in zip(flown, ends, strict=True):
            if isinstance(r, Exception):  # its escalation broke off: say so, hand it over
                self.event("fault", f"{v.name}: safe ending failed ({r!r})")
                self.note(v.name, f"safe ending failed ({type(r).__name__}): setpoints "
                          "stopped, left to PX4's failsafe")
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(v.stop_offboard(), 5.0)
        self.outcomes = [self._outcome(v) for v in flown]
        self.machine.to(Mode.DONE)
        for o in self.outcomes:
            self.event("outcome", o.line(), quiet=True)

    def _silent(self, v) -> bool:
        return v.age() > self.cfg.flight.link_timeout

    def _landing_task(self, v) -> asyncio.Task | None:
        task = self._landing.get(v.name)
        return task if task is not None and not task.done() else None

    async def _end(self, v) -> None:
        timeout = self.cfg.flight.landing_timeout
        if self.mode == Mode.KILLED:
            if await self._until(lambda: not v.armed, 5.0):
                return
            self.note(v.name, "did not stop its motors: landed as any other")
            self.event("safety", f"{v.name} is still armed after KILL ALL: landing it")
        if (task := self._landing_task(v)) is not None:  # one landing at a time
            with contextlib.suppress(Exception):
                await asyncio.wait_for(asyncio.shield(task), 3 * timeout)
        if not v.armed and v.connected():
            return  # disarmed by its heartbeat: also when it sends no position (mocap lost)
        if self._silent(v):
            self._left.add(v.name)
            self.note(v.name, "silent: left to its own failsafe; land sent in case it hears")
            await self._quiet(v.land())
            return
        if not v.armed:
            return
        if not v.in_air:
            with contextlib.suppress(CommandError):
                await v.disarm()
            if await self._until(lambda: not v.armed, 5.0):
                return
            # PX4 refused: it is lifting off (a take-off just sent; PX4 reports the
            # ground until it is up), so it is landed like any vehicle in the air
            self.note(v.name, "refused disarm on the ground (taking off): landing it")
        if self.mode == Mode.RETURNING and v.flight_mode_name() == "RETURN_TO_LAUNCH":
            if await self._until(lambda: not v.armed or self._silent(v), timeout):
                return
        if not await self._land(v):
            return
        if not await self._until(lambda: not v.armed or self._silent(v), timeout):
            self.note(v.name, f"not disarmed {timeout:g} s after landing began")
        if self._silent(v) and v.armed:
            self._left.add(v.name)
            self.note(v.name, "went silent while landing: left to its own failsafe")

    async def _land(self, v) -> bool:
        """Land one vehicle: retried with zero velocity, then hold (and land asked again
        until the landing timeout), then its offboard-loss failsafe. False when it is out
        of our hands or still in the air."""
        if await self._land_tries(v, LAND_TRIES):
            return True
        self.note(v.name, "refused land")
        for _ in range(HOLD_TRIES):
            with contextlib.suppress(CommandError):
                await v.hold()
                if await self._until(lambda: v.flight_mode_name() == "HOLD", MODE_SEEN):
                    self.event("safety", f"{v.name} refused land: holding it, asking again")
                    self.note(v.name, "held")
                    deadline = time.monotonic() + self.cfg.flight.landing_timeout
                    while time.monotonic() < deadline:
                        if await self._land_tries(v, 1, quiet=True):
                            return True
                        await asyncio.sleep(2.0)
                    return False
        self.event("safety", f"{v.name} refuses land and hold: stopping its setpoints, so "
                   "PX4's offboard-loss failsafe (pre-flight: Land, Return or Hold) takes it")
        self.note(v.name, "refused land and hold: handed to PX4's offboard-loss failsafe")
        with contextlib.suppress(CommandError):
            await v.stop_offboard()
        if await self._until(lambda: not v.armed, self.cfg.flight.landing_timeout):
            self.note(v.name, "landed by its failsafe")
            return True
        self._left.add(v.name)
        return False

    async def _land_tries(self, v, tries: int, quiet: bool = False) -> bool:
        """Ask for land up to `tries` times (zero velocity between); True once PX4 shows
        Land (or the vehicle disarmed)."""
        for i in range(tries):
            try:
                await v.land()
                if await self._until(lambda: v.flight_mode_name() == "LAND" or not v.armed,
                                     MODE_SEEN):
                    return True
                why = f"still {v.flight_mode_name()}"
            except CommandError as e:
                why = str(e)
            self._stop_all([v])
            if not quiet:
                self.event("safety", f"{v.name} refuses land (try {i + 1} of {tries}: "
                           f"{why}); zero velocity, retrying")
        return False

    @staticmethod
    async def _until(predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            await asyncio.sleep(0.1)
        return True

    def _outcome(self, v) -> VehicleOutcome:
        notes = self._notes.get(v.name, [])
        # heard: its position recent, or its heartbeat (a PX4 without a position, its mocap
        # body lost, still says whether it is armed)
        known = v.age() <= self.cfg.flight.link_timeout or v.connected()
        return classify(v.name, known=known, armed=v.armed, in_air=v.in_air,
                        took_off=v.name in self._took_off, position=v.position,
                        what="; ".join(notes) or ("flew and landed" if v.name in self._took_off
                                                  else "stayed on the ground"),
                        left=v.name in self._left, killed=self.mode == Mode.KILLED)

    # -- results --------------------------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        s = {**self.metrics.summary(), "vehicles": len(self.links)}
        s["mode"] = str(self.mode)
        s["started"] = self.started
        s["failure"] = self.failure
        s["outcomes"] = [o.as_dict() for o in self.outcomes]
        s["watchdog_holds"] = self.watchdog.stalls
        s["starved_holds"] = self.starved_holds
        s["blind_holds"] = self.control.blind_holds
        s["blind_vehicle_ticks"] = self.control.blind_ticks
        s["watchdog_hold_unresolved"] = (None if self.watchdog_hold is None else
                                         f"held at {self.watchdog_hold:.2f} s, never resumed")
        if self.control.faulted:
            s["faulted"] = sorted(self.control.faulted)
        s.update(self.summary_extra)
        s["events"] = [f"{e.t:.2f} {e.kind}: {e.text}" for e in self.events]
        return s
