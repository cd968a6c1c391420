"""Simulated vehicle: PX4's offboard velocity response, with its transport delay.

One implementation serves two callers: the embedded swarm simulator steps N vehicles
inside numba loops (`vehicle_step`, callable from other njit code) and the simulated
MAVLink vehicle steps one from Python (`VehicleModel`, a thin wrapper of the same kernel).
The mission step runs it too, to predict its vehicles over their delay
(mission/predict.py). Replaying recorded commands through it and fitting it to flights:
mission/vehicle_fit.py.

Model, per axis: PX4's velocity PID (MPC_*_VEL_*_ACC) flying SIH's linear-drag point
mass, behind a dead time (c: velocity command, v: velocity, i.e. the EKF velocity PX4
regulates and the ground station sees, w: wind = air velocity, I: PX4's integrator,
f: thrust acceleration, r = f'; fitted to PX4 SIH by benchmarks/fit_vehicle.py):

    c_d(t) = c(t - delay)                           dead time (delay_h, delay_v)
    u      = kp (c_d - v) + I - kd a                PX4's PID, D on the measured acceleration
    horizontal:
      |u_xy| <= a_h_max                             tilt / thrust bound (norm), with PX4's
      I'   = ki ((c_d - v) - (2 / kp) (u_raw - u))  tracking anti-windup
      r'   = (att_p (u - f) - r) / att_tau          attitude P loop + rate-loop lag: 2nd
      f'   = r                                      order, w^2 = att_p / att_tau
    vertical:
      -a_dn_max <= u_z <= a_up_max                  thrust limits; I_z frozen while they
      I_z' = ki_v (c_d - v),  |I_z| <= g            bind and the error pushes on
      f_z' = (u_z - f_z) / lag_v                    thrust lag
    a      = gain f - drag (v - w),   v' = a        SIH's linear drag (SIH_KDV / SIH_MASS)

The command is clamped first as PX4 does: |c_xy| <= v_h_max, -v_dn_max <= c_z <= v_up_max
(MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_DN / _UP). `gain` (1 for PX4 SIH) is the fraction of the
commanded thrust acceleration the airframe realises (a robustness knob: PX4's integrator
removes its steady effect, not its dynamic one). The effective horizontal dead time is
delay_h + 1 / att_p (0.24 s fitted): a 3 m/s step shows almost nothing for 0.15 s,
reaches 1.93 m/s after 1 s, 2.45 m/s after 4 s (PX4's P against the drag leaves a third
of the command, its slow integrator removes that over ~7 s: 2.74 m/s after 9 s); at
1 Hz the response has gain 0.24 and -155 deg against the held command (PX4 SIH: 0.26,
-152 deg; the model before the delay: 0.15, -135 deg).
Axes: any right-handed frame whose last axis (index 2) is up, e.g. the mission's ENU.

Integration: sub-steps of at most SUBSTEP_FRACTION of the fastest time constant. In each,
the delayed command is its exact mean over the sub-step (a command change inside a
sub-step, which the delay makes the rule, is weighted by the time it is active), the PID
output is held, the attitude rate and the thrust lag are exact for that, and the drag is
exact for the sub-step's mean thrust acceleration. Results at dt 0.03 and 0.01 agree to
1e-12 for commands held over a tick.

State per vehicle (N_STATE float64; an all-zero row is valid: at rest, no integrator,
commanded zero since ever):
    [0:3]   I      velocity integrator (m/s^2)
    [3:6]   a      acceleration at the end of the last step (m/s^2)
    [6:9]   f      thrust acceleration (horizontal after the attitude loop, vertical
                   after the thrust lag), m/s^2
    [9:11]  r      horizontal thrust-acceleration rate (m/s^3)
    [11]    clock  vehicle-local time (s)
    [12]    nw     commands written into the delay line so far (a counter)
    [13]    rh     delay-line entry active at clock - delay_h
    [14]    rv     delay-line entry active at clock - delay_v
    [15:]   ring   RING entries (t, c0, c1, c2): command c applies from local time t;
                   entry j lives in slot j % RING. A command equal to the last one is not
                   written again, so a caller stepping at 100 Hz while the command changes
                   at 33 Hz uses one slot per change.
RING = 64 covers any delay up to (RING - 2) * dt (0.62 s at dt = 0.01 s); if a delay
outgrows it the oldest entries are dropped and the delay is cut short there (no crash).

Long because the model's constants are declared settings with their PX4 names (60 lines)
beside the one kernel they parameterise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np
from numba import njit

from mission.declare import Settings, setting

__all__ = [
    "EKF_POS_WANDER_STD",
    "EKF_POS_WANDER_TAU",
    "EKF_WANDER_STD",
    "EKF_WANDER_TAU",
    "N_STATE",
    "VehicleModel",
    "VehicleParams",
    "gust_init",
    "gust_step",
    "gust_step_noise",
    "vehicle_init_state",
    "vehicle_step",
]

G = 9.80665
# PX4 SIH's EKF2 velocity error (sysid flight: EKF minus SIH truth, east / north / up): an
# Ornstein-Uhlenbeck error PX4 regulates (so flies) and reports, while the position stays
# true (EKF2 follows GNSS). The embedded simulator's SimOptions.ekf_std and the simulated
# vehicles' ekf_wander fly it.
EKF_WANDER_STD = (0.27, 0.135, 0.16)  # m/s
EKF_WANDER_TAU = (3.0, 3.6, 4.4)  # s
# Its position error as the ground station sees it (eval --backend px4, 50 flee episodes:
# SIH's truth minus the ground station's view, RMS per episode averaged, east / north /
# up; correlation times from 2 episodes; the telemetry's 20-40 ms age inside): not true
# after all, and slow; the height's (barometer) grows with the time in the air (0.55 m
# over the first 10 episodes, 0.88 m over the last 10), which this stationary model leaves
# out. The embedded simulator's SimOptions.ekf_pos_std measures the vehicles with it (PX4
# flies velocity commands: the error does not move a vehicle, it misplaces it in the
# mission's view).
EKF_POS_WANDER_STD = (0.29, 0.18, 0.67)  # m
EKF_POS_WANDER_TAU = (5.5, 8.7, 3.8)  # s

# Packed parameter layout (VehicleParams.packed()), read by the njit kernels.
(P_KP_H, P_KI_H, P_KD_H, P_DRAG_H, P_ATT_P, P_ATT_TAU, P_DELAY_H, P_A_H_MAX,
 P_KP_V, P_KI_V, P_KD_V, P_DRAG_V, P_LAG_V, P_DELAY_V, P_A_UP_MAX, P_A_DN_MAX,
 P_V_H_MAX, P_V_UP_MAX, P_V_DN_MAX, P_GAIN) = range(20)

# State layout (see the module doc).
S_I, S_A, S_F, S_R = 0, 3, 6, 9
S_CLOCK, S_NW, S_RH, S_RV, S_RING = 11, 12, 13, 14, 15
RING = 64
N_STATE = S_RING + 4 * RING

SUBSTEP_FRACTION = 0.25
T_PAST = -1.0e9  # time of the initial delay-line entry: "since ever"


@dataclass(frozen=True)
class VehicleParams(Settings):
    """Constants of the velocity response; defaults = benchmarks/fit_vehicle.py on the
    PX4 SIH system-identification flight (EKF telemetry, PX4 clock; a_h_max on the
    swarmcap capture flight, the only one that reaches it). Gains in PX4's units."""

    kp_h: float = setting(1.8, unit="1/s", gt=0, le=20.0,
                          doc="horizontal velocity P (MPC_XY_VEL_P_ACC)")
    ki_h: float = setting(0.4, unit="1/s^2", ge=0, le=20.0,
                          doc="horizontal velocity I (MPC_XY_VEL_I_ACC)")
    kd_h: float = setting(0.2, ge=0, le=5.0,
                          doc="horizontal velocity D on the acceleration (MPC_XY_VEL_D_ACC)")
    drag_h: float = setting(1.0256, unit="1/s", ge=0, le=10.0,
                            doc="horizontal linear drag (SIH_KDV / SIH_MASS = 1)")
    att_p: float = setting(4.969, unit="1/s", gt=0.1, le=100.0,
                           doc="attitude P loop (MC_ROLL_P = 4): tilt follows in 1/att_p")
    att_tau: float = setting(0.0705, unit="s", ge=0.002, le=1.0,
                             doc="rate loop and motor lag behind the attitude loop")
    delay_h: float = setting(0.0401, unit="s", ge=0, le=0.5,
                             doc="horizontal dead time, command sent to PX4's controller")
    a_h_max: float = setting(6.52, unit="m/s^2", gt=0.1, le=100.0,
                             doc="bound on the horizontal thrust acceleration (tilt)")
    kp_v: float = setting(4.0, unit="1/s", gt=0, le=40.0,
                          doc="vertical velocity P (MPC_Z_VEL_P_ACC)")
    ki_v: float = setting(3.93, unit="1/s^2", ge=0, le=40.0,
                          doc="vertical velocity I (MPC_Z_VEL_I_ACC 2, with the hover-thrust "
                              "estimator)")
    kd_v: float = setting(0.0, ge=0, le=5.0,
                          doc="vertical velocity D (MPC_Z_VEL_D_ACC)")
    drag_v: float = setting(1.0, unit="1/s", ge=0, le=10.0, doc="vertical linear drag")
    lag_v: float = setting(0.0409, unit="s", ge=0.002, le=1.0,
                           doc="vertical thrust lag (SIH_T_TAU 0.05)")
    delay_v: float = setting(0.0131, unit="s", ge=0, le=0.5, doc="vertical dead time")
    a_up_max: float = setting(G, unit="m/s^2", gt=0, le=100.0,
                              doc="upward thrust acceleration beyond hover (MPC_THR_MAX)")
    a_dn_max: float = setting(0.76 * G, unit="m/s^2", gt=0, le=G,
                              doc="downward thrust acceleration below hover (MPC_THR_MIN)")
    v_h_max: float = setting(12.0, unit="m/s", gt=0, le=100.0,
                             doc="horizontal command clamp (MPC_XY_VEL_MAX)")
    v_up_max: float = setting(3.0, unit="m/s", gt=0, le=100.0,
                              doc="climb command clamp (MPC_Z_VEL_MAX_UP)")
    v_dn_max: float = setting(1.5, unit="m/s", gt=0, le=100.0,
                              doc="descent command clamp (MPC_Z_VEL_MAX_DN)")
    gain: float = setting(1.0, gt=0.05, le=5.0,
                          doc="fraction of the commanded thrust acceleration realised")

    def packed(self) -> np.ndarray:
        """The constants as a float64 array in the P_* layout, for the njit kernels."""
        return np.array([getattr(self, f.name) for f in fields(self)], dtype=np.float64)

    @classmethod
    def from_packed(cls, p) -> VehicleParams:
        """Inverse of packed()."""
        return cls(*(float(x) for x in p))

    def variant(self, lag: float = 1.0, delay: float = 0.0, gain: float = 1.0) -> VehicleParams:
        """A perturbed vehicle for robustness runs: every lag (1/att_p, att_tau, lag_v)
        times `lag`, `delay` s more dead time on every axis, the thrust gain times `gain`."""
        return replace(self, att_p=self.att_p / lag, att_tau=self.att_tau * lag,
                       lag_v=self.lag_v * lag, delay_h=self.delay_h + delay,
                       delay_v=self.delay_v + delay, gain=self.gain * gain)

    @property
    def dead_time(self) -> float:
        """Effective horizontal dead time (s): delay_h + 1 / att_p (`dead_time_h`)."""
        return float(dead_time_h(self.packed()))


