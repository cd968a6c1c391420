"""Helpers for the SITL tests: free loopback ports and a MAVSDK 4 ground station.

Imported by tests/test_sitl*.py (pytest puts tests/ on sys.path). Everything talks to
127.0.0.1 only: the vehicles send there, MAVSDK listens there (udpin://127.0.0.1:PORT).
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from gcs.flight.link import quiet_mavsdk  # one log subscription per process (see there)


def _ephemeral_low() -> int:
    """The lowest port the kernel hands out for a bind to port 0 (Linux: 32768)."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


# Ports the tests choose come from below the kernel's ephemeral range: a simulated vehicle
# binds its own socket to port 0, and a port chosen by binding to 0 and closing again
# could be handed to one of them before the ground station binds it (seen: "Bind error:
# Address already in use" at the start of a 33-vehicle flight).
_LOW = _ephemeral_low()
_SPLIT = 10000 + (_LOW - 10000) // 3  # free_udp_ports below, free_base_port above
_SINGLES = iter(range(10000 + (os.getpid() % 50) * 100, _SPLIT))
_BASES = iter(range(_SPLIT + (os.getpid() % 50) * 97, _LOW - 300, 97))
_BASES_LOCK = threading.Lock()


def _bindable(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_udp_ports(n: int) -> list[int]:
    """n distinct UDP ports free on 127.0.0.1 right now, never the same twice in this
    process, and outside the range the kernel gives sockets bound to port 0."""
    with _BASES_LOCK:
        out: list[int] = []
        for p in _SINGLES:
            if _bindable(p):
                out.append(p)
                if len(out) == n:
                    return out
    raise RuntimeError("no free ports")


def free_base_port(n: int) -> int:
    """A PX4 SITL base port for n vehicles (`swarmcap sim/sitl --base-port`): base..base+n
    (the ground station's) and base+40..base+40+n (the vehicles') free on 127.0.0.1, never
    the same twice in this process (flights start side by side)."""
    with _BASES_LOCK:
        for base in _BASES:
            if all(_bindable(p) for p in [*range(base, base + n),
                                          *range(base + 40, base + 40 + n)]):
                return base
    raise RuntimeError("no free ports")


@dataclass
class Link:
    """One discovered vehicle with the MAVSDK plugins the tests use."""

    system: object
    telemetry: TelemetryAsync
    action: ActionAsync
    offboard: OffboardAsync
    param: ParamAsync
    direct: MavlinkDirectAsync


async def wait_until(predicate, timeout: float, interval: float = 0.05, what: str = ""):
    """Await predicate() (an async callable) until truthy; return its value."""
    deadline = time.monotonic() + timeout
    while True:
        value = await predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what or predicate}")
        await asyncio.sleep(interval)


@asynccontextmanager
async def ground_station(ports, system_ids, timeout: float = 10.0):
    """A MAVSDK ground station listening on `ports`; yields {system id: Link} once every
    id in `system_ids` is discovered."""
    quiet_mavsdk()
    # MAVSDK's asyncio API runs every call in the default executor: give it room for
    # several vehicles' blocking calls at once.
    asyncio.get_running_loop().set_default_executor(ThreadPoolExecutor(32))
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as gcs:
        for port in ports:
            await gcs.add_any_connection(f"udpin://127.0.0.1:{port}")
        want = set(system_ids)

        async def found():
            systems = {await s.get_system_id(): s for s in await gcs.get_systems()}
            return systems if want <= set(systems) else None

        systems = await wait_until(found, timeout, 0.1, f"systems {sorted(want)}")
        links = {}
        for sid in want:
            s = systems[sid]
            links[sid] = Link(s, TelemetryAsync(s), ActionAsync(s), OffboardAsync(s),
                              ParamAsync(s), MavlinkDirectAsync(s))
        yield links


