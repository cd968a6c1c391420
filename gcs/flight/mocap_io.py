"""The mocap's ends: where frames come from, where poses go, and the target it shows.

- `open_source`: libmotioncapture's connection (vicon, optitrack, qualisys, vrpn, mock),
  the simulator's `sitl.mocap_sim.SimMocap` for `swarmcap sim --mocap`, or `UdpMocap`,
  frames as JSON datagrams (what `swarmcap px4 --indoor` serves from SIH's truth); the same
  interface: waitForNextFrame(), rigidBodies.
- `MavsdkSink`: one vehicle's pose feed through MAVSDK's synchronous mocap plugin
  (VISION_POSITION_ESTIMATE or ODOMETRY, callable from the mocap thread).
- `ObservedTarget` / `MocapTarget`: a target seen only through the mocap, as the control
  tick reads a vehicle (its sample) and a target (its estimate), from the target filter.
"""

from __future__ import annotations

import collections
import math
import time

import numpy as np

from gcs.config import MocapConfig, VehicleConfig
from gcs.flight.tick import VehicleSample
from mission.frames import euler_from_quat_ned, quat_enu_flu_to_ned_frd

__all__ = ["MavsdkSink", "MocapError", "MocapTarget", "ObservedTarget", "UdpMocap",
           "open_source", "pose_covariance"]

_COV_DIAG = (0, 6, 11, 15, 18, 20)  # diagonal of a 6x6 upper triangle, row-major (21)


class MocapError(RuntimeError):
    """The mocap source could not be opened or used; the message says which."""


def open_source(cfg: MocapConfig, sim=None):
    """The frame source of `cfg`: a libmotioncapture connection, or `sim` (a SimMocap)
    for system "sim"."""
    if cfg.system == "sim":
        if sim is None:
            raise MocapError("mocap.system = 'sim': the simulated mocap exists only in "
                             "`swarmcap sim --mocap`")
        return sim
    if cfg.system == "udp":
        return UdpMocap(cfg.host)
    import motioncapture

    opts = {"rigid_bodies": cfg.mock_bodies} if cfg.system == "mock" else {"hostname": cfg.host}
    try:
        return motioncapture.connect(cfg.system, opts)
    except RuntimeError as e:
        where = "" if cfg.system == "mock" else f" at {cfg.host}"
        raise MocapError(f"mocap: cannot connect to {cfg.system}{where}: {e}") from None


class _Rotation:
    __slots__ = ("w", "x", "y", "z")

    def __init__(self, w: float, x: float, y: float, z: float) -> None:
        self.w, self.x, self.y, self.z = w, x, y, z


class _Body:
    """A rigid body of a frame, as libmotioncapture's binding gives it."""

    __slots__ = ("name", "position", "rotation")

    def __init__(self, name: str, position: np.ndarray, rotation: _Rotation) -> None:
        self.name, self.position, self.rotation = name, position, rotation


class UdpMocap:
    """Mocap frames as JSON datagrams on a UDP port ("HOST:PORT", bound here), each
    {"frame": k, "t": s, "axes": ..., "bodies": {name: [x, y, z, qw, qx, qy, qz]}} in the
    mocap's axes: `swarmcap px4 --indoor` (sitl.mocap_px4) serves SIH's truth so. A reader
    that falls behind gets the newest frame; no frame for `timeout` s raises MocapError
    (the fusion reports it and waits on)."""

    def __init__(self, address: str, timeout: float = 1.0) -> None:
        import socket

        host, _, port = address.rpartition(":")
        self.address = address
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host or "0.0.0.0", int(port)))
        except (OSError, ValueError) as e:
            self._sock.close()
            raise MocapError(f"mocap: cannot listen on udp {address}: {e}") from None
        self._sock.settimeout(timeout)
        self.timeout = timeout
        self.rigidBodies: dict[str, _Body] = {}
        self.frame_number = -1
        self.bad = 0  # datagrams that were not frames
        self._arrivals: collections.deque[float] = collections.deque(maxlen=200)

    def waitForNextFrame(self) -> None:  # noqa: N802 (libmotioncapture's name)
        import json

        try:
            data = self._sock.recv(65535)
        except TimeoutError:
            raise MocapError(f"no frame on udp {self.address} for {self.timeout:g} s") from None
        self._arrivals.append(time.monotonic())
        self._sock.setblocking(False)
        try:  # the newest of what has queued
            while True:
                data = self._sock.recv(65535)
                self._arrivals.append(time.monotonic())
        except (OSError, BlockingIOError):
            pass
        finally:
            self._sock.settimeout(self.timeout)
        try:
            frame = json.loads(data)
            bodies = {str(n): _Body(str(n), np.asarray(v[:3], dtype=np.float64),
                                    _Rotation(*(float(c) for c in v[3:7])))
                      for n, v in frame["bodies"].items() if len(v) == 7}
            number = int(frame["frame"])
        except (ValueError, KeyError, TypeError) as e:
            self.bad += 1
            raise MocapError(f"udp {self.address}: not a mocap frame ({e})") from None
        self.rigidBodies, self.frame_number = bodies, number

    def frame_rate(self) -> float:
        """Hz of the frames that arrived over the last ones (those a busy reader skipped
        included): the mocap's own rate."""
        a = self._arrivals
        if len(a) < 2 or time.monotonic() - a[-1] > 1.0:
            return 0.0
        return (len(a) - 1) / (a[-1] - a[0])

    def close(self) -> None:
        self._sock.close()


