"""The ring phases' velocity tracker (mission.tracker), flown on the vehicle model itself."""

from dataclasses import replace

import numpy as np
import pytest

from mission.params import MissionParams
from mission.tracker import track_command, tracker_gains
from mission.vehicle import S_F, S_I, S_R, VehicleModel, VehicleParams

DT = 0.03


def fly_step(k, vehicle, step=1.0, seconds=4.0):
    """A velocity step on the east axis from hover, the command each tick from the
    vehicle's own state (delay-free, as the mission's prediction sees it); (v, c) per
    tick. k None: the command plain, with PX4's drag deficit cancelled (deficit_ff)."""
    m = VehicleModel(vehicle)
    m.reset(np.zeros(3))
    vp = vehicle.packed()
    vs, cs = [], []
    for _ in range(int(seconds / DT)):
        s = m.state[0]
        if k is None:
            c = step + (vehicle.drag_h * step / vehicle.gain - s[S_I]) / vehicle.kp_h
        else:
            c = track_command(np.array(k), vp, step, m.vel[0, 0], s[S_I], s[S_F], s[S_R])
        m.step([c, 0.0, 0.0], DT)
        vs.append(m.vel[0, 0])
        cs.append(c)
    return np.array(vs), np.array(cs)


def rise_time(v, level=0.9):
    assert (v >= level).any(), "never reached"
    return DT * (1 + int(np.argmax(v >= level)))


def test_no_weight_no_tracker():
    assert tracker_gains(VehicleParams(), DT, 0.0) == (0.0, 0.0, 0.0, 0.0)


def test_the_tracker_reaches_a_step_in_half_the_time_with_little_overshoot():
    vehicle = replace(VehicleParams(), delay_h=0.0)
    k = tracker_gains(vehicle, DT, MissionParams().pipeline.track_q)
    v_plain, _ = fly_step(None, vehicle)
    v_track, c_track = fly_step(k, vehicle)
    # 90 % of the step: 0.39 s against 0.87 s on the fitted vehicle
    assert rise_time(v_track) < rise_time(v_plain) / 2, (rise_time(v_track),
                                                          rise_time(v_plain))
    assert v_track.max() < 1.05  # damped by the attitude state: 4 %, no ringing
    assert abs(v_track[-1] - 1.0) < 0.01
    # Meanwhile it sends what PX4's integrator still lacks against the drag, and once
    # that has caught up (PX4's integrator: ~7 s), the wanted velocity.
    assert c_track[-1] > 1.1
    _, c_late = fly_step(k, vehicle, seconds=40.0)
    assert c_late[-1] == pytest.approx(1.0, abs=0.01)


def test_the_gains_follow_the_vehicle_and_a_slower_one_still_settles():
    slow = replace(VehicleParams().variant(lag=1.5), delay_h=0.0)
    k_fit = tracker_gains(VehicleParams(), DT, 300.0)
    k_slow = tracker_gains(slow, DT, 300.0)
    assert k_slow[0] < k_fit[0]  # a slower attitude loop takes a smaller boost
    for k in (k_slow, k_fit):  # its own tracker, and the fitted vehicle's (15 % over)
        v, _ = fly_step(k, slow, seconds=8.0)
        assert v.max() < 1.2 and abs(v[-1] - 1.0) < 0.01 and np.ptp(v[-30:]) < 1e-3


def test_a_vehicle_without_an_integrator_gets_gains_that_cancel_its_constant_offset():
    vehicle = replace(VehicleParams(), delay_h=0.0, ki_h=0.0)
    k = tracker_gains(vehicle, DT, 300.0)
    assert k[1] == pytest.approx(1.0 / vehicle.kp_h)
    v, _ = fly_step(k, vehicle, seconds=8.0)
    assert abs(v[-1] - 1.0) < 0.01


def test_the_kernel_carries_the_gains_of_the_missions_vehicle():
    p = MissionParams()
    kp = p.kernel()
    want = tracker_gains(p.vehicle, p.dt, p.pipeline.track_q)
    assert (kp.track_kv, kp.track_ki, kp.track_kf, kp.track_kr) == pytest.approx(want)
    off = p.replace(pipeline={"track_q": 0.0}).kernel()
    assert (off.track_kv, off.track_ki, off.track_kf, off.track_kr) == (0.0, 0.0, 0.0, 0.0)
