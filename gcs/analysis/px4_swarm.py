"""A PX4 SITL swarm that flies evaluation episodes: its instances, its links, one flight.

    swarm = Px4Swarm(build, pursuers=4, arena=params.arena, work=Path("eval-px4"))
    swarm.start()                  # N + 1 SIH instances, pre-flight, arm, take-off, Offboard
    row = swarm.episode(episode)   # gcs.flight.episodes: to the start, the mission, scored
    swarm.close()                  # every vehicle landed (the safe ending), instances stopped

The instances are numbered from slot * (N + 1), so swarms on one machine have ports of
their own (PX4 SITL gives instances 0..9 an offboard port each: MAX_INSTANCES // (N + 1)
swarms fit); a slot is claimed with a lock file, so workers that do not know each other
(a remote cluster's) never share one. The ground station's flight runs on a thread of
its own with its own event loop; PX4's failsafe parameters are set at pre-flight (the
evaluation's arena is their geofence). An instance that exits fails the episode in
flight (SwarmLost) and ends the flight; every instance is started to die with the
process that started it, so a killed worker leaves no PX4 behind.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import contextlib
import ctypes
import fcntl
import gc
import os
import signal
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

from gcs.flight.episodes import Episode, PositioningError, SwarmLost, fly_episode, park
from sitl.ports import offboard_port

__all__ = ["MAX_INSTANCES", "Px4Busy", "Px4Swarm", "claim_slot", "slots_for"]

MAX_INSTANCES = 10  # PX4 SITL instances 0..9 send to an offboard port of their own
START_TIMEOUT = 180.0  # s from the instances' start to the swarm in Offboard
LOCK_DIR = Path(tempfile.gettempdir())
# s: the watchdog's hold of a stalled loop (a flight's 0.25 s), and no hold for a starved
# one: on a loaded 2-core machine (a recorder starting beside 5 PX4) the loop misses ticks
# now and then, which in a flight holds every vehicle and here would end the swarm; every
# episode's longest gap between ticks is in its row (tick_gap_max_s) instead
WATCHDOG = 0.9
POSITIONING_TRIES = 3  # an episode's start not reached: tried again, then the swarm is lost
SWITCH_INTERVAL = 0.0005  # s a thread may hold the GIL (as `swarmcap fly`: gcs.cli.run)


class Px4Busy(RuntimeError):
    """Every slot of this machine is taken by other swarms."""


def slots_for(pursuers: int) -> int:
    """Swarms of `pursuers` + 1 vehicles that fit on one machine's PX4 ports."""
    return MAX_INSTANCES // (pursuers + 1)


def claim_slot(pursuers: int, lock_dir: Path = LOCK_DIR):
    """(slot, open lock file): the first slot no other process holds; Px4Busy if none.
    The lock is held until the file is closed (or the process ends)."""
    for slot in range(slots_for(pursuers)):
        f = open(lock_dir / f"swarmcap-px4-slot-{slot}.lock", "w")  # noqa: SIM115
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        return slot, f
    raise Px4Busy(f"no free PX4 slot on this machine: {slots_for(pursuers)} swarms of "
                  f"{pursuers + 1} fit on PX4 SITL's {MAX_INSTANCES} offboard ports, all taken")


def _recorder(cfg, ep: Episode):
    from gcs.log.recorder import Recorder

    return Recorder(ep.record, cfg, command=f"eval --backend px4: {ep.method}, seed {ep.seed}")


def _die_with_parent() -> None:  # in the child, before PX4 starts
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


