"""Never fly blind (gcs/flight/control.py, gcs/flight/lifecycle.py): a vehicle whose state
is older than the mission can act on is held, out of the ring; a target seen too late
stops the chase; a starved control loop holds every vehicle. Simulated PX4 vehicles over
loopback, real MAVSDK 4, link processes as `swarmcap fly` runs them."""

from __future__ import annotations

import asyncio
import dataclasses
import time

import numpy as np
from conftest_sitl import airborne, free_udp_ports
from mavsdk.plugins.telemetry import FlightMode

from gcs.cli.run import sim_layout
from gcs.flight.link import close_all
from gcs.flight.modes import Mode
from mission.params import MissionParams
from mission.step import MAX_LATE, blind_age
from sitl.swarm import SimSwarm


async def _fly_until(flight, pred, tries: int = 100) -> None:
    """Fly on 0.2 s at a time until `pred()` (or `tries` times): the round trip shows a
    late link within a few pings (1 Hz)."""
    for _ in range(tries):
        await flight.fly(0.2)
        if pred():
            return

def test_the_bound_follows_the_separation_reserve():
    kp = MissionParams().kernel()
    # 0.02 s nominal + sqrt((0.55 - 0.30) m / 4.5 m/s^2)
    assert abs(blind_age(kp) - (0.02 + np.sqrt(0.25 / 4.5))) < 1e-9
    tight = MissionParams().replace(safety={"separation": 0.0}).kernel()  # 2 r_s: no reserve
    assert abs(blind_age(tight) - (0.02 + 3 * tight.dt)) < 1e-9
    loose = MissionParams().replace(safety={"separation": 1.1}).kernel()
    assert abs(blind_age(loose) - (0.02 + np.sqrt(0.8 / 4.5))) < 1e-9 < MAX_LATE


def test_a_vehicle_seen_late_is_held_out_of_the_ring_and_rejoins_when_fresh():
    """One capture vehicle's link 0.2 s slow each way (its state 0.4 s old, the bound
    0.26 s): it is held at zero velocity, the others fly the ring without it and keep
    their separation; back to a fast link, it rejoins. Every vehicle lands."""
    cfg, specs = sim_layout(3, ports=free_udp_ports(4))
    r_s = cfg.mission.pipeline.r_s

    async def go(swarm):
        hosts, links, flight, watch = await airborne(cfg)
        try:
            await flight.fly(8.0)
            c2 = swarm.vehicle(links["c2"].cfg.system_id)
            swarm.call(lambda: c2.set_faults(latency=0.2))
            since = len(watch.records)
            await _fly_until(flight, lambda: "c2" in flight.control.blind)
            assert "c2" in flight.control.blind, watch.last.vehicles[1]
            await flight.fly(4.0)
            held = [r for r in watch.records[since:] if not r.active[1]]
            assert len(held) > 60
            assert all(np.array_equal(r.commands[1], np.zeros(3)) for r in held if r.sent)
            assert all(r.active[0] and r.active[2] for r in held)
            speed = np.linalg.norm(swarm.call(lambda: c2.autopilot.velocity))
            assert speed < 0.3, speed  # PX4 brakes to the zero setpoint and holds
            assert any("c2: telemetry" in t and "held at zero velocity" in t
                       for t in watch.texts())
            swarm.call(lambda: c2.set_faults(latency=0.0))
            await _fly_until(flight, lambda: "c2" not in flight.control.blind)
            await flight.fly(2.0)
            assert watch.last.active.all()
            assert any("c2: telemetry fresh again" in t for t in watch.texts())
            assert min(r.min_separation for r in watch.records[since:]) >= 2 * r_s
            summary = flight.summary()
            assert summary["blind_holds"] == 1 and summary["blind_vehicle_ticks"] >= len(held)
            await flight.land_all()
            await flight.safe_ending()
            assert {o.state for o in flight.outcomes} == {"landed"}, flight.outcomes
        finally:
            flight.close()
            await close_all(hosts, links)

    with SimSwarm(specs) as swarm:
        asyncio.run(go(swarm))


def test_a_target_seen_late_stops_the_chase_and_is_held_not_landed():
    cfg, specs = sim_layout(2, ports=free_udp_ports(3))

    async def go(swarm):
        hosts, links, flight, watch = await airborne(cfg)
        try:
            await flight.fly(4.0)
            target = swarm.vehicle(links["target"].cfg.system_id)
            swarm.call(lambda: target.set_faults(latency=0.25))
            await _fly_until(flight, lambda: "target" in flight.control.blind)
            assert "target" in flight.control.blind
            await flight.fly(2.0)
            r = watch.last
            assert not r.target_known  # the capture UAVs hover (search)
            assert np.array_equal(r.target_command, np.zeros(3))  # held, not flown away
            assert "target" not in flight.faulted  # not lost: not landed
            assert links["target"].armed and links["target"].flight_mode == FlightMode.OFFBOARD
            assert any("the capture UAVs hover until it is fresh, the target is held" in t
                       for t in watch.texts())
            swarm.call(lambda: target.set_faults(latency=0.0))
            await _fly_until(flight, lambda: "target" not in flight.control.blind)
            await flight.fly(1.0)
            assert watch.last.target_known
            assert np.isfinite(watch.last.target_command).all()
            await flight.land_all()
            await flight.safe_ending()
            assert {o.state for o in flight.outcomes} == {"landed"}, flight.outcomes
        finally:
            flight.close()
            await close_all(hosts, links)

    with SimSwarm(specs) as swarm:
        asyncio.run(go(swarm))


class _Slow:
    """An observer that makes `ticks` control ticks take `seconds` (a starved machine)."""

    def __init__(self, ticks: int, seconds: float) -> None:
        self.ticks, self.seconds = ticks, seconds

    def on_tick(self, record) -> None:
        if self.ticks > 0:
            self.ticks -= 1
            time.sleep(self.seconds)

    def on_event(self, event) -> None:
        pass

    def on_status(self, mode, vehicles) -> None:
        pass


def test_a_starved_control_loop_holds_every_vehicle():
    """Ticks 0.08 s long (the period is 0.03 s), far shorter than the watchdog's (0.6 s
    here, so that a busy machine's own stalls on top do not trip it): the watchdog never
    trips, but the loop misses ticks, so the flight holds every vehicle (PX4's Hold) and
    says so; the hold stands until the operator resumes."""
    cfg, specs = sim_layout(2, ports=free_udp_ports(3))
    cfg = dataclasses.replace(cfg, flight=dataclasses.replace(cfg.flight,
                                                              watchdog_timeout=0.6))

    async def go():
        hosts, links, flight, watch = await airborne(cfg)
        try:
            await flight.fly(2.0)
            flight.observe(_Slow(10, 0.08))
            await flight.fly(3.0)
            assert flight.mode == Mode.HOLDING
            assert flight.watchdog.stalls == 0
            assert any("control loop starved" in t for t in watch.texts())
            deadline = time.monotonic() + 8.0  # PX4 reports its mode at 1 Hz
            while (not all(v.flight_mode == FlightMode.HOLD for v in links.values())
                   and time.monotonic() < deadline):
                await asyncio.sleep(0.1)
            assert all(v.flight_mode == FlightMode.HOLD for v in links.values())
            summary = flight.summary()
            assert summary["starved_holds"] == 1
            assert summary["watchdog_hold_unresolved"].startswith("held at")
            await flight.land_all()
            await flight.safe_ending()
            assert {o.state for o in flight.outcomes} == {"landed"}, flight.outcomes
        finally:
            flight.close()
            await close_all(hosts, links)

    with SimSwarm(specs):
        asyncio.run(go())
