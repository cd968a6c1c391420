"""The simulated PX4 swarm flown by real MAVSDK 4 (mavsdk.asyncio) over loopback UDP.

Every test starts its own SimSwarm on free ports; the vehicles send to 127.0.0.1 and
MAVSDK listens on udpin://127.0.0.1:PORT. Mode changes are confirmed from HEARTBEAT
(MAVSDK's flight_mode), which PX4 sends at 1 Hz: waits allow for it.
"""

from __future__ import annotations

import asyncio
import json
import math
import time

import numpy as np
import pytest
from conftest_sitl import free_udp_ports, ground_station, wait_until
from mavsdk.asyncio.plugins.action import ActionError, ActionResult
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkMessage
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.offboard import (
    OffboardError,
    OffboardResult,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState

from mission.frames import GeoRef
from mission.vehicle import VehicleModel
from sitl.faults import Faults
from sitl.modes import Mode
from sitl.params import PARAMS
from sitl.spec import VehicleSpec
from sitl.swarm import SimSwarm

FAST = {"MPC_LAND_SPEED": 1.5}  # land faster than PX4's 0.7 m/s to keep the tests short


def spec(instance: int, port: int, **kw) -> VehicleSpec:
    kw.setdefault("boot_time", 0.3)
    return VehicleSpec(instance=instance, remote_port=port, local_port=0, **kw)


async def mode_is(link, mode: FlightMode, timeout: float = 3.0) -> None:
    async def check():
        return await link.telemetry.flight_mode() == mode
    await wait_until(check, timeout, what=f"flight mode {mode.name}")


async def retry(call, attempts: int = 3):
    """A command retried on timeout, as a ground station must on a lossy link."""
    for i in range(attempts):
        try:
            return await call()
        except ActionError as e:
            if e.result != ActionResult.TIMEOUT or i == attempts - 1:
                raise


def expected_motion(cmd_enu, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Displacement and velocity of the calibrated model after `seconds` of cmd from hover."""
    m = VehicleModel()
    m.reset(np.zeros(3))
    for _ in range(int(round(seconds / 0.01))):
        m.step(np.asarray(cmd_enu, float), 0.01)
    return m.pos[0].copy(), m.vel[0].copy()


async def fly_one(link, spawn_east: float, georef: GeoRef) -> None:
    tel, act, off = link.telemetry, link.action, link.offboard
    await wait_until(tel.health_all_ok, 5.0, what="health")
    health = await tel.health()
    assert health.is_local_position_ok and health.is_global_position_ok
    assert health.is_home_position_ok and health.is_armable
    # Local NED starts at the vehicle's own origin; the global position shows the spawn.
    pv = await tel.position_velocity_ned()
    assert abs(pv.position.north_m) < 1e-3 and abs(pv.position.east_m) < 1e-3
    pos = await tel.position()
    east, north, _ = georef.to_enu(pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m)
    assert east == pytest.approx(spawn_east, abs=0.05) and abs(north) < 0.05

    await act.arm()
    await wait_until(tel.armed, 3.0, what="armed")
    await act.takeoff()

    async def at_altitude():
        p = await tel.position()
        return p.relative_altitude_m > 2.3 and await tel.flight_mode() == FlightMode.HOLD
    await wait_until(at_altitude, 8.0, what="takeoff to 2.5 m, then Hold")
    assert await tel.in_air()

    with pytest.raises(OffboardError) as no_setpoint:  # MAVSDK's own check
        await off.start()
    assert no_setpoint.value.result == OffboardResult.NO_SETPOINT_SET
    await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))  # prime
    await off.start()
    await mode_is(link, FlightMode.OFFBOARD)

    # 1 m/s north for 3 s: the position follows the calibrated response, lag and deficit.
    p0 = (await tel.position_velocity_ned()).position
    await off.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
    t0 = time.monotonic()
    await asyncio.sleep(3.0 - (time.monotonic() - t0))
    pv = await tel.position_velocity_ned()
    want_pos, want_vel = expected_motion([0.0, 1.0, 0.0], 3.0)
    moved = pv.position.north_m - p0.north_m
    assert moved == pytest.approx(want_pos[1], abs=0.2)
    assert pv.velocity.north_m_s == pytest.approx(want_vel[1], abs=0.1)
    assert pv.velocity.north_m_s < 0.9  # the steady deficit is still there after 3 s
    assert abs(pv.position.east_m - p0.east_m) < 0.1

    # A position setpoint (local NED) brings it back.
    await off.set_position_ned(PositionNedYaw(p0.north_m, p0.east_m, -3.0, 90.0))

    async def back():
        p = (await tel.position_velocity_ned()).position
        return math.dist((p.north_m, p.east_m, p.down_m), (p0.north_m, p0.east_m, -3.0)) < 0.2
    await wait_until(back, 8.0, what="back at the position setpoint")
    assert (await tel.attitude_euler()).yaw_deg == pytest.approx(90.0, abs=3.0)
    await off.stop()
    await mode_is(link, FlightMode.HOLD)
    await act.land()

    async def landed():
        return await tel.landed_state() == LandedState.ON_GROUND
    await wait_until(landed, 8.0, what="landed")
    await act.disarm()
    await wait_until(lambda: _not(tel.armed), 3.0, what="disarmed")


async def _not(coro_fn):
    return not await coro_fn()


def test_five_vehicles_fly_offboard():
    """Discover 5 vehicles (two share a port, as PX4 instances >= 10 do), check health and
    position, arm, take off, fly a velocity setpoint in offboard, land and disarm."""
    ports = free_udp_ports(4)
    params = {**FAST, "COM_DISARM_LAND": 10.0}  # leave the disarm to the test
    layout = [(0, ports[0]), (1, ports[1]), (2, ports[2]), (10, ports[3]), (11, ports[3])]
    specs = [spec(i, p, spawn=(2.0 * k, 0.0, 0.0), params=params)
             for k, (i, p) in enumerate(layout)]
    ids = [s.sysid for s in specs]
    assert ids == [1, 2, 3, 11, 12]
    georef = GeoRef()

    async def main():
        async with ground_station(ports, ids) as links:
            assert sorted(links) == ids
            await asyncio.gather(*(fly_one(links[s.sysid], s.spawn[0], georef)
                                   for s in specs))

    with SimSwarm(specs, georef):
        asyncio.run(main())


def test_local_origin_params_mission_and_not_ready():
    """Two vehicles spawned 2 m apart both report local (0, 0, 0), with home and global
    positions 2 m apart; parameters list and the (empty) mission download work; a
    vehicle still booting is not armable and refuses to arm."""
    port = free_udp_ports(1)[0]
    specs = [spec(0, port, spawn=(0.0, 0.0, 0.0)), spec(1, port, spawn=(2.0, 0.0, 0.0)),
             spec(2, port, spawn=(4.0, 0.0, 0.0), boot_time=60.0)]
    georef = GeoRef()

    async def main():
        async with ground_station([port], [1, 2, 3]) as links:
            where = {}
            for sid in (1, 2):
                link = links[sid]
                await wait_until(link.telemetry.health_all_ok, 5.0, what="health")
                pv = await link.telemetry.position_velocity_ned()
                assert (pv.position.north_m, pv.position.east_m, pv.position.down_m) == \
                    pytest.approx((0.0, 0.0, 0.0), abs=1e-3)
                home = await link.telemetry.home()
                where[sid] = georef.to_enu(home.latitude_deg, home.longitude_deg,
                                           home.absolute_altitude_m)
            assert where[2] - where[1] == pytest.approx([2.0, 0.0, 0.0], abs=0.02)

            link = links[1]
            every = await link.param.get_all_params()
            ints = {p.name: p.value for p in every.int_params}
            floats = {p.name: p.value for p in every.float_params}
            assert ints["COM_OBL_RC_ACT"] == 0 and ints["MAV_SYS_ID"] == 1
            assert floats["COM_OF_LOSS_T"] == 1.0 and len(ints) + len(floats) == len(PARAMS)
            assert await MissionRawAsync(link.system).download_mission() == []

            booting = links[3]
            await asyncio.sleep(0.5)
            assert not (await booting.telemetry.health()).is_armable
            with pytest.raises(ActionError) as denied:
                await booting.action.arm()
            assert denied.value.result == ActionResult.COMMAND_DENIED

    with SimSwarm(specs, georef):
        asyncio.run(main())


def _set_mode_command(sysid: int, mode: Mode) -> MavlinkMessage:
    fields = {"target_system": sysid, "target_component": 1, "command": 176,
              "confirmation": 0, "param1": 1.0, "param2": float(int(mode) >> 16 & 0xFF),
              "param3": float(int(mode) >> 24 & 0xFF), "param4": 0.0, "param5": 0.0,
              "param6": 0.0, "param7": 0.0}
    return MavlinkMessage("COMMAND_LONG", 0, 0, sysid, 1, json.dumps(fields))


def test_offboard_refused_without_setpoints():
    """DO_SET_MODE Offboard with no setpoint: PX4 acks ACCEPTED at once, then commander
    answers TEMPORARILY_REJECTED, says why, and the heartbeat stays in Hold. With the
    immediate ack set to IN_PROGRESS, MAVSDK waits for the real answer."""
    port = free_udp_ports(1)[0]
    in_progress = 5  # MAV_RESULT_IN_PROGRESS
    specs = [spec(0, port), spec(1, port, first_mode_ack=in_progress)]

    async def main():
        async with ground_station([port], [1, 2]) as links:
            link = links[1]
            await wait_until(link.telemetry.health_all_ok, 5.0, what="health")
            acks, texts = [], []

            async def collect(name, out):
                async for m in link.direct.subscribe_message(name):
                    out.append(json.loads(m.fields_json))

            tasks = [asyncio.create_task(collect("COMMAND_ACK", acks)),
                     asyncio.create_task(collect("STATUSTEXT", texts))]
            await asyncio.sleep(0.2)
            ack = await link.direct.send_command(_set_mode_command(1, Mode.OFFBOARD))
            assert json.loads(ack.fields_json)["result"] == 0  # the immediate ACCEPTED
            await asyncio.sleep(1.5)  # at least one heartbeat later
            assert await link.telemetry.flight_mode() == FlightMode.HOLD
            results = [a["result"] for a in acks if a["command"] == 176]
            assert results == [0, 1]  # ACCEPTED, then TEMPORARILY_REJECTED
            assert any("Switching to Offboard is currently not available" in t["text"]
                       for t in texts)
            for t in tasks:
                t.cancel()

            # IN_PROGRESS first: the final answer is the refusal.
            ack = await links[2].direct.send_command(_set_mode_command(2, Mode.OFFBOARD))
            assert json.loads(ack.fields_json)["result"] == 1

            # With setpoints flowing, the same switch works.
            await link.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await link.offboard.start()
            await mode_is(link, FlightMode.OFFBOARD)

    with SimSwarm(specs):
        asyncio.run(main())


def test_setpoint_loss_failsafe_and_arming_denied():
    """The ground station dies mid-flight in offboard: about COM_OF_LOSS_T later the
    vehicle fails safe to Return, climbs, flies home, lands and disarms; after that it
    reports Offboard again and refuses to arm until Hold is selected."""
    port = free_udp_ports(1)[0]
    params = {**FAST, "RTL_RETURN_ALT": 3.0, "COM_DISARM_LAND": 1.0}
    swarm = SimSwarm([spec(0, port, params=params)])
    ap = swarm.vehicle(1).autopilot

    async def fly_away():
        async with ground_station([port], [1]) as links:
            link = links[1]
            await wait_until(link.telemetry.health_all_ok, 5.0, what="health")
            await link.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -1.0, 0.0))
            await link.action.arm()
            await link.offboard.start()
            await asyncio.sleep(2.0)
            await link.offboard.set_velocity_ned(VelocityNedYaw(0.0, 1.5, -0.2, 0.0))
            await asyncio.sleep(2.0)
            assert ap.nav_mode is Mode.OFFBOARD and ap.position[0] > 1.0
        return time.monotonic()  # MAVSDK destroyed: no more setpoints

    async def watch_failsafe(t_lost):
        while ap.nav_mode is not Mode.RTL:
            assert time.monotonic() - t_lost < 3.0, "no failsafe"
            await asyncio.sleep(0.01)
        return time.monotonic() - t_lost

    async def come_back():
        async with ground_station([port], [1]) as links:
            link = links[1]
            tel = link.telemetry
            await mode_is(link, FlightMode.RETURN_TO_LAUNCH)
            await wait_until(lambda: _not(tel.armed), 15.0, 0.1, "landed and disarmed")
            assert math.hypot(*ap.position[:2]) < 0.5  # back home
            await mode_is(link, FlightMode.OFFBOARD)  # the intended mode is back
            with pytest.raises(ActionError) as denied:
                await link.action.arm()
            assert denied.value.result == ActionResult.COMMAND_DENIED
            await link.action.hold()
            await mode_is(link, FlightMode.HOLD)
            await link.action.arm()
            await wait_until(tel.armed, 3.0, what="armed in Hold")
            await link.action.disarm()

    async def highest():
        top = 0.0
        while ap.armed:
            top = max(top, ap.position[2])
            await asyncio.sleep(0.02)
        return top

    async def main():
        t_lost = await fly_away()
        delay = await watch_failsafe(t_lost)
        assert 0.85 <= delay <= 1.6  # COM_OF_LOSS_T = 1 s after the last setpoint
        top = asyncio.create_task(highest())
        await come_back()
        assert await top >= 2.9  # climbed to RTL_RETURN_ALT before going home

    with swarm:
        asyncio.run(main())


def test_cut_link_and_silent_vehicle():
    """A link cut at a given time is seen by MAVSDK as disconnected (no heartbeat for
    3 s) and recovered at the scheduled restore; a vehicle that ignores commands stays
    connected but times them out; a muted one disconnects until it speaks again."""
    port = free_udp_ports(1)[0]
    with SimSwarm([spec(0, port)]) as swarm:
        vehicle = swarm.vehicle(1)

        async def main():
            async with ground_station([port], [1]) as links:
                system, action = links[1].system, links[1].action
                await wait_until(system.is_connected, 3.0, what="connected")
                cut = swarm.elapsed() + 0.2
                vehicle.set_faults(cut_at=cut, restore_at=cut + 4.0)
                await wait_until(lambda: _not(system.is_connected), 5.0, what="disconnected")
                assert swarm.elapsed() - cut > 2.5  # MAVSDK's heartbeat timeout is 3 s
                await wait_until(system.is_connected, 3.0, what="reconnected")
                assert swarm.elapsed() > cut + 4.0

                vehicle.set_faults(deaf_commands=True)
                with pytest.raises(ActionError) as no_answer:
                    await action.arm()
                assert no_answer.value.result == ActionResult.TIMEOUT
                assert await system.is_connected() and not vehicle.autopilot.armed

                vehicle.set_faults(deaf_commands=False, mute=True)
                await wait_until(lambda: _not(system.is_connected), 5.0, what="disconnected")
                vehicle.set_faults(mute=False)
                await wait_until(system.is_connected, 3.0, what="reconnected")
                await action.arm()  # it still flies and listens
                await wait_until(links[1].telemetry.armed, 3.0, what="armed")

        asyncio.run(main())


def test_packet_loss_keeps_the_link():
    """20 % loss each way and 50 ms latency: MAVSDK stays connected, telemetry flows,
    parameters and commands get through (with the retries a ground station makes)."""
    port = free_udp_ports(1)[0]
    with SimSwarm([spec(0, port, faults=Faults(loss=0.2, latency=0.05), seed=7)]) as swarm:

        async def main():
            async with ground_station([port], [1], timeout=15.0) as links:
                link = links[1]
                await wait_until(link.telemetry.health_all_ok, 8.0, what="health")
                assert await link.param.get_param_float("COM_OF_LOSS_T") == 1.0
                await retry(link.action.arm)
                await wait_until(link.telemetry.armed, 5.0, what="armed")
                await retry(link.action.disarm)
                await wait_until(lambda: _not(link.telemetry.armed), 5.0, what="disarmed")
                n = 0
                t0 = time.monotonic()
                async for _ in link.telemetry.subscribe_position_velocity_ned():
                    n += 1
                    if time.monotonic() - t0 > 2.0:
                        break
                assert 50 < n < 100  # 50 Hz less 20 %
                await wait_until(link.system.is_connected, 3.0, what="connected")

        asyncio.run(main())
        assert swarm.vehicle(1).faults.loss == 0.2

