"""The simulated PX4's logic, stepped directly (no network): modes, arming, failsafes,
navigation, the calibrated response and the battery."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from mission.vehicle import VehicleModel
from sitl.autopilot import Autopilot, Setpoint
from sitl.modes import Mode
from sitl.params import ParamStore

ACCEPTED, REJECTED = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_TEMPORARILY_REJECTED
DT = 0.01


def make(spawn=(0.0, 0.0, 0.0), **params) -> Autopilot:
    ap = Autopilot(spawn, ParamStore(params), boot_time=0.1)
    run(ap, 0.2)
    return ap


def run(ap: Autopilot, seconds: float, setpoint: Setpoint | None = None, until=None) -> float:
    """Step for `seconds` (sending `setpoint` every 50 ms if given); stop early when
    until(ap) holds. Returns the time stepped."""
    t = 0.0
    for k in range(int(round(seconds / DT))):
        if setpoint is not None and k % 5 == 0:
            ap.offboard_setpoint(setpoint)
        ap.step(DT)
        t += DT
        if until is not None and until(ap):
            break
    return t


def texts(ap: Autopilot) -> list[str]:
    out = [t for _, t in ap.notices]
    ap.notices.clear()
    return out


def test_not_ready_refuses_arming_then_arms():
    ap = Autopilot((0, 0, 0), boot_time=1.0)
    run(ap, 0.5)
    assert not ap.ready
    assert ap.arm() == REJECTED
    assert any("Arming denied" in t for t in texts(ap))
    run(ap, 0.6)
    assert ap.arm() == ACCEPTED and ap.armed


def test_offboard_needs_a_fresh_setpoint():
    ap = make()
    assert ap.set_mode(Mode.OFFBOARD) == REJECTED
    assert "Switching to Offboard is currently not available" in texts(ap)
    ap.offboard_setpoint(Setpoint(velocity=(0.0, 0.0, 0.0)))
    run(ap, 1.05)  # older than COM_OF_LOSS_T = 1 s
    assert ap.set_mode(Mode.OFFBOARD) == REJECTED
    ap.offboard_setpoint(Setpoint(velocity=(0.0, 0.0, 0.0)))
    assert ap.set_mode(Mode.OFFBOARD) == ACCEPTED
    assert ap.nav_mode is Mode.OFFBOARD


def test_manual_modes_and_mission_are_refused():
    ap = make()
    for mode in (Mode.POSCTL, Mode.ALTCTL, Mode.MANUAL, Mode.MISSION):
        assert ap.set_mode(mode) == REJECTED
    assert ap.nav_mode is Mode.HOLD


def takeoff_offboard(ap: Autopilot, up: float = 2.0) -> None:
    climb = Setpoint(velocity=(0.0, 0.0, -1.0))
    ap.offboard_setpoint(climb)
    assert ap.arm() == ACCEPTED
    assert ap.set_mode(Mode.OFFBOARD) == ACCEPTED
    run(ap, 10.0, climb, until=lambda a: a.position[2] >= up)
    assert not ap.landed


def test_setpoint_loss_returns_lands_and_denies_arming_until_mode_change():
    ap = make(RTL_RETURN_ALT=4.0)
    takeoff_offboard(ap)
    run(ap, 2.0, Setpoint(velocity=(0.0, 2.0, 0.0)))  # 2 m/s east, away from home
    assert ap.position[0] > 2.0
    waited = run(ap, 3.0, until=lambda a: a.nav_mode is Mode.RTL)
    assert 0.95 <= waited <= 1.1  # COM_OF_LOSS_T after the last setpoint
    assert any("no offboard signal" in t and "Return" in t for t in texts(ap))
    top = 0.0

    def watch(a):
        nonlocal top
        top = max(top, a.position[2])
        return not a.armed

    run(ap, 30.0, until=watch)  # climb, fly home, land, disarm
    assert not ap.armed and ap.landed
    assert top == pytest.approx(4.0, abs=0.3)
    assert math.hypot(*ap.position[:2]) < 0.4
    assert ap.nav_mode is Mode.OFFBOARD  # the intended mode, reported again
    assert ap.arm() == REJECTED
    assert "Arming denied: Offboard mode not available" in texts(ap)
    assert ap.set_mode(Mode.HOLD) == ACCEPTED
    assert ap.arm() == ACCEPTED


@pytest.mark.parametrize("params, action", [
    ({"COM_OBL_RC_ACT": 4}, Mode.LAND),
    ({"COM_OBL_RC_ACT": 5}, Mode.HOLD),
    ({"COM_OBL_RC_ACT": 3}, Mode.RTL),
    ({"NAV_RCL_ACT": 3}, Mode.LAND),  # position fallback without RC: the RC loss action
])
def test_offboard_loss_action(params, action):
    ap = make(**params)
    takeoff_offboard(ap)
    run(ap, 2.0, until=lambda a: a.failsafe is not None)
    assert ap.nav_mode is action


def test_failsafe_ends_with_a_mode_change():
    ap = make()
    takeoff_offboard(ap)
    run(ap, 2.0, until=lambda a: a.failsafe is not None)
    assert ap.set_mode(Mode.HOLD) == ACCEPTED
    assert ap.failsafe is None and ap.nav_mode is Mode.HOLD
    here = ap.position.copy()
    run(ap, 3.0)
    assert np.linalg.norm(ap.position - here) < 0.5


def test_offboard_velocity_is_the_calibrated_response():
    """In offboard velocity mode the vehicle is mission.vehicle's model, exactly."""
    ap = make()
    takeoff_offboard(ap, up=3.0)
    run(ap, 3.0, Setpoint(velocity=(0.0, 0.0, 0.0)))
    ref = VehicleModel()
    ref.pos[:], ref.vel[:], ref.state[:] = ap.model.pos, ap.model.vel, ap.model.state
    east = Setpoint(velocity=(0.0, 1.5, 0.0))  # NED: 1.5 m/s east
    for _ in range(200):
        ap.offboard_setpoint(east)
        ap.step(DT)
        ref.step([1.5, 0.0, 0.0], DT)
    assert np.allclose(ap.position, ref.pos[0], atol=1e-9)
    assert ap.velocity[0] < 1.5 * 0.9  # lag and deficit after 2 s