class Watch:
    """An observer of a flight for tests: every record, event and status it publishes."""

    def __init__(self) -> None:
        self.records: list = []
        self.events: list = []
        self.status: list = []

    def on_tick(self, record) -> None:
        self.records.append(record)

    def on_event(self, event) -> None:
        self.events.append(event)

    def on_status(self, mode, vehicles) -> None:
        self.status.append((mode, vehicles))

    @property
    def last(self):
        return self.records[-1]

    def texts(self) -> list[str]:
        return [e.text for e in self.events]


async def airborne(cfg, links=None, log=None, connect_fn=None, preflight_timeout=20.0):
    """Connect (unless `links` = (instances, links) is given; by default on link
    processes, as `swarmcap fly` does), build a Flight with a Watch, and take it through
    pre-flight, arming, take-off and offboard: (instances, links, flight, watch), flying."""
    from gcs.flight.hosted import connect_hosted
    from gcs.flight.lifecycle import Flight

    instances, links = (links if links is not None
                        else await (connect_fn or connect_hosted)(cfg))
    flight = Flight(cfg, links, log=log)
    watch = Watch()
    flight.observe(watch)
    assert await flight.preflight(preflight_timeout) == []
    await flight.arm()
    await flight.takeoff()
    await flight.start_offboard()
    return instances, links, flight, watch


# -- ground truth: `swarmcap sitl --states` / `swarmcap px4 --states` JSON lines -----------

def read_states(path) -> list[dict]:
    """The ground-truth lines written so far (a line being written is skipped)."""
    import json
    from pathlib import Path

    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


