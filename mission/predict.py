"""State prediction over the vehicles' delay: what each capture UAV's state will be when
the command computed now starts to act (a Smith-predictor-like compensation).

PX4 acts on a velocity command delay_h after it is sent, and the telemetry the mission
reads is `age` old: the state a new command meets lies age + delay_h ahead of the
measurement, and the commands already sent decide it. Every vehicle has a copy of the
vehicle model (mission.vehicle) running on the measurements' clock (the time each was
taken: the tick's time less its age): each tick the copy is first stepped from the last
measurement to the new one's time (its unobservable states, PX4's integrator, the
attitude and the delay line, run on; no step for a sample read again), then a scratch
copy from the new measurement over age + delay_h + `ahead` gives the predicted state.
The command sent at tick time t is written into the delay line at t - telemetry_age,
the copy's delay being telemetry_age + delay_h (predictor_params), so it acts at
t + delay_h however old each measurement was. Ages vary tick to tick: PX4 streams its
position at 50 Hz and the mission reads it at 33 Hz (ages 0-20 ms apart); a copy stepped
by the tick instead would drift by that against its measurements, and its thrust and
integrator, which the tracker feeds back, with it. The prediction only uses the commands
already sent; the model's errors enter through those 0.06 s only.

`velocity_bias` estimates a vehicle's velocity-estimate error, which PX4 regulates as if
it were true: PX4 SIH's EKF2 velocity is off by 0.1-0.3 m/s for seconds while its
position follows GNSS, so a vehicle commanded to hover drifts. The bias is the reported
velocity minus the reported position's rate, both through the same first-order filter
(so the rate needs no differencing: the filtered position lags the position by its rate
times the filter's time).

Per vehicle, a row of N_PRED floats: the model copy's state (N_STATE, its clock the last
measurement's time), a flag (1 once the copy follows a measurement), the bias filter's
position and velocity (3 + 3) and a flag (1 once it has started), the last measurement
(position, velocity: 3 + 3).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mission.vehicle import (
    N_STATE,
    P_DELAY_H,
    P_DELAY_V,
    P_DRAG_H,
    P_DRAG_V,
    P_GAIN,
    RING,
    S_CLOCK,
    S_F,
    S_I,
    S_NW,
    S_R,
    S_RING,
    vehicle_init_state,
    vehicle_step,
    write_command,
)

PR_READY = N_STATE
PR_PF = N_STATE + 1
PR_VF = N_STATE + 4
PR_BIAS = N_STATE + 7
PR_MP = N_STATE + 8
PR_MV = N_STATE + 11
N_PRED = N_STATE + 14


@njit(cache=True)
def predictor_params(vp, age):
    """The copy's parameters: the vehicle's, with the telemetry age added to its delays
    (the copy runs on the measurement's clock, `age` behind the vehicle)."""
    q = vp.copy()
    q[P_DELAY_H] += age
    q[P_DELAY_V] += age
    return q


@njit(cache=True)
def predict_states(pstate, pos, vel, active, qp, stamp, horizon, pos_out, vel_out, int_out):
    """Predicted positions, velocities and PX4 velocity integrators (N, 3) `horizon` s
    after the measurement (pos, vel), taken at time `stamp` (s, the mission's clock),
    from each vehicle's model copy in pstate (N, N_PRED) and the commands it holds; an
    inactive vehicle predicts constant velocity (its integrator: holding that velocity).
    A copy starts (again) in steady flight at its first measurement. qp:
    predictor_params(...)."""
    n = pos.shape[0]
    predict_each(pstate, pos, vel, active, qp, np.full(n, stamp), np.full(n, horizon),
                 pos_out, vel_out, int_out, np.zeros((n, 4)))


@njit(cache=True)
def predict_each(pstate, pos, vel, active, qp, stamps, horizons, pos_out, vel_out, int_out,
                 fr_out):
    """predict_states with a stamp and a horizon (N,) per vehicle (each one's telemetry
    age); also the predicted horizontal thrust acceleration and its rate into fr_out
    (N, 4: f_x, f_y, f_x', f_y'), which the velocity tracker (mission.tracker) feeds back."""
    n = pos.shape[0]
    sp = np.empty((1, 3))
    sv = np.empty((1, 3))
    ss = np.empty((1, N_STATE))
    c = np.empty((1, 3))
    w = np.zeros((1, 3))
    for i in range(n):
        horizon = horizons[i]
        if not active[i]:
            pstate[i, PR_READY] = 0.0
        elif pstate[i, PR_READY] == 0.0:
            # (Re)start: steady flight at the measured velocity, commanded so since ever.
            for a in range(3):
                sv[0, a] = vel[i, a]
            vehicle_init_state(sv, pstate[i:i + 1, :N_STATE], qp)
            pstate[i, S_CLOCK] = stamps[i]
            pstate[i, PR_READY] = 1.0
        elif stamps[i] > pstate[i, S_CLOCK]:
            # On from the last measurement to this one, under the commands sent.
            _last_command(pstate, i, c)
            for a in range(3):
                sp[0, a] = pstate[i, PR_MP + a]
                sv[0, a] = pstate[i, PR_MV + a]
            vehicle_step(sp, sv, pstate[i:i + 1, :N_STATE], c, w,
                         stamps[i] - pstate[i, S_CLOCK], qp)
        if not active[i]:
            for a in range(3):
                pos_out[i, a] = pos[i, a] + vel[i, a] * max(horizon, 0.0)
                vel_out[i, a] = vel[i, a]
                dr = qp[P_DRAG_V] if a == 2 else qp[P_DRAG_H]
                int_out[i, a] = dr * vel[i, a] / qp[P_GAIN]
            for a in range(2):
                fr_out[i, a] = qp[P_DRAG_H] * vel[i, a] / qp[P_GAIN]
                fr_out[i, 2 + a] = 0.0
            continue
        for a in range(3):
            pstate[i, PR_MP + a] = pos[i, a]
            pstate[i, PR_MV + a] = vel[i, a]
        if horizon <= 0.0:
            for a in range(3):
                pos_out[i, a] = pos[i, a]
                vel_out[i, a] = vel[i, a]
                int_out[i, a] = pstate[i, S_I + a]
            for a in range(2):
                fr_out[i, a] = pstate[i, S_F + a]
                fr_out[i, 2 + a] = pstate[i, S_R + a]
            continue
        for a in range(3):
            sp[0, a] = pos[i, a]
            sv[0, a] = vel[i, a]
        for k in range(N_STATE):
            ss[0, k] = pstate[i, k]
        # The command after the last one sent is unknown: hold the last (it cannot act
        # within the delay anyway).
        _last_command(pstate, i, c)
        vehicle_step(sp, sv, ss, c, w, horizon, qp)
        for a in range(3):
            pos_out[i, a] = sp[0, a]
            vel_out[i, a] = sv[0, a]
            int_out[i, a] = ss[0, S_I + a]
        for a in range(2):
            fr_out[i, a] = ss[0, S_F + a]
            fr_out[i, 2 + a] = ss[0, S_R + a]


@njit(cache=True, inline="always")
def _last_command(pstate, i, out):
    """The last command in vehicle i's delay line into out (1, 3) (zero if none)."""
    nw = int(pstate[i, S_NW])
    base = S_RING + 4 * ((max(nw, 1) - 1) % RING)
    for a in range(3):
        out[0, a] = pstate[i, base + 1 + a] if nw > 0 else 0.0


@njit(cache=True)
def record_commands(pstate, active, cmd, qp, t, telemetry_age):
    """After the tick at time t: every active copy learns the command it was sent, which
    acts delay_h after t (written at t - telemetry_age: the copy's delay is
    telemetry_age + delay_h; its clock, the last measurement's time t - age with age >=
    telemetry_age, is never later)."""
    for i in range(pstate.shape[0]):
        if not active[i] or pstate[i, PR_READY] == 0.0:
            continue
        write_command(pstate, i, t - telemetry_age, cmd[i, 0], cmd[i, 1], cmd[i, 2], qp)


@njit(cache=True)
def bias_filter(f, pos, vel, g, dt, out):
    """One vehicle's bias filter f (7,): [x_f (3), v_f (3), started]; advances it by one
    tick (g = 1 - exp(-dt / tau)) and writes the bias (3,) into out. The filtered
    position lags a steady motion v by v dt (1 - g) / g, so its rate is (x - x_f) g /
    (dt (1 - g)), exactly for a steady motion."""
    k = g / (dt * (1.0 - g))
    if f[6] == 0.0:  # start as if it had been in steady motion at vel, without bias
        for a in range(3):
            f[a] = pos[a] - vel[a] * dt / g
            f[3 + a] = vel[a]
        f[6] = 1.0
    for a in range(3):
        f[a] += g * (pos[a] - f[a])
        f[3 + a] += g * (vel[a] - f[3 + a])
        out[a] = f[3 + a] - (pos[a] - f[a]) * k


@njit(cache=True)
def velocity_bias(pstate, pos, vel, active, tau, dt, out):
    """Each vehicle's velocity-estimate bias (N, 3) into out: the filtered reported
    velocity minus the filtered reported position's rate, over the time constant tau
    (zero for an inactive vehicle or tau = 0; the filters restart after a gap)."""
    if tau <= 0.0:
        out[:] = 0.0
        return
    g = 1.0 - np.exp(-dt / tau)
    for i in range(pos.shape[0]):
        if not active[i]:
            pstate[i, PR_BIAS] = 0.0
            for a in range(3):
                out[i, a] = 0.0
            continue
        bias_filter(pstate[i, PR_PF:PR_BIAS + 1], pos[i], vel[i], g, dt, out[i])
