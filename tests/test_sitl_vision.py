"""Simulated PX4 vehicles flying on external vision (EKF2_GPS_CTRL 0, EKF2_EV_CTRL),
driven by real MAVSDK 4 (mavsdk.asyncio) over loopback: parameters, health, the poses
MAVSDK's mocap plugin sends, a biased pose, a wrong heading and vision loss."""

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
from mavsdk.asyncio.plugins.mocap import (
    AngleBody,
    Covariance,
    MocapAsync,
    MocapError,
    Odometry,
    PositionBody,
    Quaternion,
    SpeedBody,
    VisionPositionEstimate,
)
from mavsdk.asyncio.plugins.mocap import AngularVelocityBody as AngularVelocity
from mavsdk.asyncio.plugins.offboard import VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState

from mission.frames import enu_to_ned, quat_enu_flu_to_ned_frd, yaw_from_quat_ned
from sitl.modes import Mode
from sitl.spec import VehicleSpec
from sitl.swarm import SimSwarm

VISION = {"EKF2_GPS_CTRL": 0, "EKF2_EV_CTRL": 15, "EKF2_HGT_REF": 3}
FAST = {"MPC_LAND_SPEED": 1.5, "COM_DISARM_LAND": 0.5}
NAN_COV = Covariance([math.nan])


def spec(port: int, **kw) -> VehicleSpec:
    kw.setdefault("boot_time", 0.3)
    return VehicleSpec(instance=0, remote_port=port, local_port=0, **kw)


async def connected(link) -> None:
    """MAVSDK discovers a system on any message but sends (mocap: NO_SYSTEM) only once a
    HEARTBEAT (1 Hz) has arrived."""
    await wait_until(link.system.is_connected, 3.0, what="connected")


def vpe(ned, yaw: float = 0.0) -> VisionPositionEstimate:
    """A VISION_POSITION_ESTIMATE through MAVSDK (time 0: MAVSDK stamps it)."""
    return VisionPositionEstimate(0, PositionBody(*map(float, ned)), AngleBody(0.0, 0.0, yaw),
                                  NAN_COV, 0)


def odometry(ned, q_ned, estimator=Odometry.MavEstimatorType.VISION) -> Odometry:
    """An ODOMETRY in MAVSDK's LOCAL_FRD frame (pose in the local frame, no velocity)."""
    nan3 = (math.nan,) * 3
    return Odometry(0, Odometry.MavFrame.LOCAL_FRD, PositionBody(*map(float, ned)),
                    Quaternion(*map(float, q_ned)), SpeedBody(*nan3), AngularVelocity(*nan3),
                    NAN_COV, NAN_COV, 0, estimator, 100)


class Feeder:
    """Sends the vehicle's own truth back as its vision pose at `rate` Hz (a perfect
    mocap, the vision frame being the local NED frame), plus `bias` (NED, m) and
    `yaw_offset` (rad); `running` False pauses it."""

    def __init__(self, swarm, sysid: int, mocap: MocapAsync, rate: float = 30.0) -> None:
        self.vehicle = swarm.vehicle(sysid)
        self.spawn = np.asarray(self.vehicle.spec.spawn, float)
        self.mocap = mocap
        self.period = 1.0 / rate
        self.bias = np.zeros(3)
        self.yaw_offset = 0.0
        self.naive_quaternion = False
        self.odometry = False
        self.running = True

    def pose(self):
        tr = self.vehicle.truth()
        ned = enu_to_ned(tr.position - self.spawn) + self.bias
        q = quat_enu_flu_to_ned_frd(tr.quaternion)
        if self.naive_quaternion:  # the classic slip: swap the world axes only
            w, x, y, z = tr.quaternion
            q = np.array([w, y, x, -z])
        return ned, q

    async def run(self) -> None:
        while True:
            if self.running:
                ned, q = self.pose()
                try:
                    if self.odometry:
                        await self.mocap.set_odometry(odometry(ned, q))
                    else:
                        yaw = yaw_from_quat_ned(q) + self.yaw_offset
                        await self.mocap.set_vision_position_estimate(vpe(ned, yaw))
                except MocapError:  # NO_SYSTEM until the first heartbeat
                    pass
            await asyncio.sleep(self.period)


