"""A simulated motion-capture system watching a running SimSwarm, with libmotioncapture's
Python interface, so the ground station's mocap code runs unchanged against it.

    mc = SimMocap(swarm, {"cf1": 1, "target": 5}, rate=100.0, axes="yup")
    mc.waitForNextFrame()               # blocks until the next frame
    body = mc.rigidBodies["cf1"]        # .name, .position (3,), .rotation .w .x .y .z

(libmotioncapture: `mc = motioncapture.connect("vicon", {"hostname": ...})`, the same
waitForNextFrame / rigidBodies.) Frames come at fixed times k / rate on the swarm's clock
(SimSwarm.elapsed); a consumer that falls behind gets the newest frame (older ones are
gone, as with a real stream). A frame at time t reports each body's truth at
t - latency, with Gaussian position noise (m, per axis) and, optionally, rotation noise
(rad), in the chosen axes convention (mission.frames: "zup" as ENU, "yup" as Motive's), so
the consumer must convert back. Bodies can be dropped at random, occluded for a time,
given an outlier jump, or be static (a marker not on a vehicle). Methods may be called
from any thread; truth comes from SimVehicle.truth_at (thread-safe).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Mapping

import numpy as np

from mission.frames import (
    AXES,
    enu_to_mocap,
    quat_enu_to_mocap,
    quat_from_axis_angle,
    quat_mul,
    quat_normalize,
)

__all__ = ["Quaternion", "RigidBody", "SimMocap"]


class Quaternion:
    """A rotation as libmotioncapture's Python binding gives it: .w .x .y .z."""

    __slots__ = ("w", "x", "y", "z")

    def __init__(self, w: float, x: float, y: float, z: float) -> None:
        self.w, self.x, self.y, self.z = float(w), float(x), float(y), float(z)

    def as_array(self) -> np.ndarray:
        """(w, x, y, z) as a numpy array."""
        return np.array([self.w, self.x, self.y, self.z])

    def __repr__(self) -> str:
        return f"Quaternion(w={self.w:.6f}, x={self.x:.6f}, y={self.y:.6f}, z={self.z:.6f})"


class RigidBody:
    """One tracked body in one frame: name, position (m, mocap axes), rotation."""

    __slots__ = ("name", "position", "rotation")

    def __init__(self, name: str, position: np.ndarray, rotation: Quaternion) -> None:
        self.name = name
        self.position = position
        self.rotation = rotation

    def __repr__(self) -> str:
        return f"RigidBody({self.name!r}, {self.position.round(4).tolist()}, {self.rotation})"