# ---------------------------------------------------------------------------- kernels


@njit(cache=True)
def dead_time_h(p):
    """Effective horizontal dead time (s) of packed parameters p: delay_h + 1 / att_p."""
    return p[P_DELAY_H] + 1.0 / p[P_ATT_P]


@njit(cache=True)
def vehicle_init_state(vel, state, p):
    """Set `state` (N, N_STATE) for steady flight at `vel` (N, 3): integrator and thrust
    holding the drag, zero acceleration, commanded `vel` since ever, clock 0."""
    g = p[P_GAIN]
    for i in range(vel.shape[0]):
        for k in range(3):
            dr = p[P_DRAG_V] if k == 2 else p[P_DRAG_H]
            state[i, S_I + k] = dr * vel[i, k] / g
            state[i, S_A + k] = 0.0
            state[i, S_F + k] = dr * vel[i, k] / g
        state[i, S_R] = 0.0
        state[i, S_R + 1] = 0.0
        state[i, S_CLOCK] = 0.0
        state[i, S_NW] = 1.0
        state[i, S_RH] = 0.0
        state[i, S_RV] = 0.0
        state[i, S_RING] = T_PAST
        for k in range(3):
            state[i, S_RING + 1 + k] = vel[i, k]


@njit(cache=True, inline="always")
def _mean_delayed(state, i, r, nw, lo, hi, k0, k1, out):
    """Mean over local time [lo, hi] of components k0..k1-1 of the delay line, from
    entry r (active at lo) on; returns the entry active at hi."""
    for k in range(k0, k1):
        out[k] = 0.0
    t = lo
    while True:
        base = S_RING + 4 * (r % RING)
        tn = state[i, S_RING + 4 * ((r + 1) % RING)] if r + 1 < nw else math.inf
        if tn > hi:
            for k in range(k0, k1):
                out[k] += state[i, base + 1 + k] * (hi - t)
            break
        if tn > t:
            for k in range(k0, k1):
                out[k] += state[i, base + 1 + k] * (tn - t)
            t = tn
        r += 1
    inv = 1.0 / (hi - lo)
    for k in range(k0, k1):
        out[k] *= inv
    return r


