"""The ground station end to end: simulated PX4 vehicles over loopback, real MAVSDK 4.

One flight carries the long checks in order (capture, a link cut and the ring of three,
a stalled loop and the watchdog, land-all); kill-all, the operator's start and Ctrl-C fly
on their own. The fault matrix (every other way a flight can end) is test_fault_matrix.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from conftest_sitl import Watch, airborne, free_base_port, free_udp_ports
from mavsdk.plugins.telemetry import FlightMode

from gcs.cli.run import sim_layout
from gcs.flight.lifecycle import Flight
from gcs.flight.link import close_all, connect
from gcs.flight.modes import Mode
from gcs.log.reader import read_recording
from mission.capture import LOST, gap_error
from sitl.swarm import SimSwarm


def test_capture_link_loss_watchdog_and_land_all():
    cfg, specs = sim_layout(4, ports=free_udp_ports(5))
    r_s = cfg.mission.pipeline.r_s

    async def go(swarm):
        instances, links, flight, watch = await airborne(cfg)
        try:
            # 1. Capture (SPEC.md's success) within 60 s of mission flight, no pair too close.
            await flight.fly(60.0, stop_on_capture=True)
            assert flight.metrics.captured, flight.summary()
            assert flight.metrics.min_separation >= 2 * r_s
            # 2. Cut one capture vehicle's link: it leaves, the three re-form an even ring.
            # Its link comes back while PX4's failsafe lands it: it stays out (it used to
            # rejoin, counted in the ring while descending in Land), an obstacle moving as
            # its telemetry says, and is landed.
            c1 = swarm.vehicle(links["c1"].cfg.system_id)
            swarm.call(c1.cut_link)
            for _ in range(30):  # it leaves after link_timeout
                await flight.fly(0.1)
                if "c1" in flight.faulted:
                    break
            assert not watch.last.active[0] and "c1" in flight.faulted
            swarm.call(c1.restore_link)
            since = len(watch.records)
            await flight.fly(12.0)
            # landed and disarmed (PX4 then shows the mode it was in before, Offboard)
            assert not links["c1"].armed and not links["c1"].in_air
            assert any("c1: PX4 left Offboard for LAND" in t for t in watch.texts())
            after = watch.records[since:]
            assert not any(r.active[0] for r in after)
            assert any("c1 is heard again" in t for t in watch.texts())
            heard = [r for r in after if r.vehicles[0].age <= cfg.flight.link_timeout]
            assert heard and all(np.allclose(r.velocities[0], r.vehicles[0].velocity)
                                 for r in heard)
            assert min(r.velocities[0][2] for r in heard) < -0.2  # seen descending
            r = watch.last
            assert r.out.phase[0] == LOST
            three = np.array(r.positions[1:])
            assert gap_error(three, np.ones(3, bool), np.array(r.target_position)) < 0.2
            d = np.linalg.norm(three - r.target_position, axis=1)
            assert (np.abs(d - cfg.mission.pipeline.r_l) <= cfg.mission.pipeline.r_x).all()
            assert any("c1 left the mission" in t for t in watch.texts())
            # the record is immutable: an observer cannot change what others read
            assert not r.positions.flags.writeable and not r.commands.flags.writeable
            # 2b. The target we fly goes silent and comes back: the UAVs hover meanwhile;
            # it is flown no more (no strategy command), and landed.
            target = swarm.vehicle(links["target"].cfg.system_id)
            swarm.call(target.cut_link)
            for _ in range(30):
                await flight.fly(0.1)
                if "target" in flight.faulted:
                    break
            assert not watch.last.target_known
            swarm.call(target.restore_link)
            since = len(watch.records)
            await flight.fly(8.0)
            assert any("target is heard again" in t for t in watch.texts())
            assert all(np.isnan(r.target_command).all() for r in watch.records[since:])
            assert watch.last.target_known  # the UAVs chase it down as it lands
            assert not links["target"].armed and not links["target"].in_air
            # 3. A stalled loop: the watchdog holds every vehicle in Offboard.
            loop = asyncio.get_running_loop()
            loop.call_later(0.5, time.sleep, 1.0)  # the event loop blocks for 1 s
            await flight.fly(2.0)
            assert flight.mode == Mode.HOLDING
            assert any("watchdog holds" in t for t in watch.texts())
            flown = [v for v in links.values() if v.name not in ("c1", "target")]
            deadline = time.monotonic() + 8.0  # PX4 reports the mode in its 1 Hz heartbeat
            while (not all(v.flight_mode == FlightMode.HOLD for v in flown)
                   and time.monotonic() < deadline):
                await asyncio.sleep(0.1)
            assert all(v.flight_mode == FlightMode.HOLD for v in flown), [
                (v.name, v.flight_mode_name()) for v in flown]
            assert flight.summary()["watchdog_hold_unresolved"].startswith("held at")
            # 4. Land all reaches every vehicle (a vehicle silent to the end is left to its
            # failsafe: tests/test_fault_matrix.py).
            await flight.land_all()
            await flight.safe_ending()
            states = {o.name: o.state for o in flight.outcomes}
            assert states == {"c1": "landed", "c2": "landed", "c3": "landed",
                              "c4": "landed", "target": "landed"}, flight.outcomes
            summary = flight.summary()
            # The 1 s stall is an overrun (a loaded machine may add some: not bounded here).
            assert summary["overruns"] >= 1 and summary["captured"], summary["overruns"]
        finally:
            flight.close()
            await close_all(instances, links)

    with SimSwarm(specs) as swarm:
        asyncio.run(go(swarm))


def test_kill_all_needs_confirmation_and_reaches_every_vehicle():
    cfg, specs = sim_layout(2, ports=free_udp_ports(3))

    async def go():
        instances, links, flight, _ = await airborne(cfg)
        try:
            try:
                await flight.kill_all()
                raise AssertionError("kill without confirmation went through")
            except PermissionError:
                pass
            assert all(v.armed for v in links.values())
            await flight.kill_all(confirm=True)
            await flight.safe_ending()
            assert {o.state for o in flight.outcomes} == {"disarmed"}
            assert all("killed by the operator" in o.what for o in flight.outcomes)
        finally:
            flight.close()
            await close_all(instances, links)

    with SimSwarm(specs):
        asyncio.run(go())


def test_take_off_waits_for_the_operators_start():
    cfg, specs = sim_layout(1, ports=free_udp_ports(2))

    async def go():
        instances, links = await connect(cfg)
        flight = Flight(cfg, links, log=None)
        try:
            run = asyncio.create_task(flight.run(5.0, wait_start=True))
            await asyncio.sleep(3.0)
            assert not run.done() and not any(v.armed for v in links.values())
            assert flight.mode == Mode.PREFLIGHT
            await flight.start()
            outcomes = await asyncio.wait_for(run, 90)
            assert {o.state for o in outcomes} == {"landed"}, outcomes
        finally:
            await close_all(instances, links)

    with SimSwarm(specs):
        asyncio.run(go())


def test_ctrl_c_lands_all_and_waits_for_disarm(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1]),
                                          os.environ.get("PYTHONPATH", "")])}
    p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "sim", "--pursuers", "2",
                          "--headless", "--base-port", str(free_base_port(3))],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                         cwd=tmp_path)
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
    assert "SIGINT: landing all" in text and "Traceback" not in text
    assert text.count(" landed ") >= 3  # every vehicle's outcome: landed
    # the run was recorded (by default, under recordings/), and the file was finished
    (path,) = (tmp_path / "recordings").glob("sim-*.mcap")
    rec = read_recording(path)
    assert not rec.truncated and len(rec) > 50
    assert any("SIGINT" in text for _, _, text in rec.events)


def test_one_shared_port_vehicles_told_apart_by_system_id():
    port = free_udp_ports(1)[0]
    cfg, specs = sim_layout(2, ports=[port] * 3)
    assert len({v.url for v in cfg.vehicles}) == 1

    async def go():
        instances, links = await connect(cfg)
        try:
            flight = Flight(cfg, links, log=None)
            assert await flight.preflight() == []
            flight.close()
            # Each link reports its own vehicle: spawns differ by metres.
            pos = {n: v.position for n, v in links.items()}
            assert np.linalg.norm(pos["c1"] - pos["c2"]) > 1.5
            assert np.linalg.norm(pos["c1"] - pos["target"]) > 5
        finally:
            await close_all(instances, links)

    with SimSwarm(specs):
        asyncio.run(go())


def test_missing_vehicle_is_reported_by_name():
    from gcs.flight.link import LinkError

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

    from gcs.config import WorldConfig
    from mission.frames import GeoRef

    cfg, specs = sim_layout(2, ports=free_udp_ports(3))
    g = GeoRef()
    cfg = dataclasses.replace(
        cfg, world=WorldConfig(g.lat_deg, g.lon_deg, g.alt_m),
        vehicles=tuple(dataclasses.replace(v, origin="home") for v in cfg.vehicles))

    async def go():
        instances, links = await connect(cfg)
        try:
            flight = Flight(cfg, links, log=None)
            assert await flight.preflight() == []
            flight.close()
            for spec, v in zip(specs, cfg.vehicles, strict=True):
                assert np.linalg.norm(links[v.name].position - np.array(spec.spawn)) < 0.1
        finally:
            await close_all(instances, links)

    with SimSwarm(specs, g):
        asyncio.run(go())


def test_a_faulted_vehicle_is_only_landed_or_killed():
    """A vehicle out of the mission after a fault (its mocap lost: landing) is not pulled
    back into offboard, hold or return by the operator's commands or the watchdog."""
    from types import SimpleNamespace

    cfg, _ = sim_layout(2, ports=[1, 2, 3])
    calls: list[tuple[str, str]] = []

    def link(name):
        def act(what):
            async def run():
                calls.append((name, what))
            return run

        return SimpleNamespace(name=name, **{a: act(a) for a in
                                             ("hold", "land", "return_to_launch", "kill")})

    links = {v.name: link(v.name) for v in cfg.vehicles}
    flight = Flight(cfg, links, log=None)
    flight.control.faulted["c1"] = "mocap lost"
    assert [v.name for v in flight._flown()] == ["c1", "c2", "target"]
    assert [v.name for v in flight._flown(faulted=False)] == ["c2", "target"]

    async def go():
        flight.machine.mode = Mode.FLYING
        await flight.hold_all()
        await flight.return_all()
        await flight.land_all()
        await flight.kill_all(confirm=True)

    asyncio.run(go())
    reached = {what: {n for n, w in calls if w == what} for _, what in calls}
    assert reached["hold"] == reached["return_to_launch"] == {"c2", "target"}
    assert reached["land"] == reached["kill"] == {"c1", "c2", "target"}