def pose_covariance(pos_std: float, angle_std: float) -> list[float]:
    """The 21-entry upper triangle (x, y, z, roll, pitch, yaw) with a diagonal covariance."""
    cov = [0.0] * 21
    for k, i in enumerate(_COV_DIAG):
        cov[i] = (pos_std if k < 3 else angle_std) ** 2
    return cov


class MavsdkSink:
    """One vehicle's mocap feed: MAVSDK's synchronous mocap plugin on its (synchronous,
    public) System; a send is a non-blocking MAVLink message."""

    def __init__(self, system, cfg: MocapConfig) -> None:
        from mavsdk.plugins.mocap import Mocap

        self._plugin = Mocap(system)
        self._odometry = cfg.message == "odometry"
        self._cov = pose_covariance(cfg.noise, cfg.angle_noise)

    def send(self, time_usec: int, pos_ned: np.ndarray, q_ned_frd: np.ndarray,
             reset_counter: int) -> None:
        from mavsdk.plugins import mocap as m

        pos = m.PositionBody(float(pos_ned[0]), float(pos_ned[1]), float(pos_ned[2]))
        cov = m.Covariance(self._cov)
        if self._odometry:
            # LOCAL_FRD (PX4 refuses MOCAP_NED) and estimator VISION: PX4 routes MOCAP
            # odometry to vehicle_mocap_odometry, which EKF2 does not fuse.
            nan = math.nan
            msg = m.Odometry(time_usec, m.Odometry.MavFrame.LOCAL_FRD, pos,
                             m.Quaternion(*(float(c) for c in q_ned_frd)),
                             m.SpeedBody(nan, nan, nan), m.AngularVelocityBody(nan, nan, nan),
                             cov, m.Covariance([nan]), reset_counter,
                             m.Odometry.MavEstimatorType.VISION, 100)
            self._plugin.set_odometry(msg)
        else:
            roll, pitch, yaw = euler_from_quat_ned(q_ned_frd)
            self._plugin.set_vision_position_estimate(m.VisionPositionEstimate(
                time_usec, pos, m.AngleBody(roll, pitch, yaw), cov, reset_counter))

    def close(self) -> None:
        """Best effort at shutdown: a plugin that cannot be destroyed (its MAVSDK already
        gone) must not keep the fusion from closing the other vehicles' sinks."""
        try:
            self._plugin.destroy()
        except Exception:  # noqa: BLE001 (MAVSDK's own error types)
            pass


class MocapTarget:
    """The target's state from the mocap's filter (gcs.flight.control's target source):
    unknown before its first fix. Once its body is lost the estimate stops where the track
    was and its age is the time unseen, so the mission holds (the capture UAVs hover, a
    flown target is held: control's never-fly-blind rule) until it is seen again; unseen
    `mocap.target_hold` s, it is gone (a flown target lands)."""

    def __init__(self, fusion) -> None:
        self.fusion = fusion

    def estimate(self, now: float) -> tuple[np.ndarray, np.ndarray, bool]:
        est = self.fusion.target_estimate(now)
        if est is None:
            return np.full(3, np.nan), np.zeros(3), False
        held = self.fusion.age(self.fusion.target_body, now) <= self.fusion.cfg.target_hold
        return est[0], est[1], held

    def age(self, now: float) -> float:
        """0 while seen (the filter predicts to `now`), else the time unseen."""
        f = self.fusion
        return 0.0 if f.state_of(f.target_body, now) != "lost" else f.age(f.target_body, now)


class ObservedTarget:
    """A target without a link, as the mocap sees it: what the tick and the view read of
    a VehicleLink (its sample, position, velocity, age), from the target filter."""

    name: str
    link_delay = 0.0  # s: no link, no round trip (the mocap's latency is in its age)

    def timesync_silent(self, now: float) -> float:
        return 0.0  # nothing to ask

    def __init__(self, fusion, cfg: VehicleConfig) -> None:
        self.fusion = fusion
        self.cfg = cfg
        self.name = cfg.name
        self.body = cfg.rigid_body
        self.origin = np.zeros(3)

    @property
    def position(self) -> np.ndarray:
        est = self.fusion.target_estimate()
        return np.full(3, np.nan) if est is None else est[0]

    @property
    def velocity(self) -> np.ndarray:
        est = self.fusion.target_estimate()
        return np.zeros(3) if est is None else est[1]

    def age(self, now: float | None = None) -> float:
        return self.fusion.age(self.body, now)

    def connected(self) -> bool:
        return self.fusion.state_of(self.body) in ("ok", "stale")

    def sample(self, now: float) -> VehicleSample:
        pose = self.fusion.pose(self.body)
        att = np.array([1.0, 0, 0, 0]) if pose is None else quat_enu_flu_to_ned_frd(pose[2])
        nan3 = np.full(3, np.nan)
        return VehicleSample(
            name=self.name, position=self.position, velocity=self.velocity, attitude=att,
            position_ned=nan3, velocity_ned=nan3, origin=self.origin, armed=False,
            mode="UNKNOWN", battery=math.nan, connected=self.connected(),
            age=self.age(now), local_ok=True, in_air=False)

    def close(self) -> None:
        """Nothing to close: the mocap owns the track."""