@njit(cache=True, inline="always")
def write_command(state, i, t, c0, c1, c2, p):
    """Vehicle i's command (c0, c1, c2) from local time t on (or the last entry's time,
    if later): clamped as PX4 does, written into the delay line unless equal to the last."""
    vhm = p[P_V_H_MAX]
    ch = math.sqrt(c0 * c0 + c1 * c1)
    if ch > vhm:
        s = vhm / ch
        c0, c1 = c0 * s, c1 * s
    c2 = min(max(c2, -p[P_V_DN_MAX]), p[P_V_UP_MAX])
    nw = int(state[i, S_NW])
    if nw == 0:  # a zeroed state: commanded zero since ever
        state[i, S_RING] = T_PAST
        nw = 1
    last = S_RING + 4 * ((nw - 1) % RING)
    if c0 != state[i, last + 1] or c1 != state[i, last + 2] or c2 != state[i, last + 3]:
        slot = S_RING + 4 * (nw % RING)
        state[i, slot] = max(t, state[i, last])
        state[i, slot + 1] = c0
        state[i, slot + 2] = c1
        state[i, slot + 3] = c2
        nw += 1
    state[i, S_NW] = nw


@njit(cache=True)
def vehicle_step(pos, vel, state, cmd, wind, dt, p):
    """Advance N vehicles by dt in place: cmd is held over [clock, clock + dt] and reaches
    the controller delay_h (delay_v) later. pos, vel, cmd, wind: (N, 3) float64 (m, m/s;
    wind = air velocity); state: (N, N_STATE); p: VehicleParams.packed(). Returns nothing."""
    if dt <= 0.0:
        return
    kph, kih, kdh, drh = p[P_KP_H], p[P_KI_H], p[P_KD_H], p[P_DRAG_H]
    kpv, kiv, kdv, drv = p[P_KP_V], p[P_KI_V], p[P_KD_V], p[P_DRAG_V]
    gn = p[P_GAIN]
    tmin = min(min(p[P_ATT_TAU], p[P_LAG_V]), 1.0 / p[P_ATT_P])
    tmin = min(tmin, 1.0 / (gn * kph / (1.0 + gn * kdh) + drh))
    tmin = min(tmin, 1.0 / (gn * kpv / (1.0 + gn * kdv) + drv))
    m = max(1, int(math.ceil(dt / (SUBSTEP_FRACTION * tmin) - 1e-9)))
    h = dt / m
    arw = 2.0 / kph
    katt = p[P_ATT_P]
    ar = math.exp(-h / p[P_ATT_TAU])
    mr = p[P_ATT_TAU] * (1.0 - ar) / h  # mean over the sub-step of the rate's decay
    nr = p[P_ATT_TAU] * (1.0 - mr)  # ... and of its integral
    av = math.exp(-h / p[P_LAG_V])
    mv = p[P_LAG_V] * (1.0 - av) / h
    bh = math.exp(-drh * h)
    bv = math.exp(-drv * h)
    gh = gn * ((1.0 - bh) / drh if drh > 0.0 else h)
    gv = gn * ((1.0 - bv) / drv if drv > 0.0 else h)
    ahmax, aup, adn = p[P_A_H_MAX], p[P_A_UP_MAX], p[P_A_DN_MAX]
    dly_h, dly_v = p[P_DELAY_H], p[P_DELAY_V]
    cd = np.empty(3)
    for i in range(pos.shape[0]):
        t0 = state[i, S_CLOCK]
        write_command(state, i, t0, cmd[i, 0], cmd[i, 1], cmd[i, 2], p)
        nw = int(state[i, S_NW])
        rh = max(int(state[i, S_RH]), nw - RING)
        rv = max(int(state[i, S_RV]), nw - RING)
        x0, x1, x2 = pos[i, 0], pos[i, 1], pos[i, 2]
        v0, v1, v2 = vel[i, 0], vel[i, 1], vel[i, 2]
        w0, w1, w2 = wind[i, 0], wind[i, 1], wind[i, 2]
        i0, i1, i2 = state[i, S_I], state[i, S_I + 1], state[i, S_I + 2]
        f0, f1, f2 = state[i, S_F], state[i, S_F + 1], state[i, S_F + 2]
        r0, r1 = state[i, S_R], state[i, S_R + 1]
        for j in range(m):
            s0 = t0 + j * h
            rh = _mean_delayed(state, i, rh, nw, s0 - dly_h, s0 + h - dly_h, 0, 2, cd)
            rv = _mean_delayed(state, i, rv, nw, s0 - dly_v, s0 + h - dly_v, 2, 3, cd)
            # PX4's velocity PID, D on the measured acceleration.
            e0, e1, e2 = cd[0] - v0, cd[1] - v1, cd[2] - v2
            u0 = kph * e0 + i0 - kdh * (gn * f0 - drh * (v0 - w0))
            u1 = kph * e1 + i1 - kdh * (gn * f1 - drh * (v1 - w1))
            u2 = kpv * e2 + i2 - kdv * (gn * f2 - drv * (v2 - w2))
            # Horizontal bound, with PX4's tracking anti-windup.
            un = math.sqrt(u0 * u0 + u1 * u1)
            if un > ahmax:
                s = ahmax / un
                e0 -= arw * (u0 - u0 * s)
                e1 -= arw * (u1 - u1 * s)
                u0, u1 = u0 * s, u1 * s
            # Thrust limits, the integrator frozen while pushing into them.
            if u2 > aup:
                u2 = aup
                e2 = min(e2, 0.0)
            elif u2 < -adn:
                u2 = -adn
                e2 = max(e2, 0.0)
            i0 += kih * e0 * h
            i1 += kih * e1 * h
            i2 = min(max(i2 + kiv * e2 * h, -G), G)
            # Attitude: rate setpoint att_p (u - f), the rate follows with att_tau.
            q0 = katt * (u0 - f0)
            q1 = katt * (u1 - f1)
            fm0 = f0 + 0.5 * h * q0 + (r0 - q0) * nr
            fm1 = f1 + 0.5 * h * q1 + (r1 - q1) * nr
            f0 += h * (q0 + (r0 - q0) * mr)
            f1 += h * (q1 + (r1 - q1) * mr)
            r0 = q0 + (r0 - q0) * ar
            r1 = q1 + (r1 - q1) * ar
            # Vertical thrust lag.
            fm2 = u2 + (f2 - u2) * mv
            f2 = u2 + (f2 - u2) * av
            # Drag, exact for the sub-step's mean thrust acceleration.
            n0 = bh * v0 + (1.0 - bh) * w0 + gh * fm0
            n1 = bh * v1 + (1.0 - bh) * w1 + gh * fm1
            n2 = bv * v2 + (1.0 - bv) * w2 + gv * fm2
            x0 += 0.5 * (v0 + n0) * h
            x1 += 0.5 * (v1 + n1) * h
            x2 += 0.5 * (v2 + n2) * h
            v0, v1, v2 = n0, n1, n2
        pos[i, 0], pos[i, 1], pos[i, 2] = x0, x1, x2
        vel[i, 0], vel[i, 1], vel[i, 2] = v0, v1, v2
        state[i, S_I], state[i, S_I + 1], state[i, S_I + 2] = i0, i1, i2
        state[i, S_F], state[i, S_F + 1], state[i, S_F + 2] = f0, f1, f2
        state[i, S_R], state[i, S_R + 1] = r0, r1
        state[i, S_A] = gn * f0 - drh * (v0 - w0)
        state[i, S_A + 1] = gn * f1 - drh * (v1 - w1)
        state[i, S_A + 2] = gn * f2 - drv * (v2 - w2)
        state[i, S_CLOCK] = t0 + dt
        state[i, S_RH] = rh
        state[i, S_RV] = rv