class SimMocap:
    """Simulated mocap of `swarm`'s vehicles: bodies maps rigid-body name -> system id.

    rate: frames per second; axes: "zup" or "yup"; noise: position std (m); rot_noise:
    rotation std (rad, about a random axis); latency: s between the truth a frame shows
    and the frame's time; drop: probability that a body is missing from a frame; seed:
    of the noise and drops.
    """

    def __init__(self, swarm, bodies: Mapping[str, int], rate: float = 100.0,
                 axes: str = "zup", noise: float = 0.001, latency: float = 0.005,
                 drop: float = 0.0, seed: int | None = None, rot_noise: float = 0.0) -> None:
        if axes not in AXES:
            raise ValueError(f"axes = {axes!r}: must be one of {', '.join(AXES)}")
        for name, v, lo, hi in (("rate", rate, 1.0, 1000.0), ("noise", noise, 0.0, 1.0),
                                ("latency", latency, 0.0, 1.0), ("drop", drop, 0.0, 1.0),
                                ("rot_noise", rot_noise, 0.0, 1.0)):
            if not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise ValueError(f"SimMocap {name} = {v!r}: must be in [{lo}, {hi}]")
        self.swarm = swarm
        self._vehicles = {str(n): swarm.vehicle(sid) for n, sid in bodies.items()}
        self.rate = float(rate)
        self.period = 1.0 / self.rate
        self.axes = axes
        self.noise = float(noise)
        self.rot_noise = float(rot_noise)
        self.latency = float(latency)
        self.drop = float(drop)
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._static: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._occluded: dict[str, float] = {}  # name -> swarm time it reappears
        self._jumps: dict[str, tuple[np.ndarray, int]] = {}  # name -> (ENU offset, frames)
        self._k = -1
        self.frame_number = 0  # frames delivered
        self.frame_time = math.nan  # swarm time of the latest frame (s)
        self.rigidBodies: dict[str, RigidBody] = {}
        self.pointCloud = np.zeros((0, 3))

    # ------------------------------------------------------------------ injection

    def occlude(self, name: str, seconds: float) -> None:
        """`name` is missing from every frame for the next `seconds`."""
        self._known(name)
        with self._lock:
            self._occluded[name] = self.swarm.elapsed() + float(seconds)

    def jump(self, name: str, offset, frames: int = 1) -> None:
        """An outlier: `name` is reported `offset` (world ENU, m) away in its next
        `frames` frames."""
        self._known(name)
        off = np.asarray(offset, dtype=np.float64)
        if off.shape != (3,) or not np.all(np.isfinite(off)) or frames < 1:
            raise ValueError(f"jump({name!r}, {offset!r}, {frames!r}): offset must be 3 "
                             "finite numbers (m), frames >= 1")
        with self._lock:
            self._jumps[name] = (off, int(frames))

    def set_static(self, name: str, position, rotation=(1.0, 0.0, 0.0, 0.0)) -> None:
        """A body not on a vehicle (or replacing one) at a fixed world ENU position, with a
        fixed body-FLU-in-ENU rotation (w, x, y, z)."""
        pos = np.asarray(position, dtype=np.float64)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"set_static({name!r}, {position!r}): must be 3 finite numbers")
        with self._lock:
            self._static[str(name)] = (pos, quat_normalize(rotation))

    def _known(self, name: str) -> None:
        if name not in self._vehicles and name not in self._static:
            raise KeyError(f"no rigid body {name!r}: have {sorted(self.body_names())}")

    def body_of(self, sysid: int) -> str | None:
        """The rigid body on the vehicle with system id `sysid`, or None."""
        return next((n for n, v in self._vehicles.items() if v.system_id == sysid), None)

    def body_names(self) -> list[str]:
        return sorted(set(self._vehicles) | set(self._static))

    # ------------------------------------------------------------------ frames

    def waitForNextFrame(self) -> None:  # noqa: N802 (libmotioncapture's name)
        """Block until the next frame, then update rigidBodies, frame_time, frame_number."""
        now = self.swarm.elapsed()
        k = max(self._k + 1, math.floor(now * self.rate))
        t_k = k * self.period
        if t_k > now:
            time.sleep(t_k - now)
        self._k = k
        self.rigidBodies = self._frame(t_k)
        self.frame_time = t_k
        self.frame_number += 1

    def _frame(self, t: float) -> dict[str, RigidBody]:
        with self._lock:
            static = dict(self._static)
            occluded = {n for n, until in self._occluded.items() if t < until}
            jumps = dict(self._jumps)
            for n, (off, left) in jumps.items():
                if left <= 1:
                    del self._jumps[n]
                else:
                    self._jumps[n] = (off, left - 1)
        out = {}
        for name in self.body_names():
            if name in occluded or (self.drop > 0.0 and self._rng.random() < self.drop):
                continue
            if name in static:
                pos, q = static[name]
                pos = pos.copy()
            else:
                truth = self._vehicles[name].truth_at(t - self.latency)
                pos, q = truth.position, truth.quaternion
            if self.noise > 0.0:
                pos = pos + self._rng.normal(0.0, self.noise, 3)
            if self.rot_noise > 0.0:
                axis = self._rng.normal(size=3)
                q = quat_mul(quat_from_axis_angle(axis, self._rng.normal(0.0, self.rot_noise)),
                             q)
            if name in jumps:
                pos = pos + jumps[name][0]
            qm = quat_enu_to_mocap(q, self.axes)
            out[name] = RigidBody(name, enu_to_mocap(pos, self.axes), Quaternion(*qm))
        return out

    # ------------------------------------------------------------------ libmotioncapture

    def supportsRigidBodyTracking(self) -> bool:  # noqa: N802
        return True

    def supportsPointCloud(self) -> bool:  # noqa: N802
        return False

    def supportsLatencyEstimate(self) -> bool:  # noqa: N802
        return True
