"""Links to the vehicles over MAVSDK 4: discovery, telemetry, commands with timeouts.

Every vehicle of the configuration is discovered on its URL and matched by system id.
Only MAVSDK's public API is used: a synchronous `mavsdk.Mavsdk`, its `System`s, the
synchronous plugins built from them (Telemetry, Offboard, Action, Mocap) and, for the
parameter protocol, `mavsdk.asyncio.System(system)` with `ParamAsync`. The asyncio
wrappers hold the synchronous objects privately and offer no way to reach them, so the
synchronous side is the owner and the asyncio side is built on it, not the reverse.

- Telemetry arrives on MAVSDK's callback thread and is kept as the latest value with its
  arrival time (monotonic); callbacks only copy (a blocking call in one deadlocks MAVSDK).
- Setpoints go out through the one Offboard plugin of the vehicle (a non-blocking send;
  MAVSDK re-sends the last one at 20 Hz until `stop`, or until the vehicle reports a mode
  other than Offboard). One plugin serves setpoints and start / stop: a second instance
  has no setpoint and its start is refused.
- Commands use the plugins' callback forms (`land_async(cb)`, ...), awaited with a
  timeout of ours: no thread is held, so a vehicle that never answers cannot hang the
  ground station or its shutdown. MAVSDK gives a command up itself after 2 s (four sends
  0.5 s apart). A refusal raises `CommandError` with PX4's last status texts, which carry
  its reason (the MAVLink acknowledgement carries none).
- The link's round trip is measured every PING_EVERY s with MAVLink TIMESYNC (sent and
  read through MavlinkDirect; PX4 answers a request, tc1 = 0, at once): MAVSDK's samples
  carry no time of their own, so a sample's age counts from its callback, and a slow link
  or a callback thread running late would make telemetry older, and commands later, than
  the ground station could otherwise tell.
- Parameters (blocking calls, up to 3 s each) run on the default executor; `close_all`
  waits for calls still in flight before destroying MAVSDK (destroying it under a blocking
  call leaves that thread stuck for ever).

World frame ENU; NED only here, at the vehicle boundary: world = origin + enu(local NED).

Long because every MAVSDK call needs its own wrapper (a timeout of ours, a typed error).
"""

from __future__ import annotations

import asyncio
import collections
import json
import math
import threading
import time
from collections.abc import Callable

import mavsdk
import numpy as np
from mavsdk.asyncio import System as AsyncSystem
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
from mavsdk.plugins.action import Action, ActionResult
from mavsdk.plugins.mavlink_direct import (
    MavlinkDirect,
    MavlinkDirectError,
    MavlinkDirectResult,
    MavlinkMessage,
)
from mavsdk.plugins.offboard import Offboard, OffboardResult, VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode, LandedState, StatusTextType, Telemetry

from gcs.config import GcsConfig, VehicleConfig
from gcs.flight.streams import message_id
from gcs.flight.tick import VehicleSample
from mission.frames import GeoRef, enu_to_ned, ned_to_enu

__all__ = ["CommandError", "LinkError", "LinkReadout", "VehicleLink", "close_all", "connect",
           "connect_isolated", "instance_groups"]

STATUS_KEPT = 8  # status texts kept per vehicle
PING_EVERY = 1.0  # s between TIMESYNC round trips
PINGS_KEPT = 5  # the link delay is the median of the last round trips
PING_FORGET = 5.0  # s after which an unanswered request is dropped
_OK = (ActionResult.SUCCESS, OffboardResult.SUCCESS)
MAV_CMD_SET_MESSAGE_INTERVAL = 511


class LinkError(RuntimeError):
    """Vehicles could not be reached or matched; the message says which."""


class CommandError(RuntimeError):
    """A vehicle refused a command or did not answer in time."""

    def __init__(self, vehicle: str, command: str, result: str, reason: str = "") -> None:
        self.vehicle, self.command, self.result, self.reason = vehicle, command, result, reason
        super().__init__(f"{vehicle}: {command} {result.lower().replace('_', ' ')}"
                         + (f" ({reason})" if reason else ""))