@njit(cache=True)
def gust_step_noise(wind, dt, sigma, tau, xi):
    """Ornstein-Uhlenbeck gust update in place, exact for any dt.

    wind: (N, 3) gust velocity (m/s); sigma: (3,) stationary std per axis (m/s);
    tau: (3,) correlation time per axis (s); xi: (N, 3) standard normal draws.
    """
    for k in range(3):
        phi = math.exp(-dt / tau[k])
        q = sigma[k] * math.sqrt(1.0 - phi * phi)
        for i in range(wind.shape[0]):
            wind[i, k] = phi * wind[i, k] + q * xi[i, k]


@njit(cache=True)
def gust_step(wind, dt, sigma, tau, rng):
    """As gust_step_noise, drawing from `rng` (a np.random.Generator: seeded, per episode)."""
    for k in range(3):
        phi = math.exp(-dt / tau[k])
        q = sigma[k] * math.sqrt(1.0 - phi * phi)
        for i in range(wind.shape[0]):
            wind[i, k] = phi * wind[i, k] + q * rng.standard_normal()


@njit(cache=True)
def gust_init(wind, sigma, rng):
    """Draw `wind` (N, 3) from the stationary distribution (std sigma per axis)."""
    for i in range(wind.shape[0]):
        for k in range(3):
            wind[i, k] = sigma[k] * rng.standard_normal()


