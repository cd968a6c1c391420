"""The mocap's health as the flight sees it: events, and the safe action for a lost body.

An observer of the flight: at every tick record (and, when no tick comes, pre-flight,
take-off and landing, from its own task) it turns the mocap thread's events and each
body's state changes (ok, stale, lost) into flight events; a vehicle we fly whose body is
lost is held or landed (`lost_action`) and leaves the mission, through the flight's
public `fault`.
"""

from __future__ import annotations

import asyncio
import time

from gcs.flight.modes import Mode
from gcs.flight.tick import Observer, TickRecord

__all__ = ["MocapHealth", "watch"]

ACTIVE = (Mode.TAKEOFF, Mode.OFFBOARD, Mode.FLYING, Mode.HOLDING, Mode.RETURNING)


class MocapHealth(Observer):
    def __init__(self, fusion, flight, period: float = 0.05) -> None:
        self.fusion = fusion
        self.flight = flight
        self.period = period
        self._last_tick = -1.0
        self._task: asyncio.Task | None = None

    def start(self) -> MocapHealth:
        """Check on its own task while no tick comes (call inside the event loop)."""
        self._task = asyncio.get_running_loop().create_task(self.run(),
                                                            name="swarmcap-mocap-health")
        return self

    def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            self._task = None

    def on_tick(self, record: TickRecord) -> None:
        self._last_tick = record.mono
        self.check(record.mono)

    async def run(self) -> None:
        """Check on its own while the control loop does not tick (until cancelled)."""
        while True:
            await asyncio.sleep(self.period)
            now = time.monotonic()
            if now - self._last_tick > 2 * self.period:
                self.check(now)

    def check(self, now: float) -> None:
        f, fu = self.flight, self.fusion
        for kind, text in fu.events():
            f.event(kind, text)
        flown = set(f.flown_names())
        for body, old, new in fu.transitions(now):
            who = fu.tracks[body].vehicle or body
            unseen = f"body {body} unseen {fu.age(body, now):.2f} s"
            if new == "stale":
                f.event("fault", f"mocap: {who} stale ({unseen})")
            elif new == "lost":
                action = fu.cfg.lost_action if who in flown else None
                f.event("fault", f"mocap: {who} lost ({unseen})"
                        + (f": {action} {who}, out of the mission" if action else ""))
                if action and f.mode in ACTIVE:
                    f.fault(who, "mocap lost", action, announce=False)
            elif new == "ok" and old in ("stale", "lost"):
                out = " (stays out of the mission)" if who in f.control.faulted else ""
                f.event("fault", f"mocap: {who} seen again{out}")


def watch(flight, fusion, set_params: bool = False) -> MocapHealth:
    """Hook a started `fusion` into `flight`: the mocap's target is the mission's, its
    health is watched (a started MocapHealth, returned), and pre-flight checks EKF2's
    vision settings (written with `set_params`) and that every body is seen."""
    from gcs.flight.mocap_io import MocapTarget

    if fusion.target_body is not None:
        flight.use_target_source(MocapTarget(fusion))
    health = MocapHealth(fusion, flight)
    flight.observe(health)

    async def check() -> list[tuple[str, str]]:
        names = flight.flown_names()
        await fusion.check_params(flight.links, names, write=set_params, emit=flight.event)
        return fusion.preflight(dict.fromkeys(names + [flight.cfg.target.name]))

    flight.preflight_checks.append(check)
    return health.start()
