"""A MAVLink relay between the ground station and real PX4 SITL instances, that breaks
links on purpose: `swarmcap px4 --fault SYSID:KIND@T`.

PX4 instance i sends to 127.0.0.1:14540 + i (14549 from instance 10 on) and listens on
14580 + i. With the relay, that port is the relay's: it forwards what PX4 sends to the
ground station's own port for the vehicle (RELAY_BASE_PORT + i, udpin in the
configuration `swarmcap px4` writes) and what the ground station sends back to PX4, from
the port PX4 expects, so neither can tell. On the way it applies each vehicle's faults:

    cut      nothing either way          mute     nothing from the vehicle
    deaf     nothing to the vehicle      loss=P   each datagram lost with probability P
    latency=S  every datagram S seconds late, each way

from T s after the relay starts (`@T`), or in a window (`@T1-T2`). One thread, a selector
and a heap of late datagrams: about 200 datagrams a second a vehicle after the ground
station has quieted PX4's streams.
"""

from __future__ import annotations

import heapq
import math
import random
import selectors
import socket
import threading
import time
from dataclasses import dataclass

__all__ = ["KINDS", "LinkFault", "Relay", "parse_link_fault", "relay_port"]

KINDS = ("cut", "mute", "deaf", "loss", "latency")
RELAY_BASE_PORT = 15540  # the ground station's port for instance i: RELAY_BASE_PORT + i
MAX_DATAGRAM = 65535


def relay_port(instance: int, base: int = RELAY_BASE_PORT) -> int:
    return base + instance


@dataclass(frozen=True)
class LinkFault:
    """One fault of one vehicle's link, on from `start` to `end` s (relay time)."""

    sysid: int
    kind: str
    value: float = 0.0  # loss: probability; latency: s
    start: float = 0.0
    end: float = math.inf

    def on(self, t: float) -> bool:
        return self.start <= t < self.end


def parse_link_fault(text: str, kinds: tuple[str, ...] = KINDS) -> LinkFault:
    """`SYSID:KIND[=VALUE][@T | @T1-T2]`, e.g. `2:cut@10-25`, `3:latency=0.3@5`, KIND one
    of `kinds`; ValueError saying what is wrong."""
    head, _, when = text.partition("@")
    sysid, sep, kind = head.partition(":")
    kind, eq, value = kind.partition("=")
    example = "e.g. 2:cut@10-25 or 3:latency=0.3@5"
    try:
        sid = int(sysid)
        start, dash, end = when.partition("-")
        t0 = float(start) if start else 0.0
        t1 = float(end) if dash else math.inf
        v = float(value) if eq else 0.0
    except ValueError:
        raise ValueError(f"--fault {text!r}: expected SYSID:KIND[=VALUE]@T[-T2], "
                         f"{example}") from None
    if not sep or kind not in kinds:
        raise ValueError(f"--fault {text!r}: KIND must be one of {', '.join(kinds)}")
    if kind in ("loss", "latency") and not eq:
        raise ValueError(f"--fault {text!r}: {kind} needs a value ({kind}=...)")
    if kind == "loss" and not 0.0 <= v <= 1.0:
        raise ValueError(f"--fault {text!r}: loss is a probability in 0..1")
    if kind == "latency" and not 0.0 <= v <= 10.0:
        raise ValueError(f"--fault {text!r}: latency in 0..10 s")
    if not 1 <= sid <= 254 or not 0.0 <= t0 < t1:
        raise ValueError(f"--fault {text!r}: SYSID in 1..254, 0 <= T1 < T2")
    return LinkFault(sid, kind, v, t0, t1)


class _Route:
    """One instance: its PX4 address, the socket PX4 sends to (shared from instance 10
    on), the relay's socket towards the ground station, and the counts."""

    def __init__(self, sysid: int, px4: tuple[str, int], px4_side: socket.socket,
                 gcs: tuple[str, int]) -> None:
        self.sysid, self.px4, self.px4_side, self.gcs = sysid, px4, px4_side, gcs
        self.gcs_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_side.bind(("127.0.0.1", 0))
        self.gcs_side.setblocking(False)
        self.passed = [0, 0]  # up (from the vehicle), down
        self.dropped = [0, 0]


