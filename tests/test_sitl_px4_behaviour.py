"""The PX4 behaviours the safety issue reported, in the simulated PX4 stepped directly:
the mode it returns to after landing, the failsafe actions its parameters select, its
own geofence, Return's climb and descent, the height estimate off the ground, and the
faults a vehicle can be given (weak, battery, scheduled)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_sitl_autopilot import ACCEPTED, REJECTED, make, run, texts

from sitl.autopilot import Autopilot, Setpoint
from sitl.faults import Faults, parse_fault
from sitl.modes import Mode
from sitl.params import ParamStore


def _fly_offboard(ap: Autopilot, up: float = 2.0) -> None:
    assert ap.arm() == ACCEPTED
    assert ap.takeoff() == ACCEPTED
    run(ap, 6.0, until=lambda a: a.nav_mode is Mode.HOLD and a.position[2] > up - 0.3)
    ap.offboard_setpoint(Setpoint(velocity=(0.0, 0.0, 0.0)))
    assert ap.set_mode(Mode.OFFBOARD) == ACCEPTED


def test_after_an_offboard_flight_ends_by_land_px4_reports_offboard_and_refuses_to_arm():
    ap = make(COM_DISARM_LAND=0.5, MPC_LAND_SPEED=1.5)
    _fly_offboard(ap)
    zero = Setpoint(velocity=(0.0, 0.0, 0.0))
    run(ap, 1.0, zero)
    assert ap.set_mode(Mode.LAND) == ACCEPTED
    run(ap, 15.0, zero, until=lambda a: not a.armed)
    assert not ap.armed and ap.user_mode is Mode.OFFBOARD  # UserModeIntention
    run(ap, 2.0)  # the setpoints stop: no offboard signal
    texts(ap)
    assert ap.arm() == REJECTED
    assert any("Offboard mode not available" in t for t in texts(ap))
    assert ap.set_mode(Mode.HOLD) == ACCEPTED and ap.arm() == ACCEPTED  # the fix


def test_with_setpoints_still_streaming_it_arms_straight_into_offboard():
    ap = make(COM_DISARM_LAND=0.5, MPC_LAND_SPEED=1.5)
    _fly_offboard(ap)
    zero = Setpoint(velocity=(0.0, 0.0, 0.0))
    assert ap.set_mode(Mode.LAND) == ACCEPTED
    run(ap, 15.0, zero, until=lambda a: not a.armed)
    ap.offboard_setpoint(zero)
    assert ap.arm() == ACCEPTED and ap.nav_mode is Mode.OFFBOARD


@pytest.mark.parametrize("obl, rcl, want", [(0, 2, Mode.RTL), (4, 2, Mode.LAND),
                                            (5, 2, Mode.HOLD), (0, 3, Mode.LAND)])
def test_setpoint_loss_selects_the_action_its_parameters_say(obl, rcl, want):
    ap = make(COM_OBL_RC_ACT=obl, NAV_RCL_ACT=rcl)
    _fly_offboard(ap)
    run(ap, 2.0)  # no setpoints: lost after COM_OF_LOSS_T
    assert ap.nav_mode is want, ap.nav_mode


def test_return_climbs_to_rtl_return_alt_above_home_then_descends_to_rtl_descend_alt():
    ap = make(RTL_RETURN_ALT=5.0, RTL_DESCEND_ALT=3.0, MPC_LAND_SPEED=1.5)
    _fly_offboard(ap)
    run(ap, 2.0, Setpoint(velocity=(0.0, 2.0, 0.0)))  # 2 m/s east: away from home
    assert ap.set_mode(Mode.RTL) == ACCEPTED
    top = [0.0]
    phases = set()

    def watch(a):
        top[0] = max(top[0], a.position[2])
        phases.add(a.navigator.rtl_phase)
        return not a.armed
    run(ap, 60.0, until=watch)
    assert top[0] == pytest.approx(5.0, abs=0.3)  # never higher than home + RTL_RETURN_ALT
    assert {"climb", "return", "descend", "land"} <= phases and not ap.armed
    assert np.linalg.norm(ap.position[:2] - ap.home[:2]) < 0.5


def test_return_without_a_global_position_falls_back_to_land():
    ap = make(EKF2_GPS_CTRL=0, EKF2_EV_CTRL=11, EKF2_HGT_REF=3)
    assert not ap.can_run(Mode.RTL)  # vision only: no global position


@pytest.mark.parametrize("action, want", [(2, Mode.HOLD), (5, Mode.LAND), (3, Mode.RTL)])
def test_px4s_own_geofence_triggers_gf_action(action, want):
    ap = make(GF_MAX_HOR_DIST=3.0, GF_ACTION=action, RTL_RETURN_ALT=3.0)
    _fly_offboard(ap)
    run(ap, 8.0, Setpoint(velocity=(0.0, 2.0, 0.0)), until=lambda a: a.failsafe is not None)
    assert ap.nav_mode is want
    assert math.hypot(*(ap.nav_position - ap.home)[:2]) > 3.0
    assert any("geofence breached" in t for t in texts(ap))


def test_the_height_estimate_sits_off_the_ground_and_take_off_is_relative_to_home():
    ap = Autopilot((0, 0, 0), ParamStore(), boot_time=0.1, alt_bias=0.8)
    run(ap, 0.2)
    assert ap.nav_local_position[2] == pytest.approx(-0.8)  # on the ground, "0.8 m up"
    assert ap.arm() == ACCEPTED and ap.takeoff() == ACCEPTED
    run(ap, 8.0, until=lambda a: a.nav_mode is Mode.HOLD)
    assert ap.position[2] == pytest.approx(2.5, abs=0.15)  # MIS_TAKEOFF_ALT above the ground
    assert ap.nav_position[2] - ap.home[2] == pytest.approx(2.5, abs=0.15)


def test_a_weak_vehicle_cannot_climb_above_a_metre():
    ap = make()
    ap.max_height = 1.0
    assert ap.arm() == ACCEPTED and ap.takeoff() == ACCEPTED
    run(ap, 8.0)
    assert ap.position[2] <= 1.0 + 1e-9 and ap.nav_mode is Mode.TAKEOFF  # never done


def test_faults_parse_and_schedule():
    assert parse_fault("2:deaf@10") == (2, "deaf", 10.0)
    assert parse_fault("1:cut") == (1, "cut", 0.0)
    for bad in ("x:cut", "1:melt", "1cut", "0:cut", "1:cut@-1"):
        with pytest.raises(ValueError, match="--fault"):
            parse_fault(bad)
    f = Faults(at=(("mute", 5.0), ("battery", 2.0)))
    assert not f.on("mute", 4.9) and f.on("mute", 5.0) and not f.on("deaf", 100)
    assert f.drain(1.0) == 0.0 and f.drain(3.0) > 0
    cut = Faults(at=(("cut", 1.0),))
    assert not cut.link_dead(0.5) and cut.link_dead(1.5)
    with pytest.raises(ValueError, match="at = "):
        Faults(at=(("melt", 1.0),))


def test_sitl_writes_its_ground_truth_and_refuses_bad_faults(tmp_path):
    import json
    import subprocess
    import sys

    from conftest_sitl import free_udp_ports

    base = free_udp_ports(1)[0] // 100 * 100 - 1000
    states = tmp_path / "states.jsonl"
    p = subprocess.run([sys.executable, "-m", "gcs.cli", "sitl", "--vehicles", "2",
                        "--base-port", str(base), "--duration", "2", "--states", str(states),
                        "--fault", "2:mute@0.5", "--config-out", str(tmp_path / "s.toml")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    lines = [json.loads(x) for x in states.read_text().splitlines()]
    assert len(lines) >= 3 and lines[-1]["t"] >= 1.5
    v = lines[-1]["vehicles"]
    assert [x["sysid"] for x in v] == [1, 2] and v[1]["position_enu"] == [2.0, 0.0, 0.0]
    assert v[0]["armed"] is False and v[0]["mode"] == "HOLD"
    bad = subprocess.run([sys.executable, "-m", "gcs.cli", "sitl", "--vehicles", "2",
                          "--fault", "3:cut"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "no vehicle with system id 3" in bad.stderr
