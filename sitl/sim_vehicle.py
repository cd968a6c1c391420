"""One simulated PX4 on a UDP MAVLink 2 link: its loop, its messages, its faults.

A SimVehicle owns an Autopilot and a UDP socket in an asyncio loop. Its own task steps
the physics at a fixed rate and sends the streams that are due (bundled into one
datagram per step, as PX4 fills a UDP packet); received messages are acted on at once.
Link faults (loss, latency, cut) apply to every datagram both ways; a muted vehicle
sends nothing; a "deaf" one ignores commands, parameter and mission requests.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mav

from sitl.autopilot import Autopilot, Setpoint
from sitl.commands import Command, handle_command
from sitl.faults import Faults, LinkGate
from sitl.frames import GeoRef
from sitl.params import ParamStore
from sitl.protocols import MISSION_MESSAGES, PARAM_MESSAGES, handle_mission, handle_param
from sitl.spec import VehicleSpec
from sitl.telemetry import STREAMS, Telemetry

__all__ = ["SimVehicle"]

log = logging.getLogger(__name__)

MAX_DATAGRAM = 1400  # bytes per bundle, below a typical MTU
MAX_LAG = 0.25  # s behind schedule after which the loop skips ahead instead of catching up

# SET_POSITION_TARGET_LOCAL_NED type_mask bits
IGNORE_POS, IGNORE_VEL, IGNORE_ACC = 0b111, 0b111 << 3, 0b111 << 6
IGNORE_YAW, IGNORE_YAW_RATE = 1 << 10, 1 << 11
LOCAL_FRAMES = (mav.MAV_FRAME_LOCAL_NED,)
BODY_FRAMES = (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_FRD)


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
        self.system_id = spec.sysid
        self.faults = spec.faults
        self._clock = clock
        self.params = ParamStore({"MAV_SYS_ID": self.system_id, **spec.params})
        self.autopilot = Autopilot(spec.spawn, self.params, spec.model,
                                   math.radians(spec.yaw_deg), spec.boot_time)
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

    # ------------------------------------------------------------------ lifecycle

    async def open(self) -> None:
        """Bind the socket and start the vehicle's loop."""
        self._loop = asyncio.get_running_loop()
        self._transport, _ = await self._loop.create_datagram_endpoint(
            lambda: _Protocol(self), local_addr=(self.spec.bind, self.spec.local))
        self.address = self._transport.get_extra_info("sockname")[:2]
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

    # ------------------------------------------------------------------ sending

    def send(self, messages, delay: float = 0.0) -> None:
        """Pack and send messages (bundled), through the downlink faults."""
        if not messages or self.faults.mute or self._transport is None:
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
        return getattr(self.telemetry, STREAMS[name][2])()

    def stream_name(self, msg_id: int) -> str | None:
        for name, (mid, _, _) in STREAMS.items():
            if mid == msg_id:
                return name
        return None

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 off, 0 default, else the interval (us)."""
        name = self.stream_name(msg_id)
        if name is None or math.isnan(interval_us):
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
        ap.battery_drain = self.faults.battery_drain
        ap.step(dt)
        out = []
        t = ap.t
        for name, period in self._periods.items():
            if period > 0.0 and t >= self._due[name]:
                out.append(self.build(name))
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
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.send([self.mav.timesync_encode(int(self.autopilot.t * 1e9), msg.ts1)])
        elif kind == "PING":
            if msg.target_system == 0:
                self.send([self.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                msg.get_srcComponent())])
        elif self.faults.deaf_commands:
            return
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            handle_command(self, Command.from_message(msg))
        elif kind in PARAM_MESSAGES:
            handle_param(self, msg)
        elif kind in MISSION_MESSAGES:
            handle_mission(self, msg)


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
