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

import numpy as np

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
        self._blind: dict[str, float] = {}  # vehicle landed for its lost body: since
        self._kills: set[asyncio.Task] = set()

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
        self._disarm_blind(now)
        for kind, text in fu.events():
            f.event(kind, text)
        flown = set(f.flown_names())
        for body, old, new in fu.transitions(now):
            who = fu.tracks[body].vehicle or body
            unseen = f"body {body} unseen {fu.age(body, now):.2f} s"
            if new == "stale":
                f.event("fault", f"mocap: {who} stale ({unseen})")
            elif new == "lost" and body == fu.target_body:
                f.event("fault", f"mocap: target {who} lost ({unseen}): the mission holds "
                        f"until it is seen again, for {fu.cfg.target_hold:g} s at most")
            elif new == "lost":
                action = fu.cfg.lost_action if who in flown else None
                f.event("fault", f"mocap: {who} lost ({unseen})"
                        + (f": {action} {who}, out of the mission" if action else ""))
                if action and f.mode in ACTIVE:
                    f.fault(who, "mocap lost", action, announce=False)
                    if action == "land":
                        self._blind.setdefault(who, now)
            elif new == "ok" and old in ("stale", "lost"):
                self._blind.pop(who, None)  # PX4 has its position back: it lands itself
                out = " (stays out of the mission)" if who in f.control.faulted else ""
                f.event("fault", f"mocap: {who} seen again{out}")


    def _disarm_blind(self, now: float) -> None:
        """A vehicle landing on dead reckoning (its body lost) touches down, but PX4 (main,
        2026-03, SIH) never detects the landing without a position and stays armed on the
        floor, in Land: seen for minutes. Once `mocap.blind_disarm` s have passed since
        landing began (its descent from the fence top takes less) and its body is still
        unseen, its motors are stopped."""
        wait = self.fusion.cfg.blind_disarm
        for name, since in list(self._blind.items()):
            link = self.flight.links.get(name)
            if link is None or not link.armed:
                self._blind.pop(name)
            elif wait > 0 and now - since >= wait and link.flight_mode_name() == "LAND":
                self._blind.pop(name)
                self.flight.event("safety", f"mocap: {name} landed blind and PX4 is still armed "
                                  f"{now - since:.0f} s on (PX4 does not detect a landing "
                                  "without a position): stopping its motors")
                self.flight.note(name, "landed blind: motors stopped")
                task = asyncio.get_running_loop().create_task(self._kill(link))
                self._kills.add(task)
                task.add_done_callback(self._kills.discard)

    async def _kill(self, link) -> None:
        try:
            await link.kill()
        except Exception as e:  # noqa: BLE001 (CommandError: told, the ending lands it)
            self.flight.event("fault", f"{link.name}: motors not stopped ({e})")


async def set_origins(flight) -> None:
    """Tell each flown PX4 where its local origin is on the earth (SET_GPS_GLOBAL_ORIGIN:
    the world's geodetic reference, [world] or PX4 SITL's default, at the vehicle's
    `origin`). Indoors EKF2 has no other way to a global position, and PX4 refuses Hold
    (so arming from it), Return and its geofence without one: seen on PX4 SITL."""
    from mission.frames import GeoRef

    world = flight.cfg.world
    ref = GeoRef(*world.as_tuple()) if world is not None else GeoRef()
    for name in flight.flown_names():
        link = flight.links[name]
        if not hasattr(link, "set_global_origin") or not np.isfinite(link.origin).all():
            continue
        lat, lon, _ = ref.to_geodetic(link.origin)
        try:
            await link.set_global_origin(lat, lon, 0.0)
        except Exception as e:  # noqa: BLE001 (CommandError, a closed link): told, not fatal
            flight.event("fault", f"mocap: {name}: global origin not sent: {e}")


def watch(flight, fusion, set_params: bool = False) -> MocapHealth:
    """Hook a started `fusion` into `flight`: the mocap's target is the mission's, its
    health is watched (a started MocapHealth, returned), and pre-flight checks EKF2's
    vision settings (written with `set_params`), that every body is seen, and that each
    PX4 fuses its poses (its estimate where the mocap sees it)."""
    from gcs.flight.mocap_io import MocapTarget

    if fusion.target_body is not None:
        flight.use_target_source(MocapTarget(fusion))
    health = MocapHealth(fusion, flight)
    flight.observe(health)

    async def check() -> list[tuple[str, str]]:
        names = flight.flown_names()
        await fusion.check_params(flight.links, names, write=set_params, emit=flight.event)
        await set_origins(flight)
        return (fusion.preflight(dict.fromkeys(names + [flight.cfg.target.name]))
                + await fusion.check_fused(flight.links, names))

    flight.preflight_checks.append(check)
    return health.start()
