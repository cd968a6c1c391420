"""The vehicle model against PX4 SIH's position-setpoint flight (gcs.analysis.setpoints)."""

import numpy as np
import pytest

from gcs.analysis.setpoints import fit_radius, fly_circle
from mission.vehicle import VehicleModel

# PX4 SIH, px4-sih-possetpoint/README.md, EKF after the first turn: fitted radius (m) and
# mean along-track lag (s) of the R = 1.5 m circles. The model was fitted to the velocity
# setpoint flight only.
# (mode, speed m/s, centre speed m/s) -> (radius, lag).
PX4 = {("pv", 1.5, 0.0): (1.73, 0.73), ("pva", 1.5, 0.0): (1.22, 0.38),
       ("v", 1.5, 0.0): (1.77, 0.66), ("pv", 2.5, 0.0): (1.37, 0.71),
       ("pva", 2.5, 0.0): (1.15, 0.20), ("v", 2.5, 0.0): (1.47, 0.73),
       ("pv", 1.5, 1.0): (1.65, 0.76), ("pva", 1.5, 1.0): (1.23, 0.38)}


@pytest.mark.parametrize(("mode", "speed", "centre"), sorted(PX4))
def test_the_model_flies_px4s_position_setpoint_circles_as_px4_did(mode, speed, centre):
    radius, lag = PX4[mode, speed, centre]
    dur = 25.0 if (speed, centre) == (1.5, 0.0) else 20.0
    r = fly_circle(mode, 1.5, speed, centre, duration=dur)
    assert abs(r.radius - radius) < 0.07
    assert abs(r.lag_s - lag) < 0.06


def test_acceleration_lead_in_a_velocity_setpoint_lags_less_than_px4s_own_feed_forward():
    for speed in (1.5, 2.5):
        lead = fly_circle("v+lead", 1.5, speed, duration=20.0, accel_ff=0.7)
        pva = fly_circle("pva", 1.5, speed, duration=20.0)
        pv = fly_circle("pv", 1.5, speed, duration=20.0)
        assert lead.lag_s < pva.lag_s < pv.lag_s
        # without the lead, a velocity setpoint and PX4's onboard position loop are alike
        assert abs(fly_circle("v", 1.5, speed, duration=20.0).lag_s - pv.lag_s) < 0.05


def test_the_ring_s_velocity_tracker_flies_the_circle_on_its_radius_without_lag():
    # predicted over the delay and sent through mission.tracker (1.49 / 1.54 m, -0.02 /
    # -0.03 s; PX4's own position loop with acceleration feed-forward: 1.19 m, 0.40 s)
    for speed in (1.5, 2.5):
        track = fly_circle("v+track", 1.5, speed, duration=20.0)
        pva = fly_circle("pva", 1.5, speed, duration=20.0)
        assert abs(track.radius - 1.5) < 0.06 and abs(track.lag_s) < 0.06, track
        assert abs(track.radius - 1.5) < abs(pva.radius - 1.5)
        assert abs(track.lag_s) < pva.lag_s


def test_acceleration_feed_forward_pushes_without_leaving_the_integrator_changed():
    m = VehicleModel()
    m.reset([0.0, 0.0, 2.0])
    for _ in range(100):  # 1 s of a = 1 m/s^2 along x on a zero velocity command
        m.step([0.0, 0.0, 0.0], 0.01, acc=[1.0, 0.0, 0.0])
    assert m.vel[0, 0] > 0.2 and abs(m.vel[0, 1]) < 1e-9
    plain, pushed = VehicleModel(), VehicleModel()
    plain.reset([0.0, 0.0, 2.0])
    pushed.reset([0.0, 0.0, 2.0])
    plain.step([0.0, 0.0, 0.0], 0.01)
    pushed.step([0.0, 0.0, 0.0], 0.01, acc=[1.0, 0.0, 0.0])
    # the integrator (state[0:3]) carries no trace of the 1 m/s^2 after the step
    np.testing.assert_allclose(pushed.state[0, :3], plain.state[0, :3], atol=1e-3)
    assert not np.array_equal(pushed.state, plain.state)

def test_bad_circles_are_refused_and_the_fit_finds_a_circle():
    with pytest.raises(ValueError, match="mode"):
        fly_circle("position")
    with pytest.raises(ValueError, match="one turn"):
        fly_circle("v", 1.5, 1.5, duration=5.0)
    th = np.linspace(0, 2 * np.pi, 50)
    assert fit_radius(np.column_stack([3 + 2 * np.cos(th), -1 + 2 * np.sin(th)])) == \
        pytest.approx(2.0)
