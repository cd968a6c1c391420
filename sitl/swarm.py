"""Many simulated PX4 vehicles in one process: `SimSwarm`, a synchronous context manager.

The vehicles run in one asyncio loop on a background thread, so the caller may be
synchronous (the CLI, tests) or run its own event loop (the ground station, MAVSDK's
asyncio API) without sharing it. One loop suffices: each vehicle's step and telemetry
cost tens of microseconds in Python, so ~20 vehicles fit on one core.

    with SimSwarm(px4_specs(5)) as swarm:
        ...  # MAVSDK connects to udpin://127.0.0.1:14540 .. 14544
        swarm.vehicle(1).cut_link()
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Callable, Iterable
from typing import TypeVar

from mission.frames import GeoRef
from sitl.priority import LINK_PRIORITY, realtime
from sitl.sim_vehicle import SimVehicle
from sitl.spec import VehicleSpec

__all__ = ["SimSwarm", "SwarmProcess"]

T = TypeVar("T")
START_TIMEOUT = 10.0  # s


def check_specs(specs: Iterable[VehicleSpec]) -> list[VehicleSpec]:
    """The specs as a list; ValueError if empty, not VehicleSpecs, or sharing a system id
    or a local port."""
    specs = list(specs)
    if not specs:
        raise ValueError("SimSwarm needs at least one VehicleSpec")
    for s in specs:
        if not isinstance(s, VehicleSpec):
            raise ValueError(f"{s!r} is not a sitl.spec.VehicleSpec")
    ids = [s.sysid for s in specs]
    if len(set(ids)) != len(ids):
        raise ValueError(f"duplicate system ids: {sorted(ids)}")
    ports = [s.local for s in specs if s.local != 0]
    if len(set(ports)) != len(ports):
        raise ValueError(f"duplicate local ports: {sorted(ports)}")
    return specs


class SimSwarm:
    """Simulated vehicles from `specs` around the geodetic reference `georef`.

    start() binds every socket (raising OSError if a port is taken, ValueError for
    duplicate system ids or ports) and returns once all vehicles run; stop() ends them
    and the thread. Both are idempotent; `with` calls them.
    """

    def __init__(self, specs: Iterable[VehicleSpec], georef: GeoRef | None = None) -> None:
        self.specs = check_specs(specs)
        self.georef = georef if georef is not None else GeoRef()
        self._t0 = 0.0
        self.vehicles = [SimVehicle(s, self.georef, self.elapsed) for s in self.specs]
        self._by_id = {v.system_id: v for v in self.vehicles}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    def elapsed(self) -> float:
        """Seconds since start() (the clock of Faults.cut_at / restore_at)."""
        return time.monotonic() - self._t0

    def vehicle(self, system_id: int) -> SimVehicle:
        """The vehicle with MAVLink system id `system_id`."""
        try:
            return self._by_id[system_id]
        except KeyError:
            raise KeyError(f"no vehicle with system id {system_id}: have "
                           f"{sorted(self._by_id)}") from None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> SimSwarm:
        if self.running:
            return self
        ready = threading.Event()
        error: list[BaseException] = []
        self._loop = asyncio.new_event_loop()

        def main() -> None:
            # stand-ins for autopilots on boards of their own: a ground station at
            # real-time priority beside them must not starve them (sitl.priority)
            realtime(True, LINK_PRIORITY)
            asyncio.set_event_loop(self._loop)
            try:
                self._loop.run_until_complete(self._open())
            except BaseException as e:  # report to start(), then end the thread
                error.append(e)
                ready.set()
                self._loop.run_until_complete(self._close())
                self._loop.close()
                return
            ready.set()
            try:
                self._loop.run_forever()
            finally:
                self._loop.run_until_complete(self._close())
                self._loop.close()

        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=main, name="sitl-swarm", daemon=True)
        self._thread.start()
        if not ready.wait(START_TIMEOUT):
            raise RuntimeError(f"SimSwarm did not start within {START_TIMEOUT} s")
        if error:
            self._thread.join()
            self._thread = None
            raise error[0]
        return self

    def stop(self) -> None:
        if not self.running:
            return
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(START_TIMEOUT)
        self._thread = None

    def call(self, fn: Callable[..., T], *args) -> T:
        """Run fn(*args) in the swarm's thread, between vehicle steps, and return its
        result: for reading or changing several things of a vehicle consistently."""
        if not self.running:
            return fn(*args)

        async def run():
            return fn(*args)

        return asyncio.run_coroutine_threadsafe(run(), self._loop).result(START_TIMEOUT)

    async def _open(self) -> None:
        for v in self.vehicles:
            await v.open()

    async def _close(self) -> None:
        for v in self.vehicles:
            await v.close()

    def __enter__(self) -> SimSwarm:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class SwarmProcess:
    """A SimSwarm in a process of its own, for a swarm too large to share an interpreter
    (and its GIL) with the ground station: 33 vehicles take most of a core, and MAVSDK's
    callbacks starve beside them. Same start()/stop()/`with` as SimSwarm, without the
    in-process API (no truth, no faults at run time). The child ignores SIGINT (Ctrl-C
    reaches the whole process group, and the ground station lands the swarm on it: the
    vehicles must keep flying meanwhile) and ends when stopped or when its parent dies.
    """

    def __init__(self, specs: Iterable[VehicleSpec], georef: GeoRef | None = None) -> None:
        self.specs = check_specs(specs)
        self.georef = georef
        self._proc = None
        self._conn = None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def start(self) -> SwarmProcess:
        import multiprocessing

        if self.running:
            return self
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(self.specs, self.georef, child),
                                 name="sitl-swarm", daemon=True)
        self._proc.start()
        child.close()
        if not self._conn.poll(START_TIMEOUT + 20.0):  # + the child's imports
            self.stop()
            raise RuntimeError(f"the simulated swarm's process did not start within "
                               f"{START_TIMEOUT + 20.0:.0f} s")
        try:
            kind, text = self._conn.recv()
        except EOFError:
            kind, text = "RuntimeError", "the simulated swarm's process ended at start"
        if kind != "ok":
            self.stop()
            raise (OSError if kind == "OSError" else RuntimeError)(text)
        return self

    def stop(self) -> None:
        if self._proc is None:
            return
        with contextlib.suppress(OSError):
            self._conn.send("stop")
        self._proc.join(START_TIMEOUT)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        self._conn.close()
        self._proc = self._conn = None

    def __enter__(self) -> SwarmProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def _serve(specs, georef, conn) -> None:
    """SwarmProcess's child: run the swarm until told to stop or the parent is gone."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        swarm = SimSwarm(specs, georef).start()
    except BaseException as e:
        conn.send(("OSError" if isinstance(e, OSError) else "RuntimeError", str(e)))
        return
    conn.send(("ok", ""))
    try:
        with contextlib.suppress(EOFError, OSError):
            conn.recv()  # "stop", or EOF when the parent died
    finally:
        swarm.stop()