class Px4Link:
    """What `Flight` asks of one vehicle's link, with PX4's answers scripted: land is
    obeyed or refused, hold refused; stopping the setpoints hands it to the offboard-loss
    failsafe, which lands it."""

    def __init__(self, name: str, obeys_land: bool, armed: bool = True) -> None:
        self.name, self.obeys_land = name, obeys_land
        self.armed, self.in_air, self.mode = armed, armed, "OFFBOARD"
        self.calls: list[str] = []

    def flight_mode_name(self) -> str:
        return self.mode

    def age(self, now=None) -> float:
        return 0.0

    def connected(self) -> bool:
        return True

    def send_velocity(self, v) -> None:
        self.calls.append("setpoint")

    async def land(self) -> None:
        self.calls.append("land")
        if self.obeys_land:
            self.mode = "LAND"
            self._down_soon()

    async def hold(self) -> None:
        self.calls.append("hold")

    async def stop_offboard(self) -> None:
        self.calls.append("stop")
        self._down_soon()  # PX4's offboard-loss failsafe

    def _down_soon(self) -> None:
        async def down():
            await asyncio.sleep(0.3)
            self.armed = self.in_air = False
        self._task = asyncio.get_running_loop().create_task(down())


def test_a_vehicle_heard_again_is_landed_once_and_the_ending_does_not_undo_it(monkeypatch):
    """Heard again after a silence (tests above: in the flight), a vehicle still armed in
    Offboard is landed; one that refuses land and hold has its setpoints stopped, and the
    safe ending, meanwhile, must not restart them (a zero setpoint within PX4's
    offboard-loss timeout would keep it hovering) and waits for that landing. One heard
    again disarmed is sent nothing."""
    import gcs.flight.lifecycle as lifecycle

    monkeypatch.setattr(lifecycle, "MODE_SEEN", 0.2)
    cfg, _ = sim_layout(2, ports=[1, 2, 3])
    obeys = Px4Link("c1", obeys_land=True)
    deaf = Px4Link("c2", obeys_land=False)
    down = Px4Link("target", obeys_land=True, armed=False)
    flight = Flight(cfg, {"c1": obeys, "c2": deaf, "target": down}, log=None)

    async def go():
        for link in (obeys, deaf, down):
            flight._lost(link, heard=True)
        await asyncio.sleep(0)
        assert flight._landing_task(deaf) is not None
        while "stop" not in deaf.calls:  # refused land and hold: handed to the failsafe
            await asyncio.sleep(0.05)
        stopped = len(deaf.calls)
        flight._stop_all([obeys, deaf])  # what hold/land all and the ending send
        await asyncio.gather(*(flight._end(v) for v in (obeys, deaf, down)))
        assert "setpoint" not in deaf.calls[stopped:]
        assert flight._landing_task(deaf) is None  # the ending waited for it

    asyncio.run(go())
    assert obeys.calls[:2] == ["setpoint", "land"] and "hold" not in obeys.calls
    assert deaf.calls.count("land") == lifecycle.LAND_TRIES and "hold" in deaf.calls
    assert not deaf.armed and "landed by its failsafe" in flight._notes["c2"]
    assert down.calls == [] and flight._notes["target"] == ["out of the mission, heard: disarmed"]