class LinkReadout:
    """What a link knows of its vehicle, read in the world frame: the same whether the
    link's MAVSDK runs in this process (VehicleLink) or in a link process
    (gcs.flight.hosted.HostedLink). Needs pos_ned, vel_ned, t_pv, origin, ground_d,
    attitude, armed, flight_mode, battery, local_ok, landed_state, status, origin_home,
    connected(), link_delay and ping(now)."""

    # -- state in the world frame ---------------------------------------------------------

    @property
    def position(self) -> np.ndarray:
        return self.origin + ned_to_enu(self.pos_ned - (0.0, 0.0, self.ground_d))

    def zero_altitude(self) -> bool:
        """On the ground before a flight: take the local height it reports there as the
        ground's (its origin's height), as PX4 takes home. PX4's local origin sits up to
        about a metre off the ground (the barometer drifts between boot and arming); this
        keeps the world's z the height above the floor. Not for origin "home"."""
        if (self.origin_home or self.armed or self.in_air
                or not np.isfinite(self.pos_ned[2])):
            return False
        self.ground_d = float(self.pos_ned[2])
        return True

    @property
    def velocity(self) -> np.ndarray:
        return ned_to_enu(self.vel_ned)

    @property
    def in_air(self) -> bool:
        return self.landed_state in (LandedState.IN_AIR, LandedState.TAKING_OFF,
                                     LandedState.LANDING)

    def flight_mode_name(self) -> str:
        return self.flight_mode.name

    def age(self, now: float | None = None) -> float:
        """Seconds since the last position-velocity message."""
        return (time.monotonic() if now is None else now) - self.t_pv

    def sample(self, now: float) -> VehicleSample:
        """The latest telemetry as one tick reads it (and a round trip sent when due)."""
        self.ping(now)
        return VehicleSample(
            name=self.name, position=self.position, velocity=self.velocity,
            attitude=self.attitude, position_ned=self.pos_ned, velocity_ned=self.vel_ned,
            origin=self.origin, armed=self.armed, mode=self.flight_mode.name,
            battery=self.battery, connected=self.connected(), age=self.age(now),
            local_ok=self.local_ok, in_air=self.in_air, link_delay=self.link_delay)

    def reasons(self, since: float = -math.inf, least: str = "WARNING") -> list[str]:
        """PX4's status texts since `since` (monotonic) of severity `least` or worse."""
        order = [t.name for t in StatusTextType]
        return [text for t, sev, text in self.status
                if t >= since and order.index(sev) >= order.index(least)]


