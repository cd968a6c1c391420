"""The watchdog: a thread that holds every vehicle when the ground station stops beating.

MAVSDK re-sends the last offboard setpoint by itself (20 Hz), so a stalled event loop or
control loop would fly the vehicles on at their last velocity. From the first setpoint
to the end of the flight the ground station beats (`beat()`: every control tick while
flying, a heartbeat task otherwise); when no beat came for `timeout`, this thread, outside
the event loop, stops every vehicle's setpoint stream that is still in Offboard and asks
for PX4's Hold (MAVSDK's offboard stop; one that does not hear it meets its offboard-loss
failsafe), and repeats that for any that stays in Offboard. It reports through `on_stall(stale)` and
`on_error(name, error)`, which run on the watchdog thread (the flight hands them to its
event loop thread-safely). A beat after a stall re-arms it; a beat that ends a silence
longer than `timeout` before the thread noticed is a stall too.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable

__all__ = ["Watchdog"]

RETRY = 1.5  # s between holds of a vehicle still in Offboard


class Watchdog:
    """Holds `vehicles()` (links with name, flight_mode_name(), hold_now()) after
    `timeout` s without a beat."""

    def __init__(self, timeout: float, vehicles: Callable[[], Iterable],
                 on_stall: Callable[[float], None], on_error: Callable[[str, Exception], None],
                 clock: Callable[[], float] = time.monotonic,
                 last_beat: Callable[[], float] | None = None) -> None:
        self.timeout = timeout
        self._vehicles = vehicles
        self._on_stall = on_stall
        self._on_error = on_error
        self._clock = clock
        self._last = clock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._missed = 0.0  # a silence ended by a beat before this thread saw it
        self.stalls = 0  # how often it held
        self.tripped = False  # holding now (until the next beat)
        # Beats from elsewhere (a link process reads the flight's from shared memory):
        # last_beat() the time of the last one, <= 0 before the first (not guarding yet).
        self._last_beat = last_beat
        # told of every beat (its time; 0: guard no more)
        self.relays: list[Callable[[float], None]] = []

    def beat(self) -> None:
        """The ground station is alive (any thread). A beat that ends a silence longer
        than `timeout` still counts as a stall: when the whole process stopped (a machine
        frozen, SIGSTOP), this thread stopped too and may wake after the loop's beat."""
        now = self._clock()
        gap = now - self._last
        self._last = now
        if gap > self.timeout and self._thread is not None:
            self._missed = max(self._missed, gap)
        for relay in self.relays:
            relay(now)

    def start(self) -> Watchdog:
        if self._thread is None:
            self._last = self._clock()
            self._thread = threading.Thread(target=self._run, name="swarmcap-watchdog",
                                            daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop guarding (the flight is over); relays are told with a beat at time 0."""
        for relay in self.relays:
            relay(0.0)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def _run(self) -> None:
        tries: dict[str, float] = {}
        while not self._stop.wait(self.timeout / 4):
            if self._last_beat is not None:
                last = self._last_beat()
                if last <= 0:
                    continue
                self._last = last
            stale = max(self._clock() - self._last, self._missed)
            self._missed = 0.0
            if stale <= self.timeout:
                self.tripped = False
                tries.clear()
                continue
            if not self.tripped:
                self.tripped = True
                self.stalls += 1
                self._on_stall(stale)
            now = self._clock()
            for v in self._vehicles():
                first = v.name not in tries
                if v.flight_mode_name() == "OFFBOARD" and (first or now - tries[v.name] > RETRY):
                    tries[v.name] = now
                    try:
                        v.hold_now()
                    except RuntimeError as e:  # a link closing under it: hold the others
                        self._on_error(v.name, e)