def test_ekf2_params_through_mavsdk():
    """The EKF2 aiding parameters have PX4's defaults and types and are set by MAVSDK."""
    port = free_udp_ports(1)[0]
    swarm = SimSwarm([spec(port)])
    ap = swarm.vehicle(1).autopilot

    async def main():
        async with ground_station([port], [1]) as links:
            param = links[1].param
            assert await param.get_param_int("EKF2_GPS_CTRL") == 7
            assert await param.get_param_int("EKF2_EV_CTRL") == 0
            assert await param.get_param_int("EKF2_HGT_REF") == 1
            assert await param.get_param_int("EKF2_MAG_TYPE") == 0
            assert await param.get_param_float("EKF2_EV_DELAY") == 0.0
            assert not ap.vision_mode
            await param.set_param_int("EKF2_GPS_CTRL", 0)
            await param.set_param_int("EKF2_EV_CTRL", 15)
            await param.set_param_int("EKF2_HGT_REF", 3)
            await param.set_param_float("EKF2_EV_DELAY", 20.0)
            assert await param.get_param_int("EKF2_EV_CTRL") == 15
            assert ap.params["EKF2_EV_CTRL"] == 15 and ap.params["EKF2_EV_DELAY"] == 20.0
            assert ap.vision_mode

    with swarm:
        asyncio.run(main())


def test_vision_gives_local_position_and_reports_what_was_sent():
    """GPS off, no vision: no local position, arming denied. Vision poses through MAVSDK's
    mocap plugin make it ok and the reported position is the one sent; ODOMETRY in
    LOCAL_FRD with estimator type VISION works, MAVSDK's default type (MOCAP) is not
    fused (as PX4's EKF2 ignores vehicle_mocap_odometry); without poses it times out."""
    port = free_udp_ports(1)[0]
    swarm = SimSwarm([spec(port, spawn=(4.0, 0.0, 0.0), params=VISION)])
    v = swarm.vehicle(1)

    async def main():
        async with ground_station([port], [1]) as links:
            link = links[1]
            tel, mocap = link.telemetry, MocapAsync(link.system)
            await connected(link)
            await asyncio.sleep(0.5)  # booted, nothing sent
            health = await tel.health()
            assert not health.is_local_position_ok and not health.is_armable
            with pytest.raises(ActionError) as denied:
                await link.action.arm()
            assert denied.value.result == ActionResult.COMMAND_DENIED

            sent = (1.5, -2.0, -0.25)  # anywhere: the vision frame is the local frame

            async def send(msg_fn, seconds):
                t_end = time.monotonic() + seconds
                while time.monotonic() < t_end:
                    await msg_fn()
                    await asyncio.sleep(1 / 30)

            await send(lambda: mocap.set_vision_position_estimate(vpe(sent, 0.3)), 1.0)
            health = await tel.health()
            # as PX4: a local position, but Hold (the mode it arms in) needs a global one
            assert health.is_local_position_ok and not health.is_armable
            assert not health.is_global_position_ok  # no GPS fused
            await set_origin(link)
            await send(lambda: mocap.set_vision_position_estimate(vpe(sent, 0.3)), 0.5)
            health = await tel.health()
            assert health.is_local_position_ok and health.is_armable
            pv = await tel.position_velocity_ned()
            got = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
            assert got == pytest.approx(sent, abs=0.02)
            assert math.radians((await tel.attitude_euler()).yaw_deg) == \
                pytest.approx(0.3, abs=0.02)  # EV yaw (bit 8): the heading is the pose's
            assert v.vision_samples >= 20 and v.vision_age() < 0.2

            await asyncio.sleep(1.0)  # vision stops: invalid after 0.4 s
            assert v.vision_age() > 0.9
            health = await tel.health()
            assert not health.is_local_position_ok and not health.is_armable

            n, ignored = v.vision_samples, v.vision_ignored
            q = quat_enu_flu_to_ned_frd([1.0, 0.0, 0.0, 0.0])  # facing east
            await send(lambda: mocap.set_odometry(
                odometry((0.5, 0.5, 0.0), q, Odometry.MavEstimatorType.UNKNOWN)), 0.5)
            assert v.vision_samples == n and v.vision_ignored > ignored  # sent as MOCAP
            assert not (await tel.health()).is_local_position_ok
            await send(lambda: mocap.set_odometry(odometry((0.5, 0.5, 0.0), q)), 1.0)
            assert v.vision_samples > n + 10
            assert (await tel.health()).is_local_position_ok
            pv = await tel.position_velocity_ned()
            assert (pv.position.north_m, pv.position.east_m) == pytest.approx((0.5, 0.5),
                                                                              abs=0.02)
            assert (await tel.attitude_euler()).yaw_deg == pytest.approx(90.0, abs=1.0)

    with swarm:
        asyncio.run(main())


