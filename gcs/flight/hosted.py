"""The flight's side of the link processes (gcs.flight.link_process): `connect_hosted`
starts them, `HostedLink` is a vehicle's link as the flight uses it.

A `HostedLink` answers as a `VehicleLink` does (gcs.flight.link: the same readout, the
same commands and CommandError), but its state is read from shared memory, its setpoints
are written there (never blocking the control loop: the latest one wins), and its
commands are calls into the process that runs its MAVSDK. Groups: at most PER_PROCESS
vehicles a process, and each process's vehicles in MAVSDK instances as `connect` (or,
with mocap, `connect_isolated`) would make them.

Long because a link whose every command crosses to another process and back, and the
handle of that process, are read together.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import itertools
import multiprocessing
import os
import threading
import weakref
from multiprocessing import shared_memory

import numpy as np
from mavsdk.plugins.telemetry import FlightMode, LandedState

from gcs.config import GcsConfig, VehicleConfig
from gcs.flight import link_process as lp
from gcs.flight.link import (
    PER_INSTANCE,
    STATUS_KEPT,
    CommandError,
    LinkError,
    LinkReadout,
    instance_groups,
    quiet_mavsdk,
)
from gcs.flight.tick import VehicleSample
from mission.frames import enu_to_ned, ned_to_enu

__all__ = ["HostedLink", "LinkHost", "close_hosted", "connect_hosted", "process_groups"]

PER_PROCESS = PER_INSTANCE  # vehicles per link process
START_TIMEOUT = 30.0  # s for a link process to start (an interpreter, MAVSDK) and connect


class LinkHost:
    """One link process: its shared memory, its connection and its vehicles' links."""

    def __init__(self, cfg: GcsConfig, groups: list[list[VehicleConfig]],
                 timeout: float) -> None:
        self.cfg = cfg
        self.vehicles = [v for g in groups for v in g]
        n = len(self.vehicles)
        size = 8 * (lp.HEADER + n * (lp.ROW_SIZE + lp.CMD_SIZE))
        self.shm = shared_memory.SharedMemory(create=True, size=size)
        buf = np.ndarray((size // 8,), np.float64, self.shm.buf)
        buf[:] = 0.0
        self.header = buf[:lp.HEADER]
        self.rows = buf[lp.HEADER:lp.HEADER + n * lp.ROW_SIZE].reshape(n, lp.ROW_SIZE)
        self.cmds = buf[lp.HEADER + n * lp.ROW_SIZE:].reshape(n, lp.CMD_SIZE)
        ctx = multiprocessing.get_context("spawn")
        self.conn, child_conn = ctx.Pipe()
        notify_r, self._notify = ctx.Pipe(duplex=False)
        os.set_blocking(self._notify.fileno(), False)
        self.process = ctx.Process(
            target=lp.serve, args=(cfg, groups, self.shm.name, child_conn, notify_r, timeout),
            name="swarmcap-links", daemon=True)
        self.process.start()
        child_conn.close()
        notify_r.close()
        # at exit, before multiprocessing joins its children: they end on EOF
        weakref.finalize(self, _close_quietly, self.conn, self._notify)
        self._send_lock = threading.Lock()  # the event loop's calls, the mocap thread
        self._notify_due = False
        self._ids = itertools.count(1)
        self._calls: dict[int, asyncio.Future] = {}
        self.links: dict[str, HostedLink] = {}
        self.dead = False
        self._ready: asyncio.Future | None = None

    async def start(self) -> dict[str, HostedLink]:
        """Wait for the process to connect its vehicles; LinkError if it cannot."""
        loop = asyncio.get_running_loop()
        self._ready = loop.create_future()
        loop.add_reader(self.conn.fileno(), self._on_message)
        try:
            names = await asyncio.wait_for(asyncio.shield(self._ready), START_TIMEOUT)
        except TimeoutError:
            raise LinkError(f"link process for {', '.join(v.name for v in self.vehicles)} "
                            f"did not start in {START_TIMEOUT:g} s") from None
        by_name = {v.name: v for v in self.vehicles}
        self.links = {name: HostedLink(self, i, by_name[name]) for i, name in
                      enumerate(names)}
        return self.links

    # -- the flight's side of the wire --------------------------------------------------

    def _on_message(self) -> None:
        try:
            msg = self.conn.recv()
        except (EOFError, OSError):
            self._died()
            return
        kind = msg[0]
        if kind == "ret":
            fut = self._calls.pop(msg[1], None)
            if fut is not None and not fut.done():
                fut.set_result(msg[2:])
        elif kind == "status":
            _, index, t, severity, text = msg
            link = self._link(index)
            if link is not None:
                link.status.append((t, severity, text))
        elif kind == "ready":
            self._ready.done() or self._ready.set_result(msg[1])
        elif kind == "error":
            self._ready.done() or self._ready.set_exception(LinkError(msg[1]))

    def _link(self, index: int):
        return next((v for v in self.links.values() if v.index == index), None)

    def _died(self) -> None:
        """The process ended (crashed, killed): its vehicles fall silent; calls fail."""
        self.dead = True
        with contextlib.suppress(Exception):
            asyncio.get_running_loop().remove_reader(self.conn.fileno())
        for fut in self._calls.values():
            fut.done() or fut.set_result((False, ("error", "link process ended")))
        self._calls.clear()
        if self._ready is not None and not self._ready.done():
            self._ready.set_exception(LinkError(
                f"link process for {', '.join(v.name for v in self.vehicles)} ended "
                f"(exit code {self.process.exitcode})"))

    async def call(self, link: HostedLink, method: str, *args, timeout: float):
        """`method(*args)` of the vehicle's VehicleLink in the process, awaited."""
        if self.dead:
            raise CommandError(link.name, method.replace("_", " "), "LINK_PROCESS_ENDED")
        req = next(self._ids)
        fut = asyncio.get_running_loop().create_future()
        self._calls[req] = fut
        try:
            self.send(("call", req, link.index, method, args))
            ok, value = await asyncio.wait_for(fut, timeout)
        except (OSError, ValueError):
            raise CommandError(link.name, method.replace("_", " "),
                               "LINK_PROCESS_ENDED") from None
        except TimeoutError:
            raise CommandError(link.name, method.replace("_", " "), "TIMEOUT") from None
        finally:
            self._calls.pop(req, None)
        if ok:
            return value
        if value[0] == "command":
            raise CommandError(*value[1:])
        raise RuntimeError(value[1])

    def send(self, msg) -> None:
        """A message to the process, from any thread (OSError once it has ended)."""
        with self._send_lock:
            self.conn.send(msg)

    def notify_soon(self) -> None:
        """One wake-up for every setpoint written in this turn of the event loop (a
        tick's): each wake-up lets the link process preempt the control loop on a
        loaded machine. Off the loop's thread: at once."""
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            self.notify()
            return
        if not self._notify_due:
            self._notify_due = True
            loop.call_soon(self._notify_now)

    def _notify_now(self) -> None:
        self._notify_due = False
        self.notify()

    def notify(self) -> None:
        """Wake the process's setpoint thread (never blocks: a full pipe has woken it)."""
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self._notify.fileno(), b"\x00")

    def beat(self, now: float) -> None:
        """The flight is alive (gcs.flight.watchdog relays each beat here)."""
        if self.header is not None:
            self.header[lp.BEAT] = now

    async def close(self) -> None:
        """Drain the calls in flight, stop the process (it closes MAVSDK), free the
        shared memory."""
        loop = asyncio.get_running_loop()
        with contextlib.suppress(Exception):
            loop.remove_reader(self.conn.fileno())
        with contextlib.suppress(OSError, ValueError):
            self.send(("close",))
        await asyncio.to_thread(self.process.join, 10.0)
        if self.process.is_alive():
            self.process.kill()
            await asyncio.to_thread(self.process.join, 2.0)
        self.dead = True
        for c in (self.conn, self._notify):
            c.close()
        for link in self.links.values():  # the last state stays readable, unshared
            link._row, link._cmd = link._row.copy(), link._cmd.copy()
        self.header = self.rows = self.cmds = None
        with contextlib.suppress(BufferError):  # a view left somewhere: freed at exit
            self.shm.close()
        with contextlib.suppress(FileNotFoundError):
            self.shm.unlink()


def _close_quietly(*conns) -> None:
    for c in conns:
        with contextlib.suppress(OSError):
            c.close()


_MODE_NAMES = {int(m): m.name for m in FlightMode}
_IN_AIR = {int(LandedState.IN_AIR), int(LandedState.TAKING_OFF), int(LandedState.LANDING)}


class HostedLink(LinkReadout):
    """One vehicle whose MAVSDK runs in a link process (see the module doc)."""

    def __init__(self, host: LinkHost, index: int, cfg: VehicleConfig) -> None:
        self.host, self.index, self.cfg, self.name = host, index, cfg, cfg.name
        self.timeout = host.cfg.flight.command_timeout
        self.origin_home = cfg.origin == "home" and host.cfg.world is not None
        self._fixed_origin = None if self.origin_home else np.array(cfg.origin, float)
        self.ground_d = 0.0
        self.status: collections.deque[tuple[float, str, str]] = collections.deque(
            maxlen=STATUS_KEPT)
        self._row = host.rows[index]
        self._cmd = host.cmds[index]

    # -- the state, from shared memory ---------------------------------------------------

    def _read(self) -> np.ndarray:
        return lp.read_row(self._row)

    @property
    def pos_ned(self) -> np.ndarray:
        return self._read()[lp.POS:lp.POS + 3]

    @property
    def vel_ned(self) -> np.ndarray:
        return self._read()[lp.VEL:lp.VEL + 3]

    @property
    def t_pv(self) -> float:
        return float(self._read()[lp.T_PV])

    @property
    def attitude(self) -> np.ndarray:
        return self._read()[lp.ATT:lp.ATT + 4]

    @property
    def origin(self) -> np.ndarray:
        return (self._read()[lp.ORIGIN:lp.ORIGIN + 3] if self._fixed_origin is None
                else self._fixed_origin)

    def _flag(self, slot: int) -> bool:
        return bool(self._read()[slot])

    armed = property(lambda self: self._flag(lp.ARMED))
    local_ok = property(lambda self: self._flag(lp.LOCAL_OK))
    armable = property(lambda self: self._flag(lp.ARMABLE))
    battery = property(lambda self: float(self._read()[lp.BATTERY]))
    flight_mode = property(lambda self: FlightMode(int(self._read()[lp.MODE])))
    landed_state = property(lambda self: LandedState(int(self._read()[lp.LANDED])))

    def connected(self) -> bool:
        return not self.host.dead and self._flag(lp.CONNECTED)

    @property
    def link_delay(self) -> float:
        return float(self._read()[lp.RTT])

    def timesync_silent(self, now: float) -> float:
        r = self._read()
        since = r[lp.PING_SINCE]
        return 0.0 if r[lp.HAS_RTT] or since <= 0 else max(0.0, now - since)

    def ping(self, now: float) -> None:
        """Round trips are the link process's (it pings once a second)."""

    def sample(self, now: float) -> VehicleSample:
        """The latest telemetry as one tick reads it: one read of the shared row."""
        r = self._read()
        pos_ned = r[lp.POS:lp.POS + 3]
        origin = (r[lp.ORIGIN:lp.ORIGIN + 3] if self._fixed_origin is None
                  else self._fixed_origin)
        return VehicleSample(
            name=self.name, position=origin + ned_to_enu(pos_ned - (0.0, 0.0, self.ground_d)),
            velocity=ned_to_enu(r[lp.VEL:lp.VEL + 3]), attitude=r[lp.ATT:lp.ATT + 4],
            position_ned=pos_ned, velocity_ned=r[lp.VEL:lp.VEL + 3], origin=origin,
            armed=bool(r[lp.ARMED]), mode=_MODE_NAMES.get(int(r[lp.MODE]), "UNKNOWN"),
            battery=float(r[lp.BATTERY]),
            connected=not self.host.dead and bool(r[lp.CONNECTED]),
            age=now - r[lp.T_PV], local_ok=bool(r[lp.LOCAL_OK]),
            in_air=int(r[lp.LANDED]) in _IN_AIR,
            link_delay=float(r[lp.RTT]))

    # -- setpoints (any thread, non-blocking) ---------------------------------------------

    def send_velocity(self, v_world: np.ndarray, yaw_deg: float = 0.0) -> None:
        """Velocity setpoint (world ENU, m/s): written for the link process to send. A
        link process that ended drops it: its vehicles fall silent, which the flight
        handles as a lost link (PX4's offboard-loss failsafe takes them)."""
        if self.host.dead:
            return
        c = self._cmd
        c[lp.C_SEQ] += 1
        c[lp.C_VEL:lp.C_VEL + 3] = enu_to_ned(v_world)
        c[lp.C_YAW] = yaw_deg
        c[lp.C_SEQ] += 1
        self.host.notify_soon()

    def hold_now(self) -> None:
        """From any thread (the watchdog): stop the setpoints and ask for Hold."""
        if self.host.dead:
            raise RuntimeError(f"{self.name}: link process ended")
        self._cmd[lp.C_HOLD] += 1
        self.host.notify()

    # -- commands, as calls into the link process ------------------------------------------

    async def _call(self, method: str, *args, timeout: float | None = None):
        # the process's own wait is self.timeout; this one covers the way there and back
        return await self.host.call(self, method, *args,
                                    timeout=(timeout or self.timeout) + 2.0)

    async def arm(self) -> None:
        await self._call("arm")

    async def disarm(self) -> None:
        await self._call("disarm")

    async def takeoff(self) -> None:
        await self._call("takeoff")

    async def set_takeoff_altitude(self, metres: float) -> None:
        await self._call("set_takeoff_altitude", float(metres))

    async def land(self) -> None:
        await self._call("land")

    async def hold(self) -> None:
        await self._call("hold")

    async def return_to_launch(self) -> None:
        await self._call("return_to_launch")

    async def kill(self) -> None:
        await self._call("kill")

    async def start_offboard(self) -> None:
        await self._call("start_offboard")

    async def stop_offboard(self) -> None:
        await self._call("stop_offboard")

    async def request_streams(self, rates: dict[str, float]) -> list[str]:
        return await self._call("request_streams", dict(rates),
                                timeout=self.timeout * max(1, len(rates)))

    async def set_global_origin(self, lat: float, lon: float, alt: float) -> None:
        await self._call("set_global_origin", lat, lon, alt)

    async def get_param(self, name: str, kind: str) -> float:
        return await self._call("get_param", name, kind)

    async def set_param(self, name: str, kind: str, value: float) -> None:
        await self._call("set_param", name, kind, value)

    async def drain(self, timeout: float = 4.0) -> None:
        """Calls in flight end in the link process (its close drains them)."""

    def mocap_sink(self, mocap_cfg):
        """This vehicle's motion-capture feed, sent by its link process."""
        return _HostedSink(self)

    def close(self) -> None:
        """Closed with its process (LinkHost.close)."""


class _HostedSink:
    """A mocap sink (gcs.flight.mocap_io.MavsdkSink's interface) whose MAVSDK plugin is
    in the link process: each pose is a message there (from the mocap thread)."""

    def __init__(self, link: HostedLink) -> None:
        self.link = link

    def send(self, time_usec: int, pos_ned, q_ned_frd, reset_counter: int) -> None:
        with contextlib.suppress(OSError, ValueError):
            self.link.host.send(("mocap", self.link.index, int(time_usec),
                                 [float(x) for x in pos_ned], [float(x) for x in q_ned_frd],
                                 int(reset_counter)))

    def close(self) -> None:
        """Closed with its process."""


def process_groups(cfg: GcsConfig, isolated: bool) -> list[list[list[VehicleConfig]]]:
    """The link processes' MAVSDK instance groups: [[group, ...] per process], at most
    PER_PROCESS vehicles a process; vehicles sharing a URL stay in one instance."""
    if isolated:
        by_url: dict[str, list[VehicleConfig]] = {}
        for v in cfg.linked:
            by_url.setdefault(v.url, []).append(v)
        instances = list(by_url.values())
    else:
        instances = instance_groups(cfg)
    out: list[list[list[VehicleConfig]]] = [[]]
    for g in instances:
        if out[-1] and sum(map(len, out[-1])) + len(g) > PER_PROCESS:
            out.append([])
        out[-1].append(g)
    return out


async def connect_hosted(cfg: GcsConfig, isolated: bool = False, timeout: float = 15.0):
    """Every linked vehicle of `cfg` on link processes: ([LinkHost, ...], {name:
    HostedLink}); LinkError names what could not be reached (every process stopped)."""
    quiet_mavsdk()
    hosts = [LinkHost(cfg, groups, timeout) for groups in process_groups(cfg, isolated)]
    results = await asyncio.gather(*(h.start() for h in hosts), return_exceptions=True)
    errors = [r for r in results if isinstance(r, BaseException)]
    if errors:
        await asyncio.gather(*(h.close() for h in hosts), return_exceptions=True)
        if all(isinstance(e, LinkError) for e in errors):
            raise LinkError("; ".join(str(e) for e in errors))
        raise errors[0]
    links = {name: link for r in results for name, link in r.items()}
    return hosts, {v.name: links[v.name] for v in cfg.linked}


async def close_hosted(hosts: list[LinkHost]) -> None:
    """Stop every link process (each drains its calls and closes its MAVSDK)."""
    await asyncio.gather(*(h.close() for h in hosts), return_exceptions=True)
