"""A link process: MAVSDK and its callbacks for a group of vehicles, outside the flight's
interpreter.

Why: every MAVSDK callback takes the GIL, and on a loaded machine each hand-over of the
GIL between MAVSDK's callback thread and the control loop costs a thread wake-up, often
milliseconds. At 8 + 1 real PX4 the control loop spent 5-12 ms a tick waiting, and
MAVSDK's callback queue fell a second behind (gcs.flight.hosted measures it). Here the
callbacks run under this process's own GIL and write the state into shared memory,
which the flight reads without a lock or a system call.

What crosses:
- the state, one row per vehicle in shared memory (ROW_* below), written under a
  sequence number (odd while a write is under way) so a reader never sees half of one;
- setpoints and holds, one row per vehicle in shared memory the flight writes (the
  latest value wins, as MAVSDK keeps only the last setpoint), announced by a byte on a
  pipe that is never waited on (a full pipe drops the byte, not the setpoint);
- commands (arm, take-off, land, parameters, ...) as calls over a multiprocessing
  connection, answered with the result or the CommandError; PX4's status texts the same
  way, as they come.

Safety: the process dies with the flight's (PR_SET_PDEATHSIG) and stops on the end of its
connection, so a killed ground station leaves no MAVSDK re-sending the last setpoint: PX4's
offboard-loss failsafe takes over as before. It holds every vehicle in Offboard (MAVSDK's
offboard stop, PX4's Hold) when the flight's beats stop for the watchdog's timeout (a
stopped process: SIGSTOP, a frozen machine), as the flight's own watchdog does.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import math
import os
import signal
import threading
import time

import numpy as np
from mavsdk.plugins.telemetry import FlightMode, LandedState

from gcs.flight.link import CommandError, LinkError, VehicleLink, _connect
from gcs.flight.watchdog import Watchdog
from sitl.priority import realtime

__all__ = ["CMD_SIZE", "HEADER", "ROW_SIZE", "read_row", "serve"]

# The state row of a vehicle (float64 slots).
SEQ, POS, VEL, T_PV, ATT, ORIGIN = 0, 1, 4, 7, 8, 12
ARMED, MODE, BATTERY, LOCAL_OK, ARMABLE, LANDED, CONNECTED = 15, 16, 17, 18, 19, 20, 21
RTT, PING_SINCE, HAS_RTT = 22, 23, 24
ROW_SIZE = 25
# The command row: a setpoint (NED m/s, yaw deg) under its sequence, and a hold count.
C_SEQ, C_VEL, C_YAW, C_HOLD = 0, 1, 4, 5
CMD_SIZE = 6
HEADER = 1  # slot 0: the flight's last beat (monotonic s)
BEAT = 0

# attribute of VehicleLink -> (slot, length; 0: a scalar, an enum stored by value)
MIRROR = {"pos_ned": (POS, 3), "vel_ned": (VEL, 3), "t_pv": (T_PV, 0), "attitude": (ATT, 4),
          "origin": (ORIGIN, 3), "armed": (ARMED, 0), "flight_mode": (MODE, 0),
          "battery": (BATTERY, 0), "local_ok": (LOCAL_OK, 0), "armable": (ARMABLE, 0),
          "landed_state": (LANDED, 0)}
ENUMS = {MODE: FlightMode, LANDED: LandedState}
PUBLISH_EVERY = 0.1  # s between the link-level slots' updates (connected, round trip)


def read_row(row: np.ndarray) -> np.ndarray:
    """A consistent copy of one state row (retries while its writer is mid-write)."""
    for _ in range(1000):
        seq = row[SEQ]
        copy = row.copy()
        if seq % 2 == 0 and copy[SEQ] == seq and row[SEQ] == seq:
            return copy
    return row.copy()  # a writer that died mid-write: its last values


class Mirror:
    """Writes a vehicle's state row; from any of this process's threads."""

    def __init__(self, row: np.ndarray, lock: threading.Lock) -> None:
        self.row, self._lock = row, lock

    def write(self, slot: int, value) -> None:
        with self._lock:
            self.row[SEQ] += 1
            if isinstance(value, np.ndarray):
                self.row[slot:slot + len(value)] = value
            else:
                self.row[slot] = float(value)
            self.row[SEQ] += 1


    def write_pv(self, pv: np.ndarray, t: float) -> None:
        with self._lock:
            self.row[SEQ] += 1
            self.row[POS:VEL + 3] = pv
            self.row[T_PV] = t
            self.row[SEQ] += 1


class HostedVehicleLink(VehicleLink):
    """A VehicleLink whose state attributes are mirrored into its row as they change,
    and whose status texts go to the flight as they come."""

    mirror: Mirror | None = None
    tell = None  # callable(tuple) sending to the flight

    def __setattr__(self, name: str, value) -> None:
        super().__setattr__(name, value)
        spec = MIRROR.get(name)
        if spec is not None and self.mirror is not None:
            self.mirror.write(spec[0], value)

    def _set_pv(self, pv: np.ndarray, t: float) -> None:
        """The sample in one write of the row (position, velocity and time together)."""
        for name, value in (("pos_ned", pv[:3]), ("vel_ned", pv[3:]), ("t_pv", t)):
            object.__setattr__(self, name, value)
        if self.mirror is not None:
            self.mirror.write_pv(pv, t)

    def attach(self, mirror: Mirror, index: int, tell) -> None:
        self.mirror, self.tell = mirror, tell
        for name in MIRROR:
            setattr(self, name, getattr(self, name))
        status, self.status = self.status, _Told(self.status, index, tell)
        self.status.extend(status)


class _Told:
    """The status deque of a hosted link: kept here, and each new text sent on."""

    def __init__(self, kept, index: int, tell) -> None:
        self._kept, self._index, self._tell = kept, index, tell

    def append(self, item) -> None:
        self._kept.append(item)
        self._tell(("status", self._index, *item))

    def extend(self, items) -> None:
        for item in items:
            self.append(item)

    def __iter__(self):
        return iter(self._kept)


def _die_with_parent() -> None:
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def serve(cfg, groups, shm_name: str, conn, notify, timeout: float) -> None:
    """The link process's main: connect `groups` (lists of VehicleConfig, one MAVSDK
    instance each), then serve until the flight's connection ends."""
    _die_with_parent()
    for sig in (signal.SIGINT, signal.SIGTERM):  # the flight decides how it ends
        signal.signal(sig, signal.SIG_IGN)
    realtime(cfg.flight.realtime)  # before MAVSDK starts its threads: they inherit it
    from multiprocessing import shared_memory

    shm = shared_memory.SharedMemory(name=shm_name)
    try:
        asyncio.run(_Server(cfg, groups, shm, conn, notify, timeout).run())
    finally:
        shm.close()


