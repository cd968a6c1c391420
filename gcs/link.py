"""Links to the vehicles over MAVSDK 4 (`mavsdk.asyncio`): discovery, telemetry, commands.

Every vehicle of the configuration is discovered on its URL and matched by system id.
Telemetry arrives on MAVSDK's own threads through the synchronous plugins' callbacks and
is kept as the latest value with its arrival time (monotonic), so the control loop reads
it without waiting and knows how old it is. Setpoints go out through the synchronous
offboard plugin (a non-blocking send; MAVSDK re-sends the last one by itself at 20 Hz);
commands that wait for an acknowledgement use the asyncio plugins.

World frame ENU; NED only here, at the vehicle boundary: world = origin + enu(local NED).
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import time
from concurrent.futures import ThreadPoolExecutor

import mavsdk
import numpy as np
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode, Telemetry

from gcs.config import GcsConfig, VehicleConfig
from sitl.frames import GeoRef, enu_to_ned, ned_to_enu


class LinkError(RuntimeError):
    """Vehicles could not be reached or matched; the message says which."""


class VehicleLink:
    """One vehicle: the latest telemetry in the world frame, and its commands."""

    def __init__(self, cfg: VehicleConfig, system, world=None) -> None:
        self.cfg = cfg
        self.name = cfg.name
        self.system = system
        # origin "home": the home position, placed in the world by the geodetic reference.
        self._georef = GeoRef(*world) if cfg.origin == "home" else None
        self.origin = np.full(3, np.nan) if self._georef else np.array(cfg.origin, float)
        self.pos_ned = np.full(3, np.nan)
        self.vel_ned = np.zeros(3)
        self.t_pv = -math.inf  # monotonic arrival of the last position-velocity
        self.armed = False
        self.flight_mode = FlightMode.UNKNOWN
        self.battery = math.nan  # fraction 0..1
        self.local_ok = False
        self.armable = False
        self.in_air = False
        self.attitude = np.array([1.0, 0.0, 0.0, 0.0])  # w, x, y, z (NED body)
        self._tel = Telemetry(system._system)
        self.action = ActionAsync(system)
        self._offboard_async = OffboardAsync(system)
        self._offboard = self._offboard_async._plugin  # synchronous: setpoints from any thread
        self._subscribe()

    def _subscribe(self) -> None:
        t = self._tel

        def pv(d, _):
            p, v = d.position, d.velocity
            self.pos_ned = np.array([p.north_m, p.east_m, p.down_m])
            self.vel_ned = np.array([v.north_m_s, v.east_m_s, v.down_m_s])
            self.t_pv = time.monotonic()

        def armed(a, _):
            self.armed = bool(a)

        def mode(m, _):
            self.flight_mode = FlightMode(m) if not isinstance(m, FlightMode) else m

        def battery(b, _):
            self.battery = float(b.remaining_percent) / 100.0

        def health(h, _):
            self.local_ok = bool(h.is_local_position_ok)
            self.armable = bool(h.is_armable)

        def in_air(a, _):
            self.in_air = bool(a)

        def quat(q, _):
            self.attitude = np.array([q.w, q.x, q.y, q.z])

        def home(h, _):
            if self._georef is not None:
                self.origin = self._georef.to_enu(h.latitude_deg, h.longitude_deg,
                                                  h.absolute_altitude_m)

        t.subscribe_position_velocity_ned(pv)
        t.subscribe_armed(armed)
        t.subscribe_flight_mode(mode)
        t.subscribe_battery(battery)
        t.subscribe_health(health)
        t.subscribe_in_air(in_air)
        t.subscribe_attitude_quaternion(quat)
        if self._georef is not None:
            t.subscribe_home(home)

    # -- state in the world frame ---------------------------------------------------------

    @property
    def position(self) -> np.ndarray:
        return self.origin + ned_to_enu(self.pos_ned)

    @property
    def velocity(self) -> np.ndarray:
        return ned_to_enu(self.vel_ned)

    def age(self, now: float | None = None) -> float:
        """Seconds since the last position-velocity message."""
        return (time.monotonic() if now is None else now) - self.t_pv

    def connected(self) -> bool:
        return bool(self.system._system.is_connected())

    # -- commands ---------------------------------------------------------------------------

    def send_velocity(self, v_world: np.ndarray, yaw_deg: float = 0.0) -> None:
        """Velocity setpoint (world ENU, m/s); non-blocking, callable from any thread."""
        n = enu_to_ned(v_world)
        self._offboard.set_velocity_ned(VelocityNedYaw(float(n[0]), float(n[1]),
                                                       float(n[2]), yaw_deg))

    async def start_offboard(self) -> None:
        await self._offboard_async.start()

    async def stop_offboard(self) -> None:
        await self._offboard_async.stop()

    def hold_now(self) -> None:
        """From any thread (the watchdog): zero setpoint, then PX4's Hold mode."""
        try:
            self.send_velocity(np.zeros(3))
        finally:
            self.action._plugin.hold()

    def close(self) -> None:
        for p in (self._tel, self.action._plugin, self._offboard):
            try:
                p.destroy()
            except Exception:  # noqa: BLE001 (best effort at shutdown)
                pass


