"""One simulated PX4 on a UDP MAVLink 2 link: its loop, its messages, its faults.

A SimVehicle owns an Autopilot and a UDP socket in an asyncio loop. Its own task steps
the physics at a fixed rate and sends the streams that are due (bundled into one
datagram per step, as PX4 fills a UDP packet); received messages are acted on at once.
Link faults (loss, latency, cut) apply to every datagram both ways; a muted vehicle
sends nothing; a "deaf" one ignores commands, parameter and mission requests.

Vision poses (VISION_POSITION_ESTIMATE, ODOMETRY) go to the estimator as PX4's MAVLink
receiver passes them on (mavlink_receiver.cpp), stamped with their arrival time: PX4
converts a message's timestamp only once TIMESYNC with the sender has converged
(Timesync::sync_stamp, 500 round trips), and MAVSDK 4 does not answer TIMESYNC. The
truth (what a motion-capture system sees) is kept for a few seconds for tests and
sitl.mocap_sim, readable from any thread.

Long because the vehicle's loop, its sending and its receiving share one socket, one
set of fault gates and one dispatch, and are read together.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import threading
from collections import deque
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mav

from mission.frames import (
    GeoRef,
    enu_to_ned,
    euler_from_accel,
    quat_ned_frd_to_enu_flu,
    quaternion_from_euler,
    yaw_from_quat_ned,
)
from sitl.autopilot import Autopilot, Setpoint
from sitl.commands import Command, handle_command
from sitl.faults import WEAK_HEIGHT, Faults, LinkGate
from sitl.params import ParamStore
from sitl.protocols import MISSION_MESSAGES, PARAM_MESSAGES, handle_mission, handle_param
from sitl.spec import VehicleSpec
from sitl.telemetry import FIXED, STREAMS, Telemetry

__all__ = ["SimVehicle", "Truth"]

log = logging.getLogger(__name__)

MAX_DATAGRAM = 1400  # bytes per bundle, below a typical MTU
MAX_LAG = 0.25  # s behind schedule after which the loop skips ahead instead of catching up

# SET_POSITION_TARGET_LOCAL_NED type_mask bits
IGNORE_POS, IGNORE_VEL, IGNORE_ACC = 0b111, 0b111 << 3, 0b111 << 6
IGNORE_YAW, IGNORE_YAW_RATE = 1 << 10, 1 << 11
LOCAL_FRAMES = (mav.MAV_FRAME_LOCAL_NED,)
BODY_FRAMES = (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_FRD)
TRUTH_HISTORY = 2.0  # s of truth kept for truth_at()
# ODOMETRY estimator types PX4 passes to EKF2 (vehicle_visual_odometry); MOCAP goes to
# vehicle_mocap_odometry, which EKF2 does not fuse; the rest are refused with a message.
FUSED_ESTIMATORS = (mav.MAV_ESTIMATOR_TYPE_UNKNOWN, mav.MAV_ESTIMATOR_TYPE_NAIVE,
                    mav.MAV_ESTIMATOR_TYPE_VISION, mav.MAV_ESTIMATOR_TYPE_VIO)


class Truth(NamedTuple):
    """What the vehicle really does: world ENU position (m) and velocity (m/s), body FLU
    in ENU attitude (w, x, y, z), at `time` (s on the swarm's clock)."""

    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray
    time: float


def _odometry_position(msg) -> tuple[float, float, float] | None:
    """ODOMETRY's position in the local NED/FRD frame, as PX4 reads frame_id (None: a
    frame PX4 does not take, or not finite)."""
    x, y, z, f = msg.x, msg.y, msg.z, msg.frame_id
    if f in (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_FRD):
        p = (x, y, z)
    elif f == mav.MAV_FRAME_LOCAL_ENU:
        p = (y, x, -z)
    elif f == mav.MAV_FRAME_LOCAL_FLU:
        p = (x, -y, -z)
    else:
        return None
    return p if all(math.isfinite(c) for c in p) else None


# Where target_system sits in the payload of the messages a ground station streams to
# every vehicle on a shared port (SET_POSITION_TARGET_LOCAL_NED, COMMAND_LONG).
_TARGET_AT = {84: 50, 76: 30}


def _for_another(data: bytes, me: int) -> bool:
    """A one-message MAVLink 2 datagram addressed to another system: dropped before
    parsing. PX4 SITL instances from 10 on share one ground-station port, so each gets
    every vehicle's setpoints; parsing them all in Python is what 33 simulated vehicles
    cannot afford (PX4 filters them in C++)."""
    if len(data) < 12 or data[0] != 0xFD:
        return False
    at = _TARGET_AT.get(data[7] | data[8] << 8 | data[9] << 16)
    if at is None or data[1] <= at or len(data) != 12 + data[1] + (13 if data[2] & 1 else 0):
        return False
    target = data[10 + at]
    return target not in (0, me)


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, vehicle: SimVehicle) -> None:
        self.vehicle = vehicle

    def datagram_received(self, data: bytes, addr) -> None:
        self.vehicle._received(data)

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        pass