async def set_origin(link, sysid: int = 1) -> None:
    """SET_GPS_GLOBAL_ORIGIN, as the ground station sends it indoors (PX4 refuses Hold,
    so arming, without a global position)."""
    await link.direct.send_message(MavlinkMessage("SET_GPS_GLOBAL_ORIGIN", 0, 0, sysid, 1,
                                                  json.dumps({"target_system": sysid,
                                                              "latitude": 473977420,
                                                              "longitude": 85455940,
                                                              "altitude": 0,
                                                              "time_usec": 0})))


async def _take_off(link, swarm) -> None:
    tel = link.telemetry
    await connected(link)
    await set_origin(link)
    await wait_until(lambda: _health(tel, "is_armable"), 5.0, what="armable")
    await link.action.arm()
    await link.action.takeoff()

    async def up():
        return (swarm.vehicle(1).truth().position[2] > 2.3
                and await tel.flight_mode() == FlightMode.HOLD)
    await wait_until(up, 8.0, what="takeoff, then Hold")


async def _health(tel, name: str) -> bool:
    return getattr(await tel.health(), name)


def test_biased_vision_moves_the_vehicle_and_loss_descends():
    """In Hold, a 1 m north bias in the pose moves the real vehicle 1 m south (it flies
    on the estimate); the poses stopping triggers the position-loss failsafe: it
    descends (reported as Land) to the floor and, as PX4, stays armed there until the
    poses are back: then it detects its landing and disarms."""
    port = free_udp_ports(1)[0]
    swarm = SimSwarm([spec(port, params={**VISION, **FAST})])
    v = swarm.vehicle(1)

    async def main():
        async with ground_station([port], [1]) as links:
            link = links[1]
            feeder = Feeder(swarm, 1, MocapAsync(link.system))
            task = asyncio.create_task(feeder.run())
            texts: list[str] = []

            async def collect():
                async for st in link.telemetry.subscribe_status_text():
                    texts.append(st.text)
            listener = asyncio.create_task(collect())
            await _take_off(link, swarm)
            start = v.truth().position
            feeder.bias = np.array([1.0, 0.0, 0.0])  # the pose says 1 m further north

            async def shifted():
                return v.truth().position[1] < start[1] - 0.9
            await wait_until(shifted, 6.0, what="moved 1 m south")
            await asyncio.sleep(1.0)
            now = v.truth().position
            assert now[1] == pytest.approx(start[1] - 1.0, abs=0.15)
            assert now[0] == pytest.approx(start[0], abs=0.15)
            pv = await link.telemetry.position_velocity_ned()  # it believes it is still there
            assert pv.position.north_m == pytest.approx(start[1], abs=0.15)

            feeder.running = False
            t_lost = time.monotonic()
            await wait_until(lambda: _mode(link, FlightMode.LAND), 3.0, what="Land")
            assert time.monotonic() - t_lost < 1.5
            assert swarm.call(lambda: v.autopilot.nav_mode) is Mode.LAND
            async def floor():
                return v.truth().position[2] < 0.05
            await wait_until(floor, 8.0, what="on the floor")
            assert abs(v.truth().position[1] - now[1]) < 0.3  # straight down
            assert any("no local position" in t for t in texts), texts
            # as PX4: no landing detected without a position, armed on the floor ...
            await asyncio.sleep(2.0)
            assert await link.telemetry.armed() and not await _landed(link)
            # ... until the poses are back
            task.cancel()
            feeder.running, feeder.bias = True, np.zeros(3)
            task = asyncio.create_task(feeder.run())
            await wait_until(lambda: _landed(link), 5.0, what="landing detected")
            await wait_until(lambda: _not(link.telemetry.armed), 5.0, what="disarmed")
            task.cancel()
            listener.cancel()

    with swarm:
        asyncio.run(main())