def test_modes_refuse_transitions_the_table_does_not_allow():
    from gcs.flight.modes import ModeMachine

    seen = []
    m = ModeMachine(lambda a, b: seen.append((a, b)))
    assert not m.to(Mode.FLYING)  # no flying straight from pre-flight
    assert m.to(Mode.ARMING) and m.to(Mode.TAKEOFF) and m.to(Mode.OFFBOARD)
    assert m.to(Mode.FLYING) and m.to(Mode.HOLDING) and m.to(Mode.FLYING)
    assert m.to(Mode.LANDING) and not m.to(Mode.FLYING)  # no resume once landing
    assert m.to(Mode.HOLDING)  # but the operator can always hold
    assert m.to(Mode.KILLED) and not m.to(Mode.LANDING) and m.to(Mode.DONE)
    assert not m.to(Mode.PREFLIGHT)
    assert seen[0] == (Mode.PREFLIGHT, Mode.ARMING) and seen[-1][1] == Mode.DONE


def test_watch_sees_status_before_the_first_tick():
    cfg, specs = sim_layout(1, ports=free_udp_ports(2))

    async def go():
        instances, links = await connect(cfg)
        flight = Flight(cfg, links, log=None)
        watch = Watch()
        flight.observe(watch)
        try:
            await flight.preflight()
            await asyncio.sleep(0.3)
            assert watch.status and not watch.records
            mode, vehicles = watch.status[-1]
            assert mode == "preflight" and [v.name for v in vehicles] == ["c1", "target"]
            # a report that fails is turned off and named; the heartbeat beats on
            def broken():
                raise RuntimeError("no mode")
            flight._px4_modes = broken
            await asyncio.sleep(0.3)
            n = len(watch.status)
            await asyncio.sleep(0.3)
            assert len(watch.status) > n, "the heartbeat stopped"
            assert any(e.kind == "fault" and "PX4 mode report stopped" in e.text
                       for e in flight.events)
        finally:
            flight.close()
            await close_all(instances, links)

    with SimSwarm(specs):
        asyncio.run(go())