class SimVehicle:
    """A simulated PX4 in `loop`; `clock()` gives seconds since the swarm started."""

    def __init__(self, spec: VehicleSpec, georef: GeoRef,
                 clock: Callable[[], float]) -> None:
        self.spec = spec
        self.georef = georef
        self.answers_timesync = True  # False: an autopilot without TIMESYNC (tests)
        self.system_id = spec.sysid
        self.faults = spec.faults
        self._clock = clock
        self.params = ParamStore({"MAV_SYS_ID": self.system_id, **spec.params})
        self.autopilot = Autopilot(spec.spawn, self.params, spec.model,
                                   math.radians(spec.yaw_deg), spec.boot_time, spec.alt_bias,
                                   ekf_wander=spec.ekf_wander, seed=spec.seed)
        self.mav = mav.MAVLink(None, srcSystem=self.system_id, srcComponent=1)
        self.mav.robust_parsing = True
        self.telemetry = Telemetry(self.autopilot, georef, self.mav)
        self._periods = {n: (1.0 / hz if hz > 0 else 0.0)
                         for n, (_, hz, _) in STREAMS.items()}
        for name, hz in spec.rates.items():
            self._periods[name] = 1.0 / hz if hz > 0 else 0.0
        self._due = dict.fromkeys(STREAMS, 0.0)
        self._home_sent = -1
        self._up = LinkGate(None if spec.seed is None else spec.seed * 2 + 1)
        self._down = LinkGate(None if spec.seed is None else spec.seed * 2)
        self._transport: asyncio.DatagramTransport | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task | None = None
        self.address: tuple[str, int] | None = None  # bound (host, port)
        self._truth_lock = threading.Lock()
        n = int(TRUTH_HISTORY * spec.physics_rate) + 2
        self._history: deque[tuple[float, np.ndarray, np.ndarray, np.ndarray, float]] = \
            deque(maxlen=n)

    # ------------------------------------------------------------------ lifecycle

    async def open(self) -> None:
        """Bind the socket and start the vehicle's loop."""
        self._loop = asyncio.get_running_loop()
        self._transport, _ = await self._loop.create_datagram_endpoint(
            lambda: _Protocol(self), local_addr=(self.spec.bind, self.spec.local))
        self.address = self._transport.get_extra_info("sockname")[:2]
        self._record_truth()  # the swarm's clock has started
        self._task = self._loop.create_task(self._run(), name=f"sitl-{self.system_id}")

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
        if self._transport is not None:
            self._transport.close()

    async def _run(self) -> None:
        dt = 1.0 / self.spec.physics_rate
        loop = self._loop
        deadline = loop.time()
        while True:
            deadline += dt
            wait = deadline - loop.time()
            if wait > 0:
                await asyncio.sleep(wait)
            elif wait < -MAX_LAG:
                deadline = loop.time()
            self.tick(dt)

    # ------------------------------------------------------------------ run-time API

    def set_faults(self, **changes) -> Faults:
        """Change faults (Faults field names) at run time, from any thread; the new
        Faults is validated first and replaces the old one whole. Returns it."""
        self.faults = dataclasses.replace(self.faults, **changes)
        return self.faults

    def cut_link(self) -> None:
        """Cut the link now, both directions, until restore_link()."""
        self.set_faults(cut=True)

    def restore_link(self) -> None:
        """End a cut now, whether made by cut_link() or scheduled by cut_at."""
        f, now = self.faults, self._clock()
        changes = {"cut": False}
        if f.cut_at is not None and f.cut_at <= now and (f.restore_at is None
                                                        or now < f.restore_at):
            changes["restore_at"] = max(now, f.cut_at + 1e-6)
        self.set_faults(**changes)

    # ------------------------------------------------------------------ truth

    def _entry(self):
        ap = self.autopilot
        return (self._clock(), ap.position.copy(), ap.velocity.copy(),
                ap.model.state[0, 3:6].copy(), ap.true_yaw)

    def _record_truth(self) -> None:
        entry = self._entry()
        with self._truth_lock:
            self._history.append(entry)

    @staticmethod
    def _as_truth(entry) -> Truth:
        t, pos, vel, acc, yaw = entry
        roll, pitch, _ = euler_from_accel(enu_to_ned(acc), yaw)
        q = quat_ned_frd_to_enu_flu(quaternion_from_euler(roll, pitch, yaw))
        return Truth(pos.copy(), vel.copy(), q, t)

    def truth(self) -> Truth:
        """The latest truth (thread-safe)."""
        with self._truth_lock:
            entry = self._history[-1] if self._history else None
        return self._as_truth(entry if entry is not None else self._entry())

    def truth_at(self, t: float) -> Truth:
        """The truth at swarm time t, linear between physics steps (position, velocity),
        clamped to the last TRUTH_HISTORY seconds (thread-safe)."""
        with self._truth_lock:
            hist = self._history
            if not hist:
                h, edge = None, None
            elif hist[0][0] < t < hist[-1][0]:
                h, edge = list(hist), None
            else:
                h, edge = None, hist[0] if t <= hist[0][0] else hist[-1]
        if h is None:
            return self._as_truth(edge if edge is not None else self._entry())
        times = [e[0] for e in h]
        i = int(np.searchsorted(times, t))  # times[i - 1] < t <= times[i]
        (t0, p0, v0, a0, y0), (t1, p1, v1, _, _) = h[i - 1], h[i]
        a = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        return self._as_truth((t, p0 + a * (p1 - p0), v0 + a * (v1 - v0), a0, y0))

    def vision_age(self) -> float:
        """Seconds (autopilot time) since the last usable vision pose arrived (inf: none)."""
        return self.autopilot.t - self.autopilot.estimator.last_arrival

    @property
    def vision_samples(self) -> int:
        """Vision poses accepted so far."""
        return self.autopilot.estimator.samples

    @property
    def vision_ignored(self) -> int:
        """Vision messages received but not used (unsupported frame or estimator type)."""
        return self.autopilot.estimator.ignored

    # ------------------------------------------------------------------ sending

    def send(self, messages, delay: float = 0.0) -> None:
        """Pack and send messages (bundled), through the downlink faults."""
        if (not messages or self._transport is None
                or self.faults.on("mute", self._clock())):
            return
        bundles, size = [[]], 0
        for m in messages:
            b = m.pack(self.mav)
            if size + len(b) > MAX_DATAGRAM and bundles[-1]:
                bundles.append([])
                size = 0
            bundles[-1].append(b)
            size += len(b)
        dest = (self.spec.host, self.spec.remote)
        for parts in bundles:
            fate = self._down.admit(self.faults, self._clock())
            if fate is None:
                continue
            data = b"".join(parts)
            if fate + delay > 0.0:
                self._loop.call_later(fate + delay, self._sendto, data, dest)
            else:
                self._sendto(data, dest)

    def _sendto(self, data: bytes, dest) -> None:
        if self._transport is not None and not self._transport.is_closing():
            self._transport.sendto(data, dest)

    def build(self, name: str):
        """A fresh message of stream `name`."""
        method = STREAMS[name][2]
        return (getattr(self.telemetry, method)() if method is not None
                else self.telemetry.filler(name))

    def stream_name(self, msg_id: int) -> str | None:
        for name, (mid, _, _) in STREAMS.items():
            if mid == msg_id:
                return name
        return None

    def stream_rates(self) -> dict[str, float]:
        """Each stream's rate now, Hz (0: off)."""
        return {name: 1.0 / p if p > 0 else 0.0 for name, p in self._periods.items()}

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 off, 0 default, else the interval (us)."""
        name = self.stream_name(msg_id)
        if name is None or name in FIXED or math.isnan(interval_us):
            return False
        if interval_us < 0:
            self._periods[name] = 0.0
        elif interval_us == 0:
            hz = self.spec.rates.get(name, STREAMS[name][1])
            self._periods[name] = 1.0 / hz if hz > 0 else 0.0
        else:
            self._periods[name] = max(interval_us * 1e-6, 0.001)
        self._due[name] = self.autopilot.t
        return True

    def tick(self, dt: float) -> None:
        """One fixed step: physics and logic, then every stream that is due."""
        ap = self.autopilot
        now = self._clock()
        ap.battery_drain = self.faults.drain(now)
        ap.max_height = WEAK_HEIGHT if self.faults.on("weak", now) else math.inf
        ap.step(dt)
        self._record_truth()
        out = []
        t = ap.t
        for name, period in self._periods.items():
            if period > 0.0 and t >= self._due[name]:
                msg = self.build(name)
                if msg is not None:  # a stream with nothing to say now
                    out.append(msg)
                nxt = self._due[name] + period
                self._due[name] = nxt if nxt > t else t + period
        if ap.home_version != self._home_sent:
            self._home_sent = ap.home_version
            out.append(self.telemetry.home_position())
        while ap.notices:
            severity, text = ap.notices.pop(0)
            out.append(self.mav.statustext_encode(severity, text.encode()))
        self.send(out)

    # ------------------------------------------------------------------ receiving

    def _received(self, data: bytes) -> None:
        fate = self._up.admit(self.faults, self._clock())
        if fate is None:
            return
        if fate > 0.0:
            self._loop.call_later(fate, self._process, data)
        else:
            self._process(data)

    def _process(self, data: bytes) -> None:
        if _for_another(data, self.system_id):
            return
        try:
            messages = self.mav.parse_buffer(data) or []
        except Exception:  # a corrupt datagram: PX4 drops it too
            return
        for msg in messages:
            try:
                self._dispatch(msg)
            except Exception:  # a bad message must not stop the vehicle
                log.exception("vehicle %d: error handling %s", self.system_id, msg.get_type())

    def _for_me(self, msg) -> bool:
        target = getattr(msg, "target_system", 0)
        comp = getattr(msg, "target_component", 0)
        return target in (0, self.system_id) and comp in (0, 1)

    def _dispatch(self, msg) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.get_srcSystem() != self.system_id and msg.type == mav.MAV_TYPE_GCS:
                self.autopilot.gcs_heartbeat_time = self.autopilot.t
            return
        if not self._for_me(msg):
            return
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            sp = _setpoint(msg)
            if sp is not None:
                self.autopilot.offboard_setpoint(sp)
        elif kind == "VISION_POSITION_ESTIMATE":
            yaw = msg.yaw if math.isfinite(msg.yaw) else None
            self.autopilot.vision_sample(None, (msg.x, msg.y, msg.z), yaw)
        elif kind == "ODOMETRY":
            self._odometry(msg)
        elif kind == "SET_GPS_GLOBAL_ORIGIN":
            self.autopilot.set_global_origin(msg.latitude * 1e-7, msg.longitude * 1e-7,
                                             msg.altitude * 1e-3)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0 and self.answers_timesync:
                self.send([self.mav.timesync_encode(max(1, int(self.autopilot.t * 1e9)),
                                                    msg.ts1)])  # tc1 = 0 would be a request
        elif kind == "PING":
            if msg.target_system == 0:
                self.send([self.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                msg.get_srcComponent())])
        elif self.faults.on("deaf", self._clock()):
            return
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            handle_command(self, Command.from_message(msg))
        elif kind in PARAM_MESSAGES:
            handle_param(self, msg)
        elif kind in MISSION_MESSAGES:
            handle_mission(self, msg)


    def _odometry(self, msg) -> None:
        ap = self.autopilot
        if msg.estimator_type not in FUSED_ESTIMATORS:
            ap.estimator.ignored += 1
            if msg.estimator_type != mav.MAV_ESTIMATOR_TYPE_MOCAP:
                ap.notify(mav.MAV_SEVERITY_CRITICAL,
                          f"ODOMETRY: estimator_type {msg.estimator_type} unsupported")
            return
        pos = _odometry_position(msg)
        if pos is None:
            ap.estimator.ignored += 1
            return
        q = np.asarray(msg.q, dtype=np.float64)
        yaw = (yaw_from_quat_ned(q) if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5
               else None)
        ap.vision_sample(None, pos, yaw)


def _setpoint(msg) -> Setpoint | None:
    """The Setpoint of a SET_POSITION_TARGET_LOCAL_NED, or None if PX4 would not fly it
    here (acceleration-only, an unsupported frame, NaN in a used field)."""
    mask, frame = msg.type_mask, msg.coordinate_frame
    use_pos = mask & IGNORE_POS != IGNORE_POS
    use_vel = mask & IGNORE_VEL != IGNORE_VEL
    body = frame in BODY_FRAMES
    if not (use_pos or use_vel) or frame not in LOCAL_FRAMES + BODY_FRAMES:
        return None
    if body and use_pos:
        return None
    pos = (msg.x, msg.y, msg.z) if use_pos else None
    vel = (msg.vx, msg.vy, msg.vz) if use_vel else None
    if any(math.isnan(x) for part in (pos, vel) if part for x in part):
        return None
    yaw = None if mask & IGNORE_YAW or math.isnan(msg.yaw) else msg.yaw
    rate = None if mask & IGNORE_YAW_RATE or math.isnan(msg.yaw_rate) else msg.yaw_rate
    return Setpoint(pos, vel, yaw, rate, body)
