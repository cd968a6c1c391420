"""The ground station end to end: simulated PX4 vehicles over loopback, real MAVSDK 4.

One flight carries the long checks in order (capture, a link cut and the ring of three,
a stalled loop and the watchdog, land-all); kill-all and Ctrl-C fly on their own.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from conftest_sitl import free_udp_ports
from mavsdk.plugins.telemetry import FlightMode

from gcs.flight import Flight
from gcs.link import connect
from gcs.recording import read_recording
from gcs.run import sim_layout
from mission.capture import LOST, gap_error
from sitl.swarm import SimSwarm


async def _airborne(cfg):
    gcs, links = await connect(cfg)
    flight = Flight(cfg, links, log=None)
    assert await flight.wait_preflight() == []
    # Take-off waits for the operator's start (swarmcap fly with a view).
    go = asyncio.create_task(flight.wait_start())
    await asyncio.sleep(0.2)
    assert not go.done() and not any(v.armed for v in links.values())
    await flight.start()
    await asyncio.wait_for(go, 1.0)
    await flight.takeoff()
    await flight.start_offboard()
    return gcs, links, flight


def _close(gcs, links):
    for v in links.values():
        v.close()
    gcs.destroy()


def test_capture_link_loss_watchdog_and_land_all():
    cfg, specs = sim_layout(4, ports=free_udp_ports(5))
    r_s = cfg.mission.pipeline.r_s

    async def go(swarm):
        gcs, links, flight = await _airborne(cfg)
        try:
            # 1. Capture (SPEC.md's success) within 60 s of mission flight, no pair too close.
            await flight.control(60.0, stop_on_capture=True)
            assert flight.state.captured, flight.summary()
            assert flight.state.min_separation >= 2 * r_s
            # 2. Cut one capture vehicle's link: it leaves, the three re-form an even ring.
            swarm.call(swarm.vehicle(links["c1"].cfg.system_id).cut_link)
            await flight.control(15.0)
            assert flight.state.out.phase[0] == LOST
            s = flight.state
            three = s.positions[1:]
            assert gap_error(three, np.ones(3, bool), s.target) < 0.2
            d = np.linalg.norm(three - s.target, axis=1)
            assert (np.abs(d - cfg.mission.pipeline.r_l) <= cfg.mission.pipeline.r_x).all()
            assert any("c1 left the mission" in e.text for e in s.events)
            # 3. A stalled loop: the watchdog holds every vehicle we fly.
            flight.inject_stall(1.0)
            await flight.control(1.5)
            assert flight.mode == "holding"
            assert any("watchdog holds all" in e.text for e in s.events)
            flown = [v for v in links.values() if v.name != "c1"]
            deadline = time.monotonic() + 8.0  # PX4 reports the mode in its 1 Hz heartbeat
            while (not all(v.flight_mode == FlightMode.HOLD for v in flown)
                   and time.monotonic() < deadline):
                await asyncio.sleep(0.1)
            assert all(v.flight_mode == FlightMode.HOLD for v in flown), (
                flight.modes(), [e.text for e in s.events])
            # 4. Land all reaches every vehicle still linked.
            await flight.land_all()
            assert await flight.wait_disarmed(40.0)
            summary = flight.summary()
            assert summary["overruns"] <= 1 and summary["captured"]
        finally:
            _close(gcs, links)

    with SimSwarm(specs) as swarm:
        asyncio.run(go(swarm))


def test_kill_all_needs_confirmation_and_reaches_every_vehicle():
    cfg, specs = sim_layout(2, ports=free_udp_ports(3))

    async def go():
        gcs, links, flight = await _airborne(cfg)
        try:
            try:
                await flight.kill_all()
                raise AssertionError("kill without confirmation went through")
            except PermissionError:
                pass
            assert all(v.armed for v in links.values())
            await flight.kill_all(confirm=True)
            assert await flight.wait_disarmed(5.0)
        finally:
            _close(gcs, links)

    with SimSwarm(specs):
        asyncio.run(go())


def test_ctrl_c_lands_all_and_waits_for_disarm(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1]),
                                          os.environ.get("PYTHONPATH", "")])}
    p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "sim", "--pursuers", "2",
                          "--headless"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, env=env, cwd=tmp_path)
    lines = []
    deadline = time.monotonic() + 60
    for line in p.stdout:
        lines.append(line)
        if "offboard started" in line or time.monotonic() > deadline:
            break
    time.sleep(3.0)
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=90)
    text = "".join(lines) + out
    assert p.returncode == 0, text
    assert "Ctrl-C: landing all" in text and "all disarmed" in text
    # the run was recorded (by default, under recordings/), and the file was finished
    (path,) = (tmp_path / "recordings").glob("sim-*.mcap")
    rec = read_recording(path)
    assert not rec.truncated and len(rec) > 50
    assert any("Ctrl-C" in text for _, _, text in rec.events)


def test_one_shared_port_vehicles_told_apart_by_system_id():
    port = free_udp_ports(1)[0]
    cfg, specs = sim_layout(2, ports=[port] * 3)
    assert len({v.url for v in cfg.vehicles}) == 1

    async def go():
        gcs, links = await connect(cfg)
        try:
            flight = Flight(cfg, links, log=None)
            assert await flight.wait_preflight() == []
            # Each link reports its own vehicle: spawns differ by metres.
            pos = {n: v.position for n, v in links.items()}
            assert np.linalg.norm(pos["c1"] - pos["c2"]) > 1.5
            assert np.linalg.norm(pos["c1"] - pos["target"]) > 5
        finally:
            _close(gcs, links)

    with SimSwarm(specs):
        asyncio.run(go())


def test_missing_vehicle_is_reported_by_name():
    from gcs.link import LinkError

    cfg, specs = sim_layout(2, ports=free_udp_ports(3))

    async def go():
        try:
            await connect(cfg, timeout=2.0)
        except LinkError as e:
            return str(e)
        raise AssertionError("connected to a vehicle that is not there")

    with SimSwarm(specs[:2]):  # the target never starts
        text = asyncio.run(go())
    assert "target (system id 3" in text and "not found" in text


def test_origin_from_home_position_places_each_vehicle():
    import dataclasses

    from sitl.frames import GeoRef

    cfg, specs = sim_layout(2, ports=free_udp_ports(3))
    g = GeoRef()
    cfg = dataclasses.replace(
        cfg, world=(g.lat_deg, g.lon_deg, g.alt_m),
        vehicles=tuple(dataclasses.replace(v, origin="home") for v in cfg.vehicles))

    async def go():
        gcs, links = await connect(cfg)
        try:
            flight = Flight(cfg, links, log=None)
            assert await flight.wait_preflight() == []
            for spec, v in zip(specs, cfg.vehicles, strict=True):
                assert np.linalg.norm(links[v.name].position - np.array(spec.spawn)) < 0.1
        finally:
            _close(gcs, links)

    with SimSwarm(specs, g):
        asyncio.run(go())


def test_a_faulted_vehicle_is_only_landed_or_killed():
    """A vehicle out of the mission after a fault (its mocap lost: landing) is not pulled
    back into offboard, hold or return by the operator's commands or the watchdog."""
    from types import SimpleNamespace

    cfg, _ = sim_layout(2, ports=[1, 2, 3])
    calls: list[tuple[str, str]] = []

    def link(name):
        async def act(what):
            calls.append((name, what))

        action = SimpleNamespace(**{a: (lambda a=a: act(a)) for a in
                                    ("hold", "land", "return_to_launch", "kill")})
        return SimpleNamespace(name=name, action=action)

    links = {v.name: link(v.name) for v in cfg.vehicles}
    flight = Flight(cfg, links, log=None)
    flight.faulted.add("c1")
    assert [v.name for v in flight._flown()] == ["c1", "c2", "target"]
    assert [v.name for v in flight._flown(faulted=False)] == ["c2", "target"]

    async def go():
        await flight.hold_all()
        await flight.return_all()
        await flight.land_all()
        await flight.kill_all(confirm=True)

    asyncio.run(go())
    reached = {what: {n for n, w in calls if w == what} for _, what in calls}
    assert reached["hold"] == reached["return_to_launch"] == {"c2", "target"}
    assert reached["land"] == reached["kill"] == {"c1", "c2", "target"}