def test_watchdog_holds_after_a_stall_of_the_whole_process():
    """SIGSTOP freezes the watchdog thread with the loop: if the loop beats first when
    both wake, the silence it ends is still a stall and the vehicles are held."""
    import threading

    from gcs.flight.watchdog import Watchdog

    class Vehicle:
        name = "c1"
        held = threading.Event()

        def flight_mode_name(self):
            return "OFFBOARD"

        def hold_now(self):
            self.held.set()

    t = [0.0]
    stalls = []
    v = Vehicle()
    w = Watchdog(0.2, lambda: [v], stalls.append, lambda *_: None, clock=lambda: t[0])
    w.start()
    try:
        for _ in range(5):  # beating: nothing happens
            t[0] += 0.05
            w.beat()
            time.sleep(0.06)
        assert not stalls and not v.held.is_set()
        t[0] += 0.75  # the whole process stood still 0.75 s; the loop beats first
        w.beat()
        assert v.held.wait(2.0) and len(stalls) == 1 and stalls[0] >= 0.75
    finally:
        w.stop()


def test_px4_taking_a_vehicle_out_of_offboard_is_an_event_with_its_reason():
    """PX4's own geofence lands a vehicle (a failsafe of its own, whatever the ground
    station sends): the flight names it and what PX4 said, not only a mode in the ticks."""
    cfg, specs = sim_layout(2, ports=free_udp_ports(3))

    async def go(swarm):
        instances, links, flight, _ = await airborne(cfg)
        try:
            await flight.fly(1.0)
            v = swarm.vehicle(links["c1"].cfg.system_id)
            swarm.call(v.autopilot.params.set, "GF_MAX_HOR_DIST", 0.5)  # breached at once
            await flight.fly(3.0)  # PX4 reports its mode in its 1 Hz heartbeat
            texts = [e.text for e in flight.events if e.kind == "vehicle"]
            assert any(t.startswith("c1: PX4 left Offboard for LAND")
                       and "geofence breached" in t for t in texts), texts
            assert not any(t.startswith(("c2", "target")) for t in texts), texts
            await flight.land_all()
            await flight.safe_ending()
            assert {o.name: o.state for o in flight.outcomes} == {
                "c1": "landed", "c2": "landed", "target": "landed"}, flight.outcomes
        finally:
            flight.close()
            await close_all(instances, links)

    with SimSwarm(specs) as swarm:
        asyncio.run(go(swarm))