def test_ekf_wander_is_flown_and_reported_as_px4_sihs_estimator():
    """ekf_wander (GPS): the velocity estimate is off the truth by an error of PX4 SIH's
    size (std per axis within 40 % over 200 s) and correlation (a few s, not white);
    PX4 regulates the estimate, so the estimate stays nearer the command than the truth
    does, and the vehicle's true velocity follows minus the error. Without it the estimate
    is the truth."""
    from mission.vehicle import EKF_WANDER_STD

    ap = Autopilot((0.0, 0.0, 0.0), ParamStore(), boot_time=0.1, ekf_wander=True, seed=4)
    run(ap, 0.2)
    takeoff_offboard(ap, up=3.0)
    hover = Setpoint(velocity=(0.0, 0.0, 0.0))
    run(ap, 10.0, hover)
    err, est, true = [], [], []
    for k in range(20000):
        if k % 5 == 0:
            ap.offboard_setpoint(hover)
        ap.step(DT)
        err.append(ap.nav_velocity - ap.velocity)
        est.append(ap.nav_velocity.copy())
        true.append(ap.velocity.copy())
    err, est, true = np.array(err), np.array(est), np.array(true)
    assert np.allclose(err.std(axis=0), EKF_WANDER_STD, rtol=0.4), err.std(axis=0)
    rms = lambda x: np.sqrt((x * x).mean(axis=0))  # noqa: E731
    assert (rms(est) < 0.7 * rms(true)).all(), (rms(est), rms(true))  # it flies its estimate
    assert min(np.corrcoef(true[:, a], -err[:, a])[0, 1] for a in range(3)) > 0.7
    # it lands as PX4 does (the land detector reads the estimate) and, landed, reports rest
    assert ap.set_mode(Mode.LAND) == ACCEPTED
    run(ap, 20.0, until=lambda a: a.landed)
    assert ap.landed and not np.any(ap.nav_velocity)
    lag = int(1.0 / DT)  # correlated over a second, as the sysid flight's error
    r = [np.corrcoef(err[:-lag, a], err[lag:, a])[0, 1] for a in range(3)]
    assert min(r) > 0.6, r
    exact = make()
    takeoff_offboard(exact)
    run(exact, 2.0, hover)
    assert np.array_equal(exact.nav_velocity, exact.velocity)


