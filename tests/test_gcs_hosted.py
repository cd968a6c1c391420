"""Link processes (gcs/flight/hosted.py, gcs/flight/link_process.py) and the streams the
ground station asks of every vehicle (gcs/flight/streams.py), on simulated PX4 vehicles
over loopback with real MAVSDK 4.

The flights themselves run on link processes everywhere (tests/test_gcs_flight.py,
test_fault_matrix.py); here: what crosses the process boundary, and what happens when
one side of it dies or stops."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time

from conftest_sitl import airborne, free_base_port, free_udp_ports

from gcs.cli.run import sim_layout
from gcs.flight.hosted import connect_hosted, process_groups
from gcs.flight.link import CommandError, LinkError, close_all
from gcs.flight.streams import OFF, stream_rates
from sitl.swarm import SimSwarm
from sitl.telemetry import STREAMS


def test_the_simulated_vehicle_streams_px4s_set_until_asked_otherwise():
    """PX4's onboard-mode set at PX4's rates (what loads a ground station), then the
    rates the ground station asks for; a stream PX4 will not change is refused, as PX4
    refuses it."""
    cfg, specs = sim_layout(1, ports=free_udp_ports(2))

    async def go(swarm):
        v = swarm.vehicle(1)
        rates = swarm.call(v.stream_rates)
        assert sum(rates.values()) > 380  # PX4 SIH: about 400 messages a second
        for name in ("ATTITUDE", "HIGHRES_IMU", "ODOMETRY", "GLOBAL_POSITION_INT"):
            assert rates[name] >= 30, (name, rates[name])
        hosts, links = await connect_hosted(cfg)
        try:
            asked = stream_rates(50.0, 10.0, quiet=True)
            assert await links["c1"].request_streams(asked) == []
            rates = swarm.call(v.stream_rates)
            assert rates["LOCAL_POSITION_NED"] == 50.0 and rates["ATTITUDE_QUATERNION"] == 10.0
            assert all(rates[name] == 0.0 for name in OFF if name in STREAMS)
            assert sum(rates.values()) < 80
            assert await links["c1"].request_streams({"MISSION_CURRENT": 0.0}) == [
                "MISSION_CURRENT"]
        finally:
            await close_all(hosts, links)

    with SimSwarm(specs) as swarm:
        asyncio.run(go(swarm))


def test_links_are_spread_over_processes_keeping_shared_ports_together():
    cfg, _ = sim_layout(12)  # PX4 SITL's layout: instances 10.. share one port
    groups = process_groups(cfg, isolated=False)
    assert all(sum(map(len, g)) <= 8 for g in groups)
    sharing = [v.name for v in cfg.linked if v.url.endswith(":14549")]
    assert any({v.name for inst in g for v in inst} >= set(sharing) for g in groups)
    assert sorted(v.name for g in groups for inst in g for v in inst) == sorted(
        v.name for v in cfg.linked)
    isolated = process_groups(cfg, isolated=True)  # with mocap: an instance per URL
    assert all(len({v.url for v in inst}) == 1 for g in isolated for inst in g)


def test_a_vehicle_not_found_is_named_and_every_link_process_stops():
    cfg, specs = sim_layout(2, ports=free_udp_ports(3))

    async def go():
        try:
            await connect_hosted(cfg, timeout=2.0)
        except LinkError as e:
            return str(e)
        raise AssertionError("connected to a vehicle that is not there")

    with SimSwarm(specs[:2]):  # the target never starts
        text = asyncio.run(go())
    assert "target (system id 3" in text and "not found" in text
    assert not _link_processes(os.getpid())


def test_a_link_process_that_dies_silences_its_vehicles_and_px4_lands_them():
    """The process running a vehicle's MAVSDK is killed mid-flight: its setpoints stop,
    so PX4's offboard-loss failsafe (Land, with the parameters pre-flight writes) lands
    every vehicle; the flight sees them silent, its commands fail as CommandError, and
    the ending names them left to their failsafe."""
    cfg, specs = sim_layout(2, ports=free_udp_ports(3))

    async def go(swarm):
        hosts, links, flight, watch = await airborne(cfg)
        try:
            await flight.fly(3.0)
            (host,) = hosts
            os.kill(host.process.pid, signal.SIGKILL)
            await flight.fly(3.0)
            assert host.dead
            assert all(not r.active.any() for r in watch.records[-5:])
            try:
                await links["c1"].land()
                raise AssertionError("a command to a dead link process went through")
            except CommandError as e:
                assert "link process ended" in str(e)
            await flight.land_all()
            await flight.safe_ending()
            assert {o.state for o in flight.outcomes} == {"left to failsafe"}, flight.outcomes
            truth = [swarm.vehicle(s.sysid) for s in specs]
            deadline = time.monotonic() + 40
            while any(swarm.call(lambda v=v: v.autopilot.armed) for v in truth):
                assert time.monotonic() < deadline, "PX4's failsafe did not land them"
                await asyncio.sleep(0.5)
            assert all(swarm.call(lambda v=v: v.autopilot.position[2]) < 0.1 for v in truth)
        finally:
            flight.close()
            await close_all(hosts, links)

    with SimSwarm(specs) as swarm:
        asyncio.run(go(swarm))


def test_a_stopped_ground_station_is_held_by_its_link_process_and_a_killed_one_takes_it_along(
        tmp_path):
    """SIGSTOP stops the flight but not its link process, which would go on re-sending the
    last setpoint: it holds every vehicle in Offboard (PX4's Hold) once the flight's beats
    stop. SIGKILL then takes the link process with it (no MAVSDK left re-sending), and
    the recorder's process finishes the file."""
    base = free_base_port(3)
    cfg_path, states = tmp_path / "swarm.toml", tmp_path / "states.jsonl"
    sitl = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "sitl", "--vehicles", "3", "--base-port", str(base),
         "--config-out", str(cfg_path), "--states", str(states), "--boot-time", "0.3"],
        stdout=(tmp_path / "sitl.log").open("w"), stderr=subprocess.STDOUT, cwd=tmp_path)
    fly = None
    try:
        assert _wait(lambda: cfg_path.exists() and states.exists(), 60)
        fly = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "fly", str(cfg_path), "--headless", "--json",
             "--duration", "60", "--set-params", "--record", str(tmp_path / "f.mcap")],
            stdout=(tmp_path / "fly.json").open("w"), stderr=(tmp_path / "fly.err").open("w"),
            cwd=tmp_path)
        assert _wait(lambda: _modes(states) == ["OFFBOARD"] * 3, 60), (
            (tmp_path / "fly.err").read_text()[-2000:])
        time.sleep(1.0)
        children = _link_processes(fly.pid)
        assert children, "no link process"
        fly.send_signal(signal.SIGSTOP)
        assert _wait(lambda: _modes(states) == ["HOLD"] * 3, 10), _modes(states)
        fly.kill()
        fly.wait(10)
        assert _wait(lambda: not any(_alive(p) for p in children), 10)
    finally:
        if fly is not None and fly.poll() is None:
            fly.kill()
        sitl.send_signal(signal.SIGINT)
        sitl.wait(20)
    from gcs.log.reader import read_recording

    assert _wait(lambda: not read_recording(tmp_path / "f.mcap").truncated, 30)


# -- helpers ---------------------------------------------------------------------------------


def _wait(pred, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.25)
    return False


def _modes(path) -> list[str]:
    import json

    lines = [x for x in path.read_text().splitlines() if x.strip()] if path.exists() else []
    try:
        return [v["mode"] for v in json.loads(lines[-1])["vehicles"]] if lines else []
    except json.JSONDecodeError:
        return []


def _link_processes(parent: int) -> list[int]:
    """The link processes (multiprocessing children running gcs.flight.link_process) of
    `parent`."""
    out = []
    for p in os.listdir("/proc"):
        if not p.isdigit():
            continue
        try:
            stat = open(f"/proc/{p}/stat").read()
            if int(stat[stat.rindex(")") + 2:].split()[1]) != parent:
                continue
            if b"spawn_main" in open(f"/proc/{p}/cmdline", "rb").read():
                out.append(int(p))
        except (OSError, ValueError):
            continue
    return out


def _alive(pid: int) -> bool:
    try:
        stat = open(f"/proc/{pid}/stat").read()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] != "Z"