def test_a_slow_link_is_measured_and_the_mission_predicts_over_it():
    """MAVSDK's samples carry no time of their own, so a link 0.1 s slow each way looks
    like fresh telemetry; its TIMESYNC round trip (0.2 s) shows it, and the mission
    predicts that vehicle's state over its age plus the round trip (the tick's
    telemetry_age, what the recording keeps as link_rtt). The other links stay fast. A
    vehicle that never answers is named to the operator once."""
    cfg, specs = sim_layout(1, ports=free_udp_ports(2))

    async def go(swarm):
        # an autopilot that does not answer TIMESYNC (the target): the operator is told
        swarm.vehicle(specs[-1].sysid).answers_timesync = False
        instances, links, flight, watch = await airborne(cfg)
        try:
            await flight.fly(2.5)
            assert links["c1"].link_delay < 0.05, links["c1"].link_delay
            assert watch.last.telemetry_age < 0.1
            swarm.vehicle(links["c1"].cfg.system_id).set_faults(latency=0.1)
            await flight.fly(6.0)  # PINGS_KEPT round trips, one a second
            assert 0.18 < links["c1"].link_delay < 0.3, links["c1"].link_delay
            r = watch.last
            c1 = r.vehicles[0]
            assert c1.age < 0.1 < 0.18 < c1.link_delay  # its callbacks look fresh
            assert r.telemetry_age >= c1.age + c1.link_delay - 1e-9
            await flight.fly(1.0)
            said = [t for t in watch.texts() if "TIMESYNC" in t]
            assert said == ["target does not answer TIMESYNC: its link's delay is not "
                            "measured (its telemetry's age counts from arrival only)"], said
            assert links["target"].link_delay == 0.0
            await flight.land_all()
            await flight.safe_ending()
            assert {o.state for o in flight.outcomes} == {"landed"}, flight.outcomes
        finally:
            flight.close()
            await close_all(instances, links)

    with SimSwarm(specs) as swarm:
        asyncio.run(go(swarm))