_quiet = False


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
    """Keep MAVSDK's console output to what an operator should read."""
    global _quiet
    if not _quiet:
        mavsdk.log_subscribe(_log_filter)
        _quiet = True


async def connect(cfg: GcsConfig, timeout: float = 15.0):
    """A MAVSDK ground station with every configured vehicle discovered by system id.

    Returns (mavsdk, {name: VehicleLink}); LinkError lists the vehicles not found.
    """
    quiet_mavsdk()
    loop = asyncio.get_running_loop()
    loop.set_default_executor(ThreadPoolExecutor(max(8, 2 * len(cfg.vehicles))))
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    gcs = Mavsdk(config)
    for url in dict.fromkeys(v.url for v in cfg.vehicles):
        try:
            await gcs.add_any_connection(url)
        except Exception as e:  # noqa: BLE001 (MAVSDK raises its own types)
            gcs.destroy()
            raise LinkError(f"cannot open {url}: {e}") from None
    want = {v.system_id: v for v in cfg.vehicles}
    deadline = time.monotonic() + timeout
    systems: dict[int, object] = {}
    while time.monotonic() < deadline:
        systems = {await s.get_system_id(): s for s in await gcs.get_systems()}
        if set(want) <= set(systems):
            break
        await asyncio.sleep(0.1)
    missing = sorted(set(want) - set(systems))
    if missing:
        gcs.destroy()
        names = ", ".join(f"{want[i].name} (system id {i}, {want[i].url})" for i in missing)
        extra = sorted(set(systems) - set(want))
        raise LinkError(f"not found within {timeout:g} s: {names}"
                        + (f"; unexpected system ids seen: {extra}" if extra else ""))
    links = {want[i].name: VehicleLink(want[i], systems[i], cfg.world) for i in want}
    return gcs, links


class _Instances:
    """Several MAVSDK instances, destroyed as one (where `connect` returns one)."""

    def __init__(self, items) -> None:
        self.items = list(items)

    def destroy(self) -> None:
        for m in self.items:
            m.destroy()


async def connect_isolated(cfg: GcsConfig, timeout: float = 15.0):
    """`connect` with one MAVSDK instance per URL: (instances, {name: VehicleLink}).

    MAVSDK sends a message without a target system (VISION_POSITION_ESTIMATE, ODOMETRY:
    MAVLink gives them none) on every connection of its instance, and PX4 fuses a vision
    pose from any sender: with one instance for the swarm every vehicle would fuse every
    vehicle's pose (measured: each simulated vehicle received 4 poses per frame, flew on
    the last one, and drifted metres away). One instance per link keeps each pose on its
    vehicle's link (the configuration refuses mocap vehicles sharing a URL)."""
    groups: dict[str, list[VehicleConfig]] = {}
    for v in cfg.vehicles:
        groups.setdefault(v.url, []).append(v)
    done = await asyncio.gather(*(connect(dataclasses.replace(cfg, vehicles=tuple(vs)),
                                          timeout) for vs in groups.values()),
                                return_exceptions=True)
    errors = [e for e in done if isinstance(e, BaseException)]
    if errors:
        for d in done:
            if not isinstance(d, BaseException):
                d[0].destroy()
        if all(isinstance(e, LinkError) for e in errors):
            raise LinkError("; ".join(str(e) for e in errors))
        raise errors[0]
    links = {}
    for _, ls in done:
        links.update(ls)
    return _Instances(m for m, _ in done), links