def test_position_setpoint_in_local_ned_of_an_offset_vehicle():
    spawn = np.array([5.0, -3.0, 0.0])
    ap = make(spawn=spawn)
    takeoff_offboard(ap)
    assert np.allclose(ap.local_position[:2], 0.0, atol=0.05)
    sp = Setpoint(position=(2.0, 1.0, -3.0), yaw=math.pi / 2)  # N, E, D about the spawn
    run(ap, 15.0, sp)
    assert ap.position == pytest.approx(spawn + [1.0, 2.0, 3.0], abs=0.05)
    assert ap.local_position == pytest.approx([2.0, 1.0, -3.0], abs=0.05)
    assert ap.yaw == pytest.approx(math.pi / 2, abs=0.01)


def test_body_velocity_turns_with_heading():
    ap = make()
    takeoff_offboard(ap, up=3.0)
    run(ap, 3.0, Setpoint(velocity=(0.0, 0.0, 0.0), yaw=math.pi / 2))  # face east
    start = ap.position.copy()
    run(ap, 2.0, Setpoint(velocity=(1.0, 0.0, 0.0), body=True))  # forward
    d = ap.position - start
    assert d[0] > 0.5 and abs(d[1]) < 0.05


def test_takeoff_hold_land_and_auto_disarm():
    ap = make(COM_DISARM_LAND=1.0)
    assert ap.arm() == ACCEPTED
    assert ap.takeoff() == ACCEPTED
    run(ap, 10.0, until=lambda a: a.nav_mode is Mode.HOLD)
    assert ap.position[2] == pytest.approx(2.5, abs=0.12)  # MIS_TAKEOFF_ALT
    assert ap.landed_state == mav.MAV_LANDED_STATE_IN_AIR
    assert ap.disarm() == mav.MAV_RESULT_DENIED  # not in the air
    assert ap.set_mode(Mode.LAND) == ACCEPTED
    run(ap, 1.0)
    assert ap.landed_state == mav.MAV_LANDED_STATE_LANDING
    run(ap, 10.0, until=lambda a: a.landed)
    assert ap.armed and ap.position[2] == 0.0
    run(ap, 1.5)
    assert not ap.armed
    assert "Disarmed by landing" in texts(ap)


def test_no_takeoff_after_arming_disarms():
    ap = make(COM_DISARM_PRFLT=2.0)
    ap.arm()
    run(ap, 2.1)
    assert not ap.armed


def test_force_disarm_in_the_air_falls():
    ap = make()
    takeoff_offboard(ap, up=3.0)
    assert ap.disarm(force=True) == ACCEPTED
    run(ap, 2.0)
    assert ap.landed and ap.position[2] == 0.0 and not ap.armed


def test_battery_drain_warns_and_returns_at_critical():
    ap = make(COM_LOW_BAT_ACT=3, RTL_RETURN_ALT=3.0)
    takeoff_offboard(ap)
    ap.battery_drain = 10.0  # %/s
    run(ap, 8.6, Setpoint(velocity=(0.0, 0.0, 0.0)))  # to 14 %: low
    assert "Low battery level" in texts(ap)
    run(ap, 1.0, Setpoint(velocity=(0.0, 0.0, 0.0)))  # to 4 %: critical, emergency
    assert ap.failsafe in (Mode.RTL, Mode.LAND)
    assert any("battery" in t for t in texts(ap))
    run(ap, 20.0, until=lambda a: a.landed)
    ap.battery_drain = 0.0
    run(ap, 3.0)
    assert ap.arm() == REJECTED  # critically low


def test_data_link_loss_action():
    ap = make(NAV_DLL_ACT=2, COM_DL_LOSS_T=5)
    ap.gcs_heartbeat_time = ap.t
    ap.arm()
    ap.takeoff()
    run(ap, 4.0)
    assert ap.failsafe is None
    run(ap, 2.0)
    assert ap.nav_mode is Mode.RTL


def test_bad_input():
    with pytest.raises(ValueError, match="spawn"):
        Autopilot((0.0, 0.0))
    with pytest.raises(ValueError, match="boot_time"):
        Autopilot((0, 0, 0), boot_time=-1)
    with pytest.raises(ValueError, match="dt"):
        make().step(0.0)