def test_a_large_swarm_is_spread_over_mavsdk_instances_keeping_shared_ports_together():
    from gcs.flight.link import PER_INSTANCE, instance_groups

    cfg, _ = sim_layout(32)  # PX4 SITL's layout: instances 10.. share one port
    groups = instance_groups(cfg)
    assert sorted(v.name for g in groups for v in g) == sorted(v.name for v in cfg.linked)
    shared = {v.url for v in cfg.vehicles[9:]}  # base + 9, from instance 9 on
    assert len(shared) == 1 and any({v.url for v in g} == shared and len(g) == 24
                                    for g in groups)
    assert all(len(g) <= PER_INSTANCE for g in groups if shared.isdisjoint(v.url for v in g))
    own, _ = sim_layout(32, ports=list(range(20000, 20033)))
    assert max(len(g) for g in instance_groups(own)) == PER_INSTANCE
    assert len(instance_groups(sim_layout(4)[0])) == 1


def test_a_swarm_in_its_own_process_flies_and_ends_with_its_parent():
    """SwarmProcess: the vehicles answer MAVSDK from another process, ignore the Ctrl-C
    their process group gets (the ground station lands them meanwhile), and a port
    already taken is an OSError at start, as with SimSwarm."""
    from sitl.swarm import SwarmProcess

    ports = free_udp_ports(3)
    cfg, specs = sim_layout(2, ports=ports)

    async def go():
        instances, links = await connect(cfg)
        try:
            flight = Flight(cfg, links, log=None)
            assert await flight.preflight() == []
            flight.close()
        finally:
            await close_all(instances, links)

    with SwarmProcess(specs) as swarm:
        os.kill(swarm._proc.pid, signal.SIGINT)
        asyncio.run(go())
        assert swarm.running
        pid = swarm._proc.pid
    assert not swarm.running
    with contextlib.suppress(ProcessLookupError):  # gone, or a zombie reaped already
        os.kill(pid, 0)
        raise AssertionError("the swarm's process outlived stop()")
    taken = sim_layout(1, ports=free_udp_ports(2))[1]
    import dataclasses
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        busy = [dataclasses.replace(taken[0], local_port=s.getsockname()[1])]
        try:
            SwarmProcess(busy).start()
        except OSError as e:
            assert str(s.getsockname()[1]) in str(e) or "in use" in str(e), e
        else:
            raise AssertionError("a taken port did not raise OSError")


def test_a_vehicle_deaf_to_hold_is_stopped_and_a_resume_cannot_restart_the_ending():
    """Hold all while the swarm pursues at speed, c1 deaf to commands: it cannot switch to
    Hold, but MAVSDK repeats the last setpoint to a vehicle left in Offboard, so it must
    be zero, not its mission speed. Once the safe ending began, resume is refused, and a
    signal lands a landing the operator held."""
    cfg, specs = sim_layout(1, ports=free_udp_ports(2))

    async def go(swarm):
        instances, links, flight, watch = await airborne(cfg)
        try:
            await flight.fly(1.5)  # pursuit: several m/s
            c1 = links["c1"]
            assert np.linalg.norm(c1.velocity[:2]) > 1.0
            swarm.call(lambda: swarm.vehicle(c1.cfg.system_id).set_faults(deaf_commands=True))
            await flight.hold_all()
            assert flight.mode == Mode.HOLDING
            await flight.fly(2.5)  # holding: the tick sends nothing
            assert np.linalg.norm(c1.velocity) < 0.3, c1.velocity
            assert c1.flight_mode_name() == "OFFBOARD"  # it never heard the hold
            assert any("refused hold" in n for n in flight._notes["c1"])
            swarm.call(lambda: swarm.vehicle(c1.cfg.system_id).set_faults(deaf_commands=False))
            ending = asyncio.get_running_loop().create_task(flight.safe_ending())
            await asyncio.sleep(1.0)
            await flight.hold_all()  # the operator holds the landing ...
            await flight.resume()  # ... and cannot resume a flight that is ending
            assert flight.mode == Mode.HOLDING
            assert any("resume: refused" in t and "ending" in t for t in watch.texts())
            flight.signal("SIGINT")  # held while ending: lands them again
            await asyncio.wait_for(ending, 60.0)
            assert {o.name: o.state for o in flight.outcomes} == {
                "c1": "landed", "target": "landed"}, flight.outcomes
        finally:
            flight.close()
            await close_all(instances, links)

    with SimSwarm(specs) as swarm:
        asyncio.run(go(swarm))