class Relay:
    """The relay for instances 0..n-1 (system id i + 1), started by `start()`; faults
    from `faults` plus any added with `add(fault)` at run time."""

    def __init__(self, n: int, faults: list[LinkFault] = (), host: str = "127.0.0.1",
                 base_port: int = RELAY_BASE_PORT, seed: int | None = None) -> None:
        from sitl.ports import offboard_port

        self.faults = list(faults)
        self._rng = random.Random(seed)
        self._sel = selectors.DefaultSelector()
        self._late: list = []  # (due, n, socket, data, address)
        self._n = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0 = time.monotonic()
        shared: dict[int, socket.socket] = {}
        self.routes: list[_Route] = []
        for i in range(n):
            port = offboard_port(i)
            side = shared.get(port)
            if side is None:
                side = shared[port] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                side.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                side.bind((host, port))
                side.setblocking(False)
                self._sel.register(side, selectors.EVENT_READ, None)
            route = _Route(i + 1, (host, 14580 + i), side, (host, relay_port(i, base_port)))
            self._sel.register(route.gcs_side, selectors.EVENT_READ, route)
            self.routes.append(route)
        self._by_px4 = {r.px4: r for r in self.routes}

    def add(self, fault: LinkFault) -> None:
        """A fault from now on (its times relative to the relay's start)."""
        with self._lock:
            self.faults.append(fault)

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def start(self) -> Relay:
        self.t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="px4-relay", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        for key in list(self._sel.get_map().values()):
            key.fileobj.close()
        self._sel.close()

    def stats(self) -> dict[int, dict[str, int]]:
        return {r.sysid: {"up": r.passed[0], "down": r.passed[1], "up_dropped": r.dropped[0],
                          "down_dropped": r.dropped[1]} for r in self.routes}

    # -- the thread ----------------------------------------------------------------------

    def _fate(self, sysid: int, up: bool, t: float) -> float | None:
        """None: drop the datagram; else its delay (s)."""
        delay = 0.0
        with self._lock:
            faults = [f for f in self.faults if f.sysid == sysid and f.on(t)]
        for f in faults:
            if f.kind == "cut" or (f.kind == "mute" and up) or (f.kind == "deaf" and not up):
                return None
            if f.kind == "loss" and self._rng.random() < f.value:
                return None
            if f.kind == "latency":
                delay = max(delay, f.value)
        return delay

    def _forward(self, route: _Route, up: bool, data: bytes, t: float) -> None:
        fate = self._fate(route.sysid, up, t)
        k = 0 if up else 1
        if fate is None:
            route.dropped[k] += 1
            return
        route.passed[k] += 1
        sock, addr = (route.gcs_side, route.gcs) if up else (route.px4_side, route.px4)
        if fate > 0.0:
            self._n += 1
            heapq.heappush(self._late, (time.monotonic() + fate, self._n, sock, data, addr))
        else:
            self._send(sock, data, addr)

    @staticmethod
    def _send(sock: socket.socket, data: bytes, addr) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:  # nobody listening yet (the ground station not started): dropped
            pass

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            while self._late and self._late[0][0] <= now:
                _, _, sock, data, addr = heapq.heappop(self._late)
                self._send(sock, data, addr)
            timeout = 0.1 if not self._late else max(0.0, min(0.1, self._late[0][0] - now))
            for key, _ in self._sel.select(timeout):
                sock, route = key.fileobj, key.data
                while True:
                    try:
                        data, addr = sock.recvfrom(MAX_DATAGRAM)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:  # ICMP port unreachable from a closed peer
                        continue
                    t = self.elapsed()
                    if route is None:  # from a PX4 instance, told apart by its port
                        r = self._by_px4.get(addr)
                        if r is not None:
                            self._forward(r, True, data, t)
                    else:
                        self._forward(route, False, data, t)