class VehicleLink(LinkReadout):
    """One vehicle: the latest telemetry in the world frame, and its commands."""

    def __init__(self, cfg: VehicleConfig, system, world=None, timeout: float = 5.0) -> None:
        self.cfg = cfg
        self.name = cfg.name
        self.system = system  # mavsdk.System (synchronous)
        self.timeout = timeout
        # origin "home": the home position, placed in the world by the geodetic reference.
        self._georef = GeoRef(*world) if cfg.origin == "home" and world else None
        self.origin_home = self._georef is not None
        self.origin = np.full(3, np.nan) if self._georef else np.array(cfg.origin, float)
        self.pos_ned = np.full(3, np.nan)
        self.vel_ned = np.zeros(3)
        self.ground_d = 0.0  # local down of the ground it stood on (zero_altitude)
        self.t_pv = -math.inf  # monotonic arrival of the last position-velocity
        self.armed = False
        self.flight_mode = FlightMode.UNKNOWN
        self.battery = math.nan  # fraction 0..1
        self.local_ok = False
        self.armable = False
        self.landed_state = LandedState.UNKNOWN
        self.attitude = np.array([1.0, 0.0, 0.0, 0.0])  # w, x, y, z (NED body)
        self.status: collections.deque[tuple[float, str, str]] = collections.deque(
            maxlen=STATUS_KEPT)  # (monotonic, severity, text)
        self._tel = Telemetry(system)
        self._offboard = Offboard(system)
        self._action = Action(system)
        self._param = ParamAsync(AsyncSystem(system))
        self._pending: set[asyncio.Future] = set()
        self._direct = MavlinkDirect(system)
        # ts1 (monotonic ns) of the requests in flight, and the round trips: shared with
        # MAVSDK's callback thread, under _ping_lock
        self._ping_lock = threading.Lock()
        self._pings: dict[int, None] = {}
        self._rtts: collections.deque[float] = collections.deque(maxlen=PINGS_KEPT)
        self._t_ping = -math.inf
        self._t_first_ping = math.inf
        self._sid = cfg.system_id or system.get_system_id()  # TIMESYNC's target
        self._subscribe()

    def _subscribe(self) -> None:
        t = self._tel

        def pv(d, _):
            p, v = d.position, d.velocity
            self._set_pv(np.array([p.north_m, p.east_m, p.down_m, v.north_m_s, v.east_m_s,
                                   v.down_m_s]), time.monotonic())

        def armed(a, _):
            self.armed = bool(a)

        def mode(m, _):
            self.flight_mode = FlightMode(m)

        def battery(b, _):
            self.battery = float(b.remaining_percent) / 100.0

        def health(h, _):
            self.local_ok = bool(h.is_local_position_ok)
            self.armable = bool(h.is_armable)

        def landed(s, _):
            self.landed_state = LandedState(s)

        def quat(q, _):
            self.attitude = np.array([q.w, q.x, q.y, q.z])

        def status(s, _):
            self.status.append((time.monotonic(), StatusTextType(s.type).name, s.text))

        def home(h, _):
            if self._georef is not None:
                self.origin = self._georef.to_enu(h.latitude_deg, h.longitude_deg,
                                                  h.absolute_altitude_m)

        def timesync(m, _):
            f = json.loads(m.fields_json)
            ts1 = int(f.get("ts1", 0))
            with self._ping_lock:
                if f.get("tc1", 0) != 0 and self._pings.pop(ts1, 0) is None:
                    self._rtts.append((time.monotonic_ns() - ts1) * 1e-9)

        t.subscribe_position_velocity_ned(pv)
        self._direct.subscribe_message("TIMESYNC", timesync)
        t.subscribe_armed(armed)
        t.subscribe_flight_mode(mode)
        t.subscribe_battery(battery)
        t.subscribe_health(health)
        t.subscribe_landed_state(landed)
        t.subscribe_attitude_quaternion(quat)
        t.subscribe_status_text(status)
        if self._georef is not None:
            t.subscribe_home(home)

    def connected(self) -> bool:
        return bool(self.system.is_connected())

    @property
    def link_delay(self) -> float:
        """s, the link's round trip (median of the last PINGS_KEPT; 0 before the first)."""
        with self._ping_lock:
            r = sorted(self._rtts)
        return r[len(r) // 2] if r else 0.0

    def timesync_silent(self, now: float) -> float:
        """s it has been asked for round trips without answering one (0 once it has)."""
        return 0.0 if self._rtts else max(0.0, now - self._t_first_ping)

    def ping(self, now: float) -> None:
        """Send a TIMESYNC request if PING_EVERY s have passed (non-blocking)."""
        if now - self._t_ping < PING_EVERY:
            return
        self._t_ping = now
        self._t_first_ping = min(self._t_first_ping, now)
        ts1 = time.monotonic_ns()
        old = ts1 - int(PING_FORGET * 1e9)
        with self._ping_lock:
            for k in [k for k in self._pings if k < old]:
                del self._pings[k]
            self._pings[ts1] = None
        sid = self._sid
        try:
            self._direct.send_message(MavlinkMessage("TIMESYNC", 0, 0, sid, 1, json.dumps(
                {"tc1": 0, "ts1": ts1, "target_system": sid, "target_component": 1})))
        except (MavlinkDirectError, RuntimeError):  # RuntimeError: the plugin is closed
            with self._ping_lock:
                self._pings.pop(ts1, None)

    def _set_pv(self, pv: np.ndarray, t: float) -> None:
        """A position-velocity sample (NED, m and m/s) that arrived at `t`."""
        self.pos_ned, self.vel_ned, self.t_pv = pv[:3], pv[3:], t

    # -- setpoints (any thread, non-blocking) ---------------------------------------------------

    def send_velocity(self, v_world: np.ndarray, yaw_deg: float = 0.0) -> None:
        """Velocity setpoint (world ENU, m/s)."""
        self.send_velocity_ned(enu_to_ned(v_world), yaw_deg)

    def send_velocity_ned(self, n: np.ndarray, yaw_deg: float = 0.0) -> None:
        """Velocity setpoint (local NED, m/s)."""
        self._offboard.set_velocity_ned(VelocityNedYaw(float(n[0]), float(n[1]),
                                                       float(n[2]), float(yaw_deg)))

    def hold_now(self) -> None:
        """From any thread (the watchdog): stop streaming setpoints and ask for Hold; does
        not wait for the answer."""
        self._offboard.stop_async(lambda *_: None)

    # -- commands (awaited with a timeout; CommandError on refusal) ---------------------------

    async def _run(self, what: str, start: Callable, *args, timeout: float | None = None):
        loop = asyncio.get_running_loop()
        fut = loop.create_future()

        def done(result, *_):
            loop.call_soon_threadsafe(lambda: fut.done() or fut.set_result(result))

        t0 = time.monotonic()
        start(*args, done)
        try:
            result = await asyncio.wait_for(asyncio.shield(fut), timeout or self.timeout)
        except TimeoutError:
            raise CommandError(self.name, what, "TIMEOUT",
                               "; ".join(self.reasons(t0 - 1.0))) from None
        if result not in _OK:
            # PX4's reason follows its refusal as a status text: give it a moment.
            await asyncio.sleep(0.1)
            raise CommandError(self.name, what, result.name, "; ".join(self.reasons(t0 - 1.0)))
        return result

    async def arm(self) -> None:
        await self._run("arm", self._action.arm_async)

    async def disarm(self) -> None:
        await self._run("disarm", self._action.disarm_async)

    async def takeoff(self) -> None:
        await self._run("take-off", self._action.takeoff_async)

    async def set_takeoff_altitude(self, metres: float) -> None:
        await self._run("set take-off altitude", self._action.set_takeoff_altitude_async,
                        float(metres))

    async def land(self) -> None:
        await self._run("land", self._action.land_async)

    async def hold(self) -> None:
        await self._run("hold", self._action.hold_async)

    async def return_to_launch(self) -> None:
        await self._run("return", self._action.return_to_launch_async)

    async def kill(self) -> None:
        await self._run("kill", self._action.kill_async)

    async def start_offboard(self) -> None:
        await self._run("offboard", self._offboard.start_async)

    async def stop_offboard(self) -> None:
        """Stop the setpoint stream (MAVSDK stops re-sending at once) and ask for Hold."""
        await self._run("offboard stop", self._offboard.stop_async)

    async def set_message_rate(self, name: str, hz: float) -> None:
        """Ask the vehicle to stream message `name` at `hz` on this link (0: not at all);
        CommandError when it refuses or does not answer."""
        fields = {"target_system": self._sid, "target_component": 1,
                  "command": MAV_CMD_SET_MESSAGE_INTERVAL, "confirmation": 0,
                  "param1": message_id(name), "param2": 1e6 / hz if hz > 0 else -1.0,
                  "param3": 0, "param4": 0, "param5": 0, "param6": 0, "param7": 0}
        msg = MavlinkMessage("COMMAND_LONG", 0, 0, self._sid, 1, json.dumps(fields))
        loop = asyncio.get_running_loop()
        fut = loop.create_future()

        def done(result, ack, *_):
            loop.call_soon_threadsafe(lambda: fut.done() or fut.set_result((result, ack)))

        self._direct.send_command_async(msg, done)
        try:
            result, ack = await asyncio.wait_for(asyncio.shield(fut), self.timeout)
        except TimeoutError:
            raise CommandError(self.name, f"stream {name}", "TIMEOUT") from None
        code = json.loads(ack.fields_json or "{}").get("result") if ack else None
        if result != MavlinkDirectResult.SUCCESS or code != 0:
            raise CommandError(self.name, f"stream {name}", result.name if code is None
                               else f"MAV_RESULT {code}")

    async def set_global_origin(self, lat: float, lon: float, alt: float) -> None:
        """SET_GPS_GLOBAL_ORIGIN (deg, deg, m AMSL): where EKF2's local origin is on the
        earth. Without GPS (indoors) PX4 has no global position until it is told, and
        refuses Hold, Return and its geofence; PX4 acknowledges nothing (EKF2 logs it)."""
        fields = {"target_system": self._sid, "latitude": round(lat * 1e7),
                  "longitude": round(lon * 1e7), "altitude": round(alt * 1000),
                  "time_usec": 0}
        try:
            self._direct.send_message(MavlinkMessage("SET_GPS_GLOBAL_ORIGIN", 0, 0, self._sid,
                                                     1, json.dumps(fields)))
        except MavlinkDirectError as e:
            raise CommandError(self.name, "set global origin", str(e)) from None

    async def request_streams(self, rates: dict[str, float]) -> list[str]:
        """Each stream of `rates` (gcs.flight.streams) asked for in turn; the names of
        those the vehicle refused or did not answer (it streams them as before). A vehicle
        that does not answer one is not asked the rest (each would wait its timeout)."""
        refused = []
        names = list(rates)
        for k, name in enumerate(names):
            try:
                await self.set_message_rate(name, rates[name])
            except CommandError as e:
                refused.append(name)
                if e.result == "TIMEOUT":
                    return refused + names[k + 1:]
        return refused

    # -- parameters ---------------------------------------------------------------------------

    async def get_param(self, name: str, kind: str) -> float:
        """PX4 parameter `name` of `kind` "int" or "float"; CommandError if unreadable."""
        call = self._param.get_param_int if kind == "int" else self._param.get_param_float
        return float(await self._param_call(f"read {name}", call(name)))

    async def set_param(self, name: str, kind: str, value: float) -> None:
        if kind == "int":
            coro = self._param.set_param_int(name, int(value))
        else:
            coro = self._param.set_param_float(name, float(value))
        await self._param_call(f"write {name}", coro)

    async def _param_call(self, what: str, coro):
        task = asyncio.ensure_future(coro)
        self._pending.add(task)
        task.add_done_callback(self._param_done)
        try:
            return await asyncio.wait_for(asyncio.shield(task), self.timeout)
        except TimeoutError:
            raise CommandError(self.name, what, "TIMEOUT") from None
        except ParamError as e:
            raise CommandError(self.name, what, e.result.name) from None

    def _param_done(self, task: asyncio.Task) -> None:
        """A call we stopped waiting for ends later: its error is ours, already told."""
        self._pending.discard(task)
        if not task.cancelled():
            task.exception()

    async def drain(self, timeout: float = 4.0) -> None:
        """Wait for parameter calls still in flight (MAVSDK ends each within 3 s)."""
        if self._pending:
            await asyncio.wait(set(self._pending), timeout=timeout)

    def mocap_sink(self, mocap_cfg):
        """This vehicle's motion-capture feed (gcs.flight.mocap_io.MavsdkSink)."""
        from gcs.flight.mocap_io import MavsdkSink

        return MavsdkSink(self.system, mocap_cfg)

    def close(self) -> None:
        for p in (self._tel, self._offboard, self._action, self._direct):
            p.destroy()


# -- MAVSDK's console output --------------------------------------------------------------------

_quiet = False
_replaced: list = []  # log callbacks quiet_mavsdk replaced, never freed (see there)
_last_said: dict[str, float] = {}


def _log_filter(level, message, *_) -> bool:
    """True drops the line: debug and info always; a repeated warning or error (a dead
    link makes MAVSDK say "Sending message failed" at every send) at most every 5 s."""
    if level <= mavsdk.LogLevel.INFO:
        return True
    now = time.monotonic()
    if now - _last_said.get(message, -math.inf) < 5.0:
        return True
    _last_said[message] = now
    return False


def quiet_mavsdk() -> None:
    """Keep MAVSDK's console output to what an operator should read.

    Subscribes once per process and keeps whatever callback was there before alive:
    `mavsdk.log_subscribe` drops the previous callback's ctypes trampoline while MAVSDK's
    own threads may be calling it, which crashed a test run (a segfault in
    mavsdk/logging.py's c_callback when a second subscription replaced the first).
    """
    global _quiet
    if not _quiet:
        _replaced.append(getattr(mavsdk.logging, "_log_callback_ref", None))
        mavsdk.log_subscribe(_log_filter)
        _quiet = True


# -- connecting ------------------------------------------------------------------------------


PER_INSTANCE = 8  # vehicles per MAVSDK instance (those sharing a URL stay together)


async def connect(cfg: GcsConfig, timeout: float = 15.0):
    """A MAVSDK ground station with every linked vehicle of `cfg` (a target seen only by
    the mocap has none) discovered by system id: ([mavsdk, ...], {name: VehicleLink});
    LinkError lists the vehicles not found.

    At most PER_INSTANCE vehicles share a MAVSDK instance. Measured with 32 + 1 in one
    instance: its single receive and callback path fell behind (telemetry 200 ms old,
    "Dropping subscription callbacks"), and once a second it stopped sending setpoints to
    every vehicle for ~0.9 s (the vehicles heard only its PINGs), so PX4's offboard-loss
    failsafe landed 20 of them. One instance per vehicle instead runs out of MAVLink
    channels (MAVSDK: "Could not get a MAVLink channel") and crashed at exit."""
    return await _connect(cfg, instance_groups(cfg), timeout)


def instance_groups(cfg: GcsConfig) -> list[list[VehicleConfig]]:
    """The linked vehicles in groups of at most PER_INSTANCE, one MAVSDK instance each;
    vehicles sharing a URL (PX4 SITL's instances from 10 on) stay in one group."""
    groups: list[list[VehicleConfig]] = [[]]
    for vehicles in _by_url(cfg).values():
        if groups[-1] and len(groups[-1]) + len(vehicles) > PER_INSTANCE:
            groups.append([])
        groups[-1].extend(vehicles)
    return groups


def _by_url(cfg: GcsConfig) -> dict[str, list[VehicleConfig]]:
    groups: dict[str, list[VehicleConfig]] = {}
    for v in cfg.linked:
        groups.setdefault(v.url, []).append(v)
    return groups


async def connect_isolated(cfg: GcsConfig, timeout: float = 15.0):
    """`connect` with one MAVSDK instance per URL: ([instances], {name: VehicleLink}).

    MAVSDK sends a message without a target system (VISION_POSITION_ESTIMATE, ODOMETRY:
    MAVLink gives them none) on every connection of its instance, and PX4 fuses a vision
    pose from any sender: with one instance for the swarm every vehicle would fuse every
    vehicle's pose (measured: each simulated vehicle received 4 poses per frame, flew on
    the last one, and drifted metres away). One instance per link keeps each pose on its
    vehicle's link (the configuration refuses mocap vehicles sharing a URL)."""
    return await _connect(cfg, list(_by_url(cfg).values()), timeout)


async def _connect(cfg: GcsConfig, groups: list, timeout: float, cls=None):
    quiet_mavsdk()
    instances, links = [], {}
    world = cfg.world.as_tuple() if cfg.world is not None else None
    try:
        for vehicles in groups:
            m = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(
                mavsdk.ComponentType.GROUND_STATION))
            instances.append(m)
            for url in dict.fromkeys(v.url for v in vehicles):
                try:
                    m.add_any_connection_with_handle(url)
                except mavsdk.MavsdkError as e:  # its ConnectionError: a bad URL, a port taken
                    raise LinkError(f"cannot open {url}: {e}") from None
        want = {v.system_id: (v, m) for vehicles, m in zip(groups, instances, strict=True)
                for v in vehicles}
        deadline = time.monotonic() + timeout
        found: dict[int, object] = {}
        while True:
            for vehicles, m in zip(groups, instances, strict=True):
                ids = {v.system_id for v in vehicles}
                for s in m.get_systems():
                    sid = s.get_system_id()
                    if sid in ids and sid not in found:
                        found[sid] = s
            if set(want) <= set(found) or time.monotonic() > deadline:
                break
            await asyncio.sleep(0.1)
        missing = sorted(set(want) - set(found))
        if missing:
            names = ", ".join(f"{want[i][0].name} (system id {i}, {want[i][0].url})"
                              for i in missing)
            raise LinkError(f"not found within {timeout:g} s: {names}")
        t = cfg.flight.command_timeout
        cls = cls or VehicleLink
        links = {want[i][0].name: cls(want[i][0], found[i], world, t) for i in want}
        return instances, links
    except BaseException:
        for m in instances:
            m.destroy()
        raise


async def close_all(instances, links: dict) -> None:
    """Wait for calls in flight, then close every link and MAVSDK instance (the setpoint
    streams stop with them); link processes (gcs.flight.hosted.LinkHost) are stopped."""
    await asyncio.gather(*(v.drain() for v in links.values() if hasattr(v, "drain")))
    for v in links.values():
        v.close()
    for m in instances:
        if asyncio.iscoroutinefunction(getattr(m, "close", None)):
            await m.close()
        else:
            m.destroy()