class _Server:
    def __init__(self, cfg, groups, shm, conn, notify, timeout: float) -> None:
        self.cfg, self.groups, self.conn, self.notify = cfg, groups, conn, notify
        self.timeout = timeout
        self.names = [v.name for g in groups for v in g]
        n = len(self.names)
        buf = np.ndarray((HEADER + n * (ROW_SIZE + CMD_SIZE),), np.float64, shm.buf)
        self.header = buf[:HEADER]
        self.rows = buf[HEADER:HEADER + n * ROW_SIZE].reshape(n, ROW_SIZE)
        self.cmds = buf[HEADER + n * ROW_SIZE:].reshape(n, CMD_SIZE)
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self.links: list[HostedVehicleLink] = []
        self.sinks: dict = {}

    def tell(self, msg) -> None:
        with self._send_lock, contextlib.suppress(OSError, ValueError):
            self.conn.send(msg)

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            instances, links = await _connect(self.cfg, self.groups, self.timeout,
                                              HostedVehicleLink)
        except LinkError as e:
            self.tell(("error", str(e)))
            return
        self.instances = instances
        self.links = [links[name] for name in self.names]
        locks = [threading.Lock() for _ in self.links]
        for i, link in enumerate(self.links):
            link.attach(Mirror(self.rows[i], locks[i]), i, self.tell)
        guard = Watchdog(self.cfg.flight.watchdog_timeout, lambda: self.links,
                         lambda stale: self.tell(("log", f"flight silent {stale:.2f} s: "
                                                  "holding every vehicle in Offboard")),
                         lambda name, e: None, last_beat=lambda: self.header[BEAT])
        setpoints = threading.Thread(target=self._setpoints, name="link-setpoints",
                                     daemon=True)
        setpoints.start()
        guard.start()
        done = loop.create_future()
        loop.add_reader(self.conn.fileno(), self._on_call, done)
        self.tell(("ready", self.names))
        publish = loop.create_task(self._publish())
        try:
            await done
        finally:
            publish.cancel()
            loop.remove_reader(self.conn.fileno())
            guard.stop()
            self._stop.set()
            await asyncio.gather(*(v.drain() for v in self.links))
            for sink in self.sinks.values():
                sink.close()
            for v in self.links:
                v.close()
            for m in self.instances:
                m.destroy()

    async def _publish(self) -> None:
        """The slots MAVSDK has no callback for: connected, the round trip (and its
        TIMESYNC requests, sent here once a second)."""
        while True:
            now = time.monotonic()
            for link in self.links:
                link.ping(now)
                m = link.mirror
                m.write(CONNECTED, link.connected())
                m.write(RTT, link.link_delay)
                m.write(HAS_RTT, bool(link._rtts))
                m.write(PING_SINCE, link._t_first_ping if math.isfinite(
                    link._t_first_ping) else -1.0)
            await asyncio.sleep(PUBLISH_EVERY)

    def _setpoints(self) -> None:
        """Send each new setpoint (and hold) the flight wrote, when it says so."""
        seen = np.zeros(len(self.links))
        holds = np.zeros(len(self.links))
        fd = self.notify.fileno()
        while not self._stop.is_set():
            try:
                if not os.read(fd, 4096):
                    return
            except OSError:
                return
            for i, link in enumerate(self.links):
                c = self.cmds[i]
                hold = c[C_HOLD]
                if hold != holds[i]:
                    holds[i] = hold
                    with contextlib.suppress(RuntimeError):
                        link.hold_now()
                for _ in range(100):
                    seq = c[C_SEQ]
                    v = c[C_VEL:C_VEL + 4].copy()
                    if seq % 2 == 0 and c[C_SEQ] == seq:
                        break
                if seq != seen[i] and seq % 2 == 0:
                    seen[i] = seq
                    with contextlib.suppress(RuntimeError):
                        link.send_velocity_ned(v[:3], float(v[3]))

    def _on_call(self, done: asyncio.Future) -> None:
        try:
            msg = self.conn.recv()
        except (EOFError, OSError):
            if not done.done():
                done.set_result(None)
            return
        if msg[0] == "close":
            if not done.done():
                done.set_result(None)
            return
        if msg[0] == "mocap":
            self._mocap(*msg[1:])
            return
        _, req, index, method, args = msg
        asyncio.get_running_loop().create_task(self._call(req, index, method, args))

    def _mocap(self, index: int, time_usec: int, pos, q, reset: int) -> None:
        sink = self.sinks.get(index)
        if sink is None:
            sink = self.sinks[index] = self.links[index].mocap_sink(self.cfg.mocap)
        with contextlib.suppress(Exception):  # MAVSDK's own errors: the next pose follows
            sink.send(time_usec, np.array(pos), np.array(q), reset)

    async def _call(self, req: int, index: int, method: str, args) -> None:
        link = self.links[index]
        try:
            value = await getattr(link, method)(*args)
            self.tell(("ret", req, True, value))
        except CommandError as e:
            self.tell(("ret", req, False, ("command", e.vehicle, e.command, e.result,
                                            e.reason)))
        except Exception as e:  # noqa: BLE001 (the flight gets it as its own error)
            self.tell(("ret", req, False, ("error", f"{type(e).__name__}: {e}")))