async def _mode(link, mode) -> bool:
    return await link.telemetry.flight_mode() == mode


async def _landed(link) -> bool:
    return await link.telemetry.landed_state() == LandedState.ON_GROUND


async def _not(fn) -> bool:
    return not await fn()


def test_wrong_vision_heading_flies_sideways():
    """With EV yaw the heading is the pose's: a correct ODOMETRY quaternion (body FRD in
    NED) flies a north command north; the naive axis swap of the ENU quaternion is off by
    90 deg and the same command flies east (sideways), while the vehicle believes it
    goes north."""
    port = free_udp_ports(1)[0]
    swarm = SimSwarm([spec(port, params={**VISION, **FAST})])
    v = swarm.vehicle(1)

    async def leg(link, seconds: float) -> np.ndarray:
        p0 = v.truth().position
        await link.offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(seconds)
        await link.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(1.0)
        return v.truth().position - p0

    async def main():
        async with ground_station([port], [1]) as links:
            link = links[1]
            feeder = Feeder(swarm, 1, MocapAsync(link.system))
            feeder.odometry = True
            task = asyncio.create_task(feeder.run())
            await _take_off(link, swarm)
            await link.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await link.offboard.start()
            await wait_until(lambda: _mode(link, FlightMode.OFFBOARD), 3.0, what="Offboard")
            d = await leg(link, 2.0)
            assert d[1] > 1.2 and abs(d[0]) < 0.2  # north, as commanded

            feeder.naive_quaternion = True
            await asyncio.sleep(0.3)
            heading_error = swarm.call(lambda: v.autopilot.heading_error)
            assert math.degrees(heading_error) == pytest.approx(-90.0, abs=2.0)
            d = await leg(link, 2.0)
            assert d[0] > 1.2 and abs(d[1]) < 0.3  # east: 90 deg off
            pv = await link.telemetry.position_velocity_ned()
            assert abs(pv.velocity.east_m_s) < 0.2  # as it believes it is not moving east
            await link.action.land()  # on its poses (without them it lands undetected)
            await wait_until(lambda: _landed(link), 8.0, what="landed")
            task.cancel()

    with swarm:
        asyncio.run(main())


def _fly_with_lagging_vision(ev_delay_ms: float, lag: float) -> tuple[float, float]:
    """An Autopilot (no link) flying 2 m/s east (climbing) in offboard on vision poses that show the
    truth `lag` s late; returns the estimate's east error (m) and the speed at the end."""
    from collections import deque

    from sitl.autopilot import Autopilot, Setpoint
    from sitl.params import ParamStore

    params = ParamStore({**VISION, "EKF2_EV_DELAY": ev_delay_ms})
    ap = Autopilot((0.0, 0.0, 0.0), params, boot_time=0.0)
    dt, past = 0.01, deque()
    sp = Setpoint(velocity=(0.0, 2.0, -1.0))  # east and up
    for i in range(300):
        past.append((ap.t, enu_to_ned(ap.position - ap.spawn)))
        while past[0][0] < ap.t - lag - 1e-9:
            past.popleft()
        if i % 2 == 0:
            ap.vision_sample(None, past[0][1], 0.0)
        ap.offboard_setpoint(sp)
        if i == 10:
            assert ap.set_mode(Mode.OFFBOARD) == 0 and ap.arm() == 0
        ap.step(dt)
    assert ap.velocity[0] > 1.5
    return float(ap.nav_position[0] - ap.position[0]), float(ap.velocity[0])


def test_ev_delay_compensates_the_vision_latency():
    """Poses 100 ms late: with EKF2_EV_DELAY 0 the estimate lags by speed x latency; with
    EKF2_EV_DELAY = 100 ms it is right (the sample is placed at arrival - delay)."""
    error, speed = _fly_with_lagging_vision(0.0, 0.1)
    assert error == pytest.approx(-speed * 0.1, rel=0.05)  # 0.1 s behind
    assert abs(_fly_with_lagging_vision(100.0, 0.1)[0]) < 0.005