def test_a_signal_just_after_the_take_off_command_lands_the_climbing_vehicles():
    """PX4 (its EXTENDED_SYS_STATE behind) can report the ground while a vehicle lifts
    off, and refuses to disarm it: the safe ending must land it, not leave it hovering at
    take-off altitude."""
    from mavsdk.plugins.telemetry import LandedState

    cfg, specs = sim_layout(1, ports=free_udp_ports(2))

    async def go():
        instances, links = await connect(cfg)
        flight = Flight(cfg, links, log=None)
        try:
            assert await flight.preflight(20.0) == []
            await flight.arm()
            climb = asyncio.get_running_loop().create_task(flight.takeoff())
            c1 = links["c1"]
            z0 = float(c1.position[2])
            deadline = time.monotonic() + 10.0
            while c1.position[2] < z0 + 1.0 and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            assert c1.position[2] >= z0 + 1.0  # climbing
            flight.signal("SIGTERM")
            climb.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await climb
            for v in links.values():  # the report of the ground, late
                v.landed_state = LandedState.ON_GROUND
            await flight.safe_ending()
            states = {o.name: o.state for o in flight.outcomes}
            assert set(states.values()) <= {"landed", "disarmed"}, flight.outcomes
            assert all(not v.armed for v in links.values())
        finally:
            flight.close()
            await close_all(instances, links)

    with SimSwarm(specs):
        asyncio.run(go())


def test_an_observer_that_raises_stops_neither_the_heartbeat_nor_the_events():
    """A broken observer (a bug, a full disk) is a fault event, once; the others go on
    hearing, and the heartbeat keeps beating the watchdog."""
    from types import SimpleNamespace

    from gcs.flight.tick import Observer

    cfg, _ = sim_layout(1, ports=[1, 2])
    sample = SimpleNamespace(name="x")
    links = {v.name: SimpleNamespace(name=v.name, sample=lambda now: sample,
                                     flight_mode_name=lambda: "HOLD") for v in cfg.vehicles}
    flight = Flight(cfg, links, log=None)

    class Broken(Observer):
        def on_event(self, e):
            raise OSError("disk full")

        def on_status(self, mode, vehicles):
            raise RuntimeError("bug")

    class Counting(Observer):
        def __init__(self):
            self.events, self.status = [], 0

        def on_event(self, e):
            self.events.append(e.text)

        def on_status(self, mode, vehicles):
            self.status += 1

    good = Counting()
    flight.observe(Broken())
    flight.observe(good)

    async def go():
        flight._running()
        flight.event("operator", "one")
        flight.event("operator", "two")
        await asyncio.sleep(0.5)
        assert not flight._beat.done()  # the heartbeat lives
        flight.close()

    asyncio.run(go())
    faults = [t for t in good.events if "failed" in t]
    assert len(faults) == 2, good.events  # on_event and on_status, once each
    assert "one" in good.events and "two" in good.events and good.status >= 3


def test_mavsdks_log_callback_is_set_once_and_the_one_it_replaced_stays_alive():
    """`mavsdk.log_subscribe` drops the previous callback's ctypes trampoline while
    MAVSDK's threads may still call it (a test run once segfaulted in c_callback when a
    second subscription replaced the first): quiet_mavsdk subscribes once per process
    and keeps what it replaced. In a process of its own, so this one's is not touched."""
    code = """
import gc, weakref, mavsdk, mavsdk.logging as ml
from gcs.flight import link
mavsdk.log_subscribe(lambda *a: False)  # someone else's, first
theirs = weakref.ref(ml._log_callback_ref)
link.quiet_mavsdk()
ours = ml._log_callback_ref
link.quiet_mavsdk()
gc.collect()
assert ml._log_callback_ref is ours, "subscribed again"
assert theirs() is not None, "the replaced callback was freed"
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=Path(__file__).resolve().parent.parent)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
