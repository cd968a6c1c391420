"""The ring phases' velocity tracker: what to send PX4 so that its velocity follows the one
the ring law wants (and the safety filters allow), fast and damped, from the
predicted state of the vehicle.

PX4's velocity loop (MPC_XY_VEL_P_ACC against the airframe's drag, its attitude loop
behind) follows a new command about 0.7 s late (and a third short until its integrator
catches up, ~7 s), which is the lag a ring around a turning target showed. The mission
already predicts each vehicle over its delay with the vehicle model (mission.predict),
so the delay is out of the loop and the rest of the response is known: a linear plant
per horizontal axis (mission.vehicle's equations), state z = (v - v_d, I - I_d, f - f_d,
f') about steady flight at the wanted velocity v_d (I_d = f_d = drag v_d / gain hold
it), input c - v_d. The command is the discrete LQR's, c = v_d - K z (cost sum q (v -
v_d)^2 + (c - v_d)^2 per tick): a velocity-error boost damped by the attitude state,
which the plain boost (`k_vel`) is not. At steady flight it sends v_d, as PX4's
integrator then holds the drag; with q = 0 the tracker is off and `deficit_ff` cancels
only the drag."""

from __future__ import annotations

import functools

import numpy as np
import scipy.linalg
from numba import njit

from mission.vehicle import P_DRAG_H, P_GAIN, VehicleParams


@functools.lru_cache(maxsize=64)
def tracker_gains(vehicle: VehicleParams, dt: float, q: float) -> tuple[float, ...]:
    """The LQR gains (K_v, K_I, K_f, K_r) of one horizontal axis of `vehicle` for the
    control period dt and the velocity-error weight q (all zero for q = 0)."""
    if q <= 0:
        return (0.0, 0.0, 0.0, 0.0)
    v = vehicle
    kp, ki, kd, d, ap, at, g = v.kp_h, v.ki_h, v.kd_h, v.drag_h, v.att_p, v.att_tau, v.gain
    # z' = A z + B u: v' = g f - d v; I' = ki (u - v); f' = r;
    # r' = (att_p (kp (u - v) + I - kd (g f - d v) - f) - r) / att_tau
    a = np.array([
        [-d, 0.0, g, 0.0],
        [-ki, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [ap * (kd * d - kp) / at, ap / at, -ap * (kd * g + 1.0) / at, -1.0 / at],
    ])
    b = np.array([0.0, ki, 0.0, ap * kp / at])
    m = np.zeros((5, 5))
    m[:4, :4] = a
    m[:4, 4] = b
    e = scipy.linalg.expm(m * dt)  # zero-order hold over a tick
    ad, bd = e[:4, :4], e[:4, 4:5]
    keep = [0, 1, 2, 3] if ki > 0 else [0, 2, 3]  # without an integrator, I is a constant
    ad, bd = ad[np.ix_(keep, keep)], bd[keep]
    qm = np.diag([q] + [0.0] * (len(keep) - 1))
    r = np.ones((1, 1))
    p = scipy.linalg.solve_discrete_are(ad, bd, qm, r)
    k = np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad).ravel()
    if ki <= 0:  # ... whose offset the command cancels as it enters: u = kp c + I
        k = np.array([k[0], 1.0 / kp, k[1], k[2]])
    return tuple(float(x) for x in k)


@njit(cache=True)
def track_command(k, vp, vd, vel, integ, thrust, rate):
    """The command for one horizontal axis: wanted velocity vd, the predicted velocity,
    PX4 integrator, thrust acceleration and its rate; k = (K_v, K_I, K_f, K_r)."""
    hold = vp[P_DRAG_H] * vd / vp[P_GAIN]
    return vd - (k[0] * (vel - vd) + k[1] * (integ - hold) + k[2] * (thrust - hold)
                 + k[3] * rate)


@njit(cache=True)
def track_horizontal(k, vp, cmd, vel, integ, fr, i_span):
    """Both horizontal axes of one vehicle's command cmd (3,) through the tracker, in
    place: vel, integ (3,) its predicted velocity and PX4 integrator, fr (4,) thrust and
    rate (mission.predict's fr_out row). The integrator is kept within i_span of what
    holds the velocity (a model copy that ran on commands PX4 did not fly cannot push
    far)."""
    for a in range(2):
        hold = vp[P_DRAG_H] * vel[a] / vp[P_GAIN]
        ia = min(max(integ[a], hold - i_span), hold + i_span)
        cmd[a] = track_command(k, vp, cmd[a], vel[a], ia, fr[a], fr[2 + a])
