"""A motion-capture system for PX4 SITL: SIH's true poses served as a mocap's frames.

    mocap = Px4Mocap(truth, {"c1": 0, "target": 4}, ("127.0.0.1", 17900), rate=100.0,
                     latency=0.02, noise=0.001, drop=0.0, axes="zup").start()
    mocap.add(parse_mocap_fault("1:unseen@5-8"))   # c1's body missing from 5 s to 8 s

`swarmcap px4 --indoor` runs one: SIH sends each instance's true state (HIL_STATE_QUATERNION,
asked for at the mocap's rate on its display link; sitl.px4.Truth keeps them), and every
1 / rate s a frame goes to the ground station as a datagram, one JSON object:

    {"frame": k, "t": <s, this process's monotonic clock>, "axes": "zup",
     "bodies": {"c1": [x, y, z, qw, qx, qy, qz], ...}}

in the mocap's axes (mission.frames: "zup" as ENU, "yup" as OptiTrack's Motive), the
ground station's `mocap.system = "udp"` (gcs.flight.mocap_io.UdpMocap). A frame at time t
shows each body as SIH last reported it at or before t - latency, with Gaussian position
noise (m per axis), each body missing with probability `drop`, and a body missing
altogether while an `unseen` fault of its vehicle is on (a marker occluded, a body lost).
"""

from __future__ import annotations

import json
import math
import random
import socket
import threading
import time
from collections.abc import Mapping

import numpy as np

from mission.frames import AXES, enu_to_mocap, quat_enu_to_mocap
from sitl.relay import LinkFault, parse_link_fault

__all__ = ["MOCAP_KINDS", "MOCAP_PORT", "Px4Mocap", "SimMocapStream", "encode",
           "parse_mocap_fault"]

MOCAP_PORT = 17900  # the ground station's mocap port (swarmcap px4 --indoor)
MOCAP_KINDS = ("unseen",)


def encode(frame: dict) -> bytes:
    """One frame's datagram (the JSON the module's docstring shows)."""
    return json.dumps(frame, separators=(",", ":")).encode()


def parse_mocap_fault(text: str) -> LinkFault:
    """`SYSID:unseen[@T | @T1-T2]`: the vehicle's body missing from the frames."""
    return parse_link_fault(text, MOCAP_KINDS)


class Px4Mocap:
    """Frames of `truth`'s instances (sitl.px4.Truth) to `to` (host, port): bodies maps
    rigid-body name -> instance index."""

    def __init__(self, truth, bodies: Mapping[str, int], to: tuple[str, int],
                 rate: float = 100.0, latency: float = 0.0, noise: float = 0.0005,
                 drop: float = 0.0, axes: str = "zup", seed: int | None = None) -> None:
        if axes not in AXES:
            raise ValueError(f"mocap axes {axes!r}: must be one of {', '.join(AXES)}")
        for name, v, lo, hi in (("rate", rate, 1.0, 1000.0), ("latency", latency, 0.0, 0.3),
                                ("noise", noise, 0.0, 1.0), ("drop", drop, 0.0, 1.0)):
            if not lo <= v <= hi:
                raise ValueError(f"mocap {name} {v!r}: must be in [{lo:g}, {hi:g}]")
        self.truth = truth
        self.bodies = dict(bodies)
        self.to = to
        self.rate, self.latency, self.noise, self.drop, self.axes = (
            float(rate), float(latency), float(noise), float(drop), axes)
        self._rng = np.random.default_rng(seed)
        self._drop_rng = random.Random(seed)
        self._faults: list[LinkFault] = []
        self._lock = threading.Lock()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()
        self.frames = 0
        self.send_errors = 0

    def elapsed(self) -> float:
        return time.monotonic() - self._t0

    def add(self, fault: LinkFault) -> None:
        """A fault from its start to its end (s of elapsed())."""
        if fault.kind not in MOCAP_KINDS:
            raise ValueError(f"mocap fault {fault.kind!r}: must be one of "
                             f"{', '.join(MOCAP_KINDS)}")
        if fault.sysid - 1 not in self.bodies.values():
            raise ValueError(f"mocap fault: no body on system id {fault.sysid}")
        with self._lock:
            self._faults.append(fault)

    def start(self) -> Px4Mocap:
        self._thread = threading.Thread(target=self._run, name="px4-mocap", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self._sock.close()

    def frame(self, now: float) -> dict:
        """The frame of monotonic time `now` (its bodies as SIH reported them at or
        before now - latency, with the flaws)."""
        t = now - self._t0
        with self._lock:
            unseen = {f.sysid - 1 for f in self._faults if f.on(t)}
        bodies = {}
        for name, i in self.bodies.items():
            if i in unseen or (self.drop and self._drop_rng.random() < self.drop):
                continue
            state = self.truth.at(i, now - self.latency)
            if state is None:
                continue
            pos, q = state
            if self.noise:
                pos = pos + self._rng.normal(0.0, self.noise, 3)
            p = enu_to_mocap(pos, self.axes)
            qm = quat_enu_to_mocap(q, self.axes)
            bodies[name] = [round(float(c), 5) for c in p] + [round(float(c), 6) for c in qm]
        return {"frame": self.frames, "t": round(now, 6), "axes": self.axes,
                "bodies": bodies}

    def _run(self) -> None:
        from sitl.priority import realtime

        # a mocap keeps its rate: at the simulated vehicles' real-time priority where
        # allowed (the ground station's loop and links run above normal ones; under a CI
        # machine's load this thread fell to 35 Hz without it)
        realtime(True)
        period = 1.0 / self.rate
        k = 0
        start = time.monotonic()
        while not self._stop.is_set():
            k += 1
            due = start + k * period
            wait = due - time.monotonic()
            if wait > 0:
                self._stop.wait(wait)
            elif wait < -period:  # fell behind: skip frames, as a mocap's stream does
                k += math.floor(-wait / period)
            self.truth.poll()
            data = encode(self.frame(time.monotonic()))
            try:
                self._sock.sendto(data, self.to)
                self.frames += 1
            except OSError:
                self.send_errors += 1  # nobody listening yet: a mocap streams regardless


class SimMocapStream:
    """The same frames from a simulated swarm's mocap (sitl.mocap_sim.SimMocap, its flaws
    its own): `swarmcap sitl --indoor`, the stand-in of `swarmcap px4 --indoor`."""

    def __init__(self, source, to: tuple[str, int]) -> None:
        self.source, self.to = source, to
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-mocap", daemon=True)
        self.frames = 0

    def start(self) -> SimMocapStream:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()

    def _run(self) -> None:
        mc = self.source
        while not self._stop.is_set():
            mc.waitForNextFrame()
            bodies = {n: [round(float(c), 5) for c in b.position]
                      + [round(float(c), 6) for c in b.rotation.as_array()]
                      for n, b in mc.rigidBodies.items()}
            data = encode({"frame": mc.frame_number, "t": round(time.monotonic(), 6),
                           "axes": mc.axes, "bodies": bodies})
            try:
                self._sock.sendto(data, self.to)
                self.frames += 1
            except OSError:
                pass