class Px4Swarm:
    """N capture UAVs and a target on PX4 SITL (see the module doc)."""

    def __init__(self, build: Path, pursuers: int, arena, work: Path,
                 speed_factor: float | None = None, log_path: Path | None = None,
                 warm: tuple = ()) -> None:
        self.build = Path(build)
        self.pursuers = pursuers
        self.arena = arena
        self.work = Path(work)
        self.speed_factor = speed_factor
        self.log_path = log_path or self.work / "ground.log"
        self.warm = warm  # MissionParams of the methods to be flown: loaded before take-off
        self.failure: str | None = None
        self.summary: dict | None = None
        self.slot: int | None = None
        self._lock = None
        self._procs: list = []
        self._truth = None
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._flight = None
        self._ready = threading.Event()
        self._ended = threading.Event()  # the flight is over (landed, or failed)
        self._released = threading.Event()  # close(): the thread may end (and PX4 with it)
        self._queue: collections.deque = collections.deque()
        self._log = None

    # -- start and stop ---------------------------------------------------------------------

    def spawns(self) -> list[tuple[float, float, float]]:
        """Where the vehicles boot: a row 2 m apart along the arena's south side."""
        lo, hi = np.asarray(self.arena.lo), np.asarray(self.arena.hi)
        n = self.pursuers + 1
        x0 = (lo[0] + hi[0]) / 2 - (n - 1)
        return [(x0 + 2.0 * i, float(lo[1]) + 2.0, 0.0) for i in range(n)]

    def start(self, timeout: float = START_TIMEOUT) -> None:
        """Boot the instances and get the swarm into Offboard (SwarmLost if it cannot)."""
        self.slot, self._lock = claim_slot(self.pursuers)
        self.work.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "a", buffering=1)  # noqa: SIM115
        # PX4 is started by the swarm's own thread: it dies with the thread that started it
        self._thread = threading.Thread(target=self._main, daemon=True,
                                        name=f"swarmcap-px4-slot{self.slot}")
        self._thread.start()
        while not self._ready.wait(0.2):
            if self._ended.is_set() or timeout <= 0:
                failure = self.failure or "not in Offboard in time"
                self.close(land=False)
                raise SwarmLost(f"the swarm did not get airborne: {failure}")
            timeout -= 0.2

    def _boot(self):
        """Start the instances, quieten their links, read their truth; the configuration."""
        from gcs.config import load_config, swarm_config_text, swarm_vehicles
        from sitl.px4 import Truth, quiet_links, start_instances

        n = self.pursuers + 1
        first = self.slot * n
        spawns = self.spawns()
        self._procs = start_instances(self.build, n, self.work, fresh=True,
                                      speed_factor=self.speed_factor, first=first,
                                      preexec_fn=_die_with_parent)
        missed = quiet_links(self.build, self.work, n, first=first)
        if missed:
            raise SwarmLost(f"PX4 did not start within 30 s: {', '.join(missed)} (see "
                            f"{self.work}/instance_*/px4.log)")
        self._warm_up()
        self._truth = Truth(n, spawns, first=first)
        threading.Thread(target=self._read_truth, daemon=True, name="swarmcap-px4-truth").start()
        cfg_path = self.work / "swarm.toml"
        vehicles = swarm_vehicles(
            spawns, [first + i + 1 for i in range(n)],
            [f"udpin://127.0.0.1:{offboard_port(first + i)}" for i in range(n)],
            [str((self.work / f"instance_{first + i}" / "log").resolve()) for i in range(n)])
        cfg_path.write_text(swarm_config_text(vehicles, {"lo": list(self.arena.lo),
                                                         "hi": list(self.arena.hi)},
                                              {"flight": {"watchdog_timeout": WATCHDOG,
                                                          "starved_overruns": 0}}))
        return load_config(cfg_path)

    def _warm_up(self) -> None:
        """Load (or compile) each method's step and what an episode calls now: at an
        episode's start it takes the GIL from the control loop for up to a second."""
        from mission.capture import gap_error
        from mission.geofence import fence_clamp
        from mission.safety import filter_commands
        from mission.step import Mission

        n = self.pursuers
        pos = np.stack([np.arange(n, dtype=float) * 3, np.zeros(n), np.full(n, 3.0)], 1)
        for params in self.warm:
            Mission(params, n).step(0.0, pos, np.zeros((n, 3)), np.array([0.0, 9, 3]),
                                    np.zeros(3))
        # what an episode calls directly: the start's separation filter, the score's gaps
        filter_commands(pos, np.zeros((n, 3)), np.zeros((n, 3)), r_min=0.5, a_max=3.0,
                        v_max=4.0, tau=0.3, dt=0.03)
        gap_error(pos, np.ones(n, bool), np.zeros(3))
        fence_clamp(pos[0], np.zeros(3), np.full(3, -9.0), np.full(3, 9.0), 1.0, 3.0, 0.3)

    def _main(self) -> None:
        try:
            cfg = self._boot()
            asyncio.run(self._fly(cfg))
        except BaseException as e:  # noqa: BLE001 (reported by episode() and start())
            self.failure = self.failure or f"{type(e).__name__}: {e}"
        finally:
            self._fail_pending(self.failure or "the flight ended")
            self._ended.set()
            self._released.wait()

    def _dry_ticks(self, cfg, flight) -> None:
        """One control tick of each method, sending nothing, before take-off: the tick's own
        specialisations of the compiled step are made (or loaded) here, not in an
        episode's first tick (a second's stall with a cold cache)."""
        import dataclasses
        import time

        from gcs.flight.control import Control
        from gcs.flight.tick import Event

        for params in self.warm:
            c = Control(dataclasses.replace(cfg, mission=params), flight.captures,
                        flight.target, flight.target_source, flight.fly_target,
                        lambda kind, text, quiet=False: Event(0.0, kind, text),
                        lambda *a, **k: None)
            c.tick(0, 0.0, time.monotonic(), "warm-up", False, (0.0, 0))

    async def _fly(self, cfg) -> None:
        """The flight: pre-flight (PX4's failsafes set), arm, take-off, Offboard, then the
        episodes (`_serve`) until close(); whatever ends them, the safe ending."""
        from gcs.flight.hosted import close_hosted, connect_hosted
        from gcs.flight.lifecycle import Flight

        sys.setswitchinterval(SWITCH_INTERVAL)
        hosts, links = await connect_hosted(cfg)
        try:
            flight = Flight(cfg, links, log=self._say)
            flight.set_params = True
            self._dry_ticks(cfg, flight)
            flight.observers.remove(flight.metrics)  # a flight's figures: grows every tick
            gc.collect()
            gc.freeze()  # what is loaded stays out of the collector's full passes (~1 s)
            await flight.run(preflight_timeout=60.0, mission=self._serve)
            self.summary = flight.summary()
            self.failure = self.failure or flight.failure
        finally:
            await close_hosted(hosts)

    def _say(self, text: str) -> None:
        if self._log is not None and not self._log.closed:
            self._log.write(text + "\n")

    def alive(self) -> str | None:
        """Why the swarm cannot fly on (an instance exited), or None."""
        for p in self._procs:
            if p.poll() is not None:
                return f"PX4 instance {p.args[2]} exited (code {p.returncode})"
        return None

    def close(self, land: bool = True, timeout: float = 90.0, wait: float = 90.0) -> None:
        """End the flight (land: every vehicle landed first; else PX4 stopped at once) and
        stop every instance; `wait` s for the flight's thread to close its links (a new
        swarm binds the same ports)."""
        from sitl.px4 import stop_instances

        if self._thread is not None and not self._ended.is_set():
            if land and self._ready.is_set():
                done: concurrent.futures.Future = concurrent.futures.Future()
                self._queue.append((None, done))
                self._ended.wait(timeout)
            if not self._ended.is_set() and self._loop is not None and self._flight is not None:
                with contextlib.suppress(RuntimeError):
                    self._loop.call_soon_threadsafe(self._flight.abort, "swarm closed")
        stop_instances(self._procs)
        self._released.set()
        if self._thread is not None:
            self._thread.join(wait)
        if self._truth is not None:
            self._truth.close()
            self._truth = None
        if self._lock is not None:
            self._lock.close()
            self._lock = None
        if self._log is not None:
            self._log.close()

    # -- episodes ---------------------------------------------------------------------------

    def episode(self, ep: Episode, timeout: float | None = None) -> dict:
        """Fly one episode; its row (gcs.flight.episodes.fly_episode). SwarmLost when the
        swarm fails under it (the swarm is then closed)."""
        if self._thread is None or self._ended.is_set() or not self._ready.is_set():
            raise SwarmLost(self.failure or "the swarm is not flying")
        fut: concurrent.futures.Future = concurrent.futures.Future()
        self._queue.append((ep, fut))
        wait = timeout or ep.timeout + ep.hold + 120.0
        try:
            return fut.result(wait)
        except concurrent.futures.TimeoutError:
            raise SwarmLost(f"episode seed {ep.seed} not done after {wait:g} s") from None

    def _truth_now(self) -> np.ndarray | None:
        with self._truth.lock:
            return np.array(self._truth.position, float)

    def _read_truth(self) -> None:
        """SIH's truth read as it comes (left unread, 25 s of it take the loop 0.3 s)."""
        while not self._ended.wait(0.02):
            self._truth.poll()

    async def _serve(self, flight) -> None:
        """The flight's mission: park, fly each queued episode, until told to stop."""
        self._loop = asyncio.get_running_loop()
        self._flight = flight
        self._ready.set()
        while True:
            await park(flight, lambda: bool(self._queue), self.alive)
            ep, fut = self._queue.popleft()
            if ep is None:
                fut.set_result(None)
                return
            try:
                row = await self._episode(flight, ep)
            except SwarmLost as e:
                self.failure = str(e)
                fut.set_exception(e)
                raise
            except Exception as e:  # noqa: BLE001 (the episode's: a bug)
                fut.set_exception(e)
                raise
            else:
                row["worker_pid"] = os.getpid()
                fut.set_result(row)

    async def _episode(self, flight, ep: Episode) -> dict:
        """fly_episode, again from where the swarm is when it could not reach the start
        (POSITIONING_TRIES times; then the swarm is lost)."""
        for attempt in range(1, POSITIONING_TRIES + 1):
            try:
                row = await fly_episode(flight, ep, self.alive, self._truth_now, _recorder)
                row["positioning_tries"] = attempt
                return row
            except PositioningError as e:
                self._say(f"episode seed {ep.seed}: {e} (try {attempt})")
                if attempt == POSITIONING_TRIES:
                    raise SwarmLost(f"episode seed {ep.seed}: {e}") from None
        raise AssertionError("unreachable")  # pragma: no cover

    def _fail_pending(self, why: str) -> None:
        while self._queue:
            ep, fut = self._queue.popleft()
            if not fut.done():
                fut.set_result(None) if ep is None else fut.set_exception(SwarmLost(why))