# ----------------------------------------------------------------------- Python side


class VehicleModel:
    """N vehicles stepped from Python (the simulated MAVLink vehicle); wraps vehicle_step.

    Attributes pos, vel: (n, 3) float64 in the caller's frame (last axis vertical);
    state: (n, N_STATE) (an all-zero row: at rest). Commands and wind may be (3,) when
    n == 1 or (n, 3).
    """

    def __init__(self, params: VehicleParams | None = None, n: int = 1) -> None:
        if n < 1:
            raise ValueError(f"n = {n!r}: must be >= 1")
        self.params = params if params is not None else VehicleParams()
        self.n = n
        self._p = self.params.packed()
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.state = np.zeros((n, N_STATE))
        self._zero_wind = np.zeros((n, 3))

    def _as_n3(self, x, name: str) -> np.ndarray:
        a = np.asarray(x, dtype=np.float64)
        if a.shape == (3,):
            a = np.broadcast_to(a, (self.n, 3))
        if a.shape != (self.n, 3):
            raise ValueError(f"{name} has shape {a.shape}: must be (3,) or ({self.n}, 3)")
        return np.ascontiguousarray(a)

    def reset(self, pos, vel=None) -> None:
        """Place the vehicles at pos, in steady flight at vel (default hover)."""
        self.pos = self._as_n3(pos, "pos").copy()
        self.vel = np.zeros((self.n, 3)) if vel is None else self._as_n3(vel, "vel").copy()
        p = self.params
        if (np.any(np.hypot(self.vel[:, 0], self.vel[:, 1]) > p.v_h_max)
                or np.any(self.vel[:, 2] > p.v_up_max) or np.any(self.vel[:, 2] < -p.v_dn_max)):
            raise ValueError("reset velocity exceeds the vehicle's command clamps "
                             f"(v_h_max {p.v_h_max}, v_up_max {p.v_up_max}, "
                             f"v_dn_max {p.v_dn_max})")
        vehicle_init_state(self.vel, self.state, self._p)

    def step(self, cmd, dt: float, wind=None, acc=None) -> None:
        """Advance by dt (s) under velocity command cmd (m/s) and optional wind (m/s).

        acc (m/s^2): PX4's acceleration feed-forward (the `a` of a position + velocity +
        acceleration setpoint), added to its velocity PID's output over the step, not
        delayed. It enters exactly where the integrator does, so it rides on it for the
        step (the vertical integrator's +-g bound then counts it too)."""
        w = self._zero_wind if wind is None else self._as_n3(wind, "wind")
        a = None if acc is None else self._as_n3(acc, "acc")
        if a is not None:
            self.state[:, S_I:S_I + 3] += a
        vehicle_step(self.pos, self.vel, self.state, self._as_n3(cmd, "cmd"), w, float(dt),
                     self._p)
        if a is not None:
            self.state[:, S_I:S_I + 3] -= a

    @property
    def acc(self) -> np.ndarray:
        """Current acceleration (n, 3), m/s^2."""
        return self.state[:, S_A:S_A + 3].copy()