def wait_for(pred, timeout: float, step: float = 0.25) -> bool:
    """Poll `pred` until true (True) or `timeout` s (False)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return False


def all_airborne(path, n: int, up: float = 1.2) -> bool:
    """The first n vehicles armed, in Offboard, above `up` m (their last truth line)."""
    s = read_states(path)
    return bool(s) and all(v["armed"] and v["mode"] == "OFFBOARD"
                           and v["position_enu"][2] > up for v in s[-1]["vehicles"][:n])


def all_on_ground(path) -> bool:
    """Every vehicle disarmed on the ground (its last truth line)."""
    s = read_states(path)
    return bool(s) and all(not v["armed"] and v["position_enu"][2] < 0.1
                           for v in s[-1]["vehicles"])


def assert_safe_ending(states: list[dict], config) -> None:
    """Every vehicle ends disarmed on the ground and never left the configuration's
    geofence by more than its margin (from the ground truth)."""
    assert states, "no ground truth"
    last = states[-1]["vehicles"]
    assert all(not v["armed"] and v["position_enu"][2] < 0.1 for v in last), last
    lo, hi = config.geofence
    m = config.mission.safety.fence_margin
    worst = 0.0
    for line in states:
        for v in line["vehicles"]:
            p = v["position_enu"]
            for k in range(3):
                below = lo[k] - m - p[k] if k < 2 else 0.0
                worst = max(worst, below, p[k] - hi[k] - m)
    assert worst <= 0.0, f"left the geofence by {worst:.2f} m beyond its margin"


def warm_up_numba(wait: bool = True) -> None:
    """Compile (or load) the mission step, the target's strategy and the vehicle model
    here once, so that numba's cache serves the ground stations and vehicles started by a
    test instead of each compiling them (after the session's own warm-up, conftest.py,
    unless `wait` is False: that process itself)."""
    import numpy as np

    if wait:
        from conftest import wait_for_warm_up

        wait_for_warm_up()

    from gcs.cli.run import sim_layout
    from mission.evader import evader_command, initial_state, target_kernel, waypoint_array
    from mission.step import Mission
    from mission.vehicle import VehicleModel

    cfg, _ = sim_layout(2, ports=[1, 2, 3])
    pos = np.array([[0.0, 0, 3], [3.0, 0, 3]])
    Mission(cfg.mission, 2).step(0.0, pos, np.zeros((2, 3)), np.array([0.0, 9, 3]),
                                 np.zeros(3))
    tk = target_kernel(cfg.mission.target)
    evader_command(cfg.mission.kernel(), tk, np.array([0.0, 9, 3]), np.zeros(3), pos,
                   np.zeros((2, 3)), np.ones(2, bool), waypoint_array(cfg.mission.target),
                   initial_state(tk), np.zeros(3))
    VehicleModel().step([1.0, 0.0, 0.0], 0.01)


# -- real PX4 SITL (the PX4 tier) -------------------------------------------------------------

SWARMCAP = [sys.executable, "-m", "gcs.cli"]


def px4_dir() -> str | None:
    """$PX4_DIR when it names a PX4 SITL build, else None (the PX4 tier is skipped)."""
    from sitl.px4 import Px4NotFound, px4_build

    try:
        px4_build(os.environ.get("PX4_DIR"))
    except Px4NotFound:
        return None
    return os.environ["PX4_DIR"]


@dataclass
class Flight:
    rc: int | None
    summary: dict | None
    stderr: str
    recording: Path
    marks: dict[str, float] = field(default_factory=dict)  # wall s of what the test did


class Swarm:
    """`swarmcap px4` in a folder of its own: its configuration, its truth, its stdin."""

    def __init__(self, tmp: Path, vehicles: int, extra: tuple[str, ...] = ()) -> None:
        self.tmp = tmp
        self.vehicles = vehicles
        self.cfg = tmp / "swarm.toml"
        self.states = tmp / "states.jsonl"
        self.log = tmp / "px4.out"
        self.proc = subprocess.Popen(
            [*SWARMCAP, "px4", "--vehicles", str(vehicles), "--fresh", "--work",
             str(tmp / "px4"), "--config-out", str(self.cfg), "--states", str(self.states),
             "--faults-from-stdin", "--px4-dir", os.environ["PX4_DIR"], *extra],
            stdin=subprocess.PIPE, stdout=self.log.open("w"), stderr=subprocess.STDOUT,
            text=True, cwd=tmp)

    def ready(self) -> bool:
        return wait_for(lambda: "Ctrl-C stops" in self.log.read_text()
                        or self.proc.poll() is not None, 120) and self.proc.poll() is None

    def fault(self, text: str) -> None:
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def truth(self, since: float = 0.0, until: float = float("inf")) -> list[dict]:
        return [s for s in read_states(self.states) if since <= s["wall"] <= until]

    def stop(self) -> int | None:
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return None


def fly_px4(swarm: Swarm, name: str, cfg: Path, args: list[str], during=None) -> Flight:
    """`swarmcap fly cfg --headless --json` + args; `during(proc, marks)` acts mid-flight."""
    out, err = swarm.tmp / f"{name}.json", swarm.tmp / f"{name}.err"
    rec = swarm.tmp / f"{name}.mcap"
    marks: dict[str, float] = {"start": time.time()}
    with out.open("w") as fo, err.open("w") as fe:
        p = subprocess.Popen([*SWARMCAP, "fly", str(cfg), "--headless", "--json", "--record",
                              str(rec), *args], stdout=fo, stderr=fe,
                             stdin=subprocess.DEVNULL, cwd=swarm.tmp)
        try:
            if during is not None:
                during(p, marks)
            rc = p.wait(timeout=240)
        except BaseException:
            p.kill()
            p.wait()
            raise
    marks["end"] = time.time()
    text = out.read_text()
    try:
        summary = json.loads(text) if text.strip() else None
    except json.JSONDecodeError:
        summary = None
    return Flight(rc, summary, err.read_text(), rec, marks)


def px4_up(swarm: Swarm, p: subprocess.Popen, marks: dict) -> None:
    """Until every vehicle is airborne in Offboard (the mission's start), marked "up"."""
    ok = wait_for(lambda: all_airborne(swarm.states, swarm.vehicles) or p.poll() is not None,
                  90)
    assert ok and p.poll() is None, "the vehicles did not get airborne in Offboard"
    marks["up"] = time.time()
