"""Simulated vehicle: velocity-commanded point mass with a PX4-like velocity response.

One implementation serves two callers: the embedded swarm simulator steps N vehicles
inside numba loops (`vehicle_step`, callable from other njit code) and the simulated
MAVLink vehicle steps one from Python (`VehicleModel`, a thin wrapper of the same kernel).

Model, per axis, read as PX4's velocity PI loop flying an airframe with linear drag
(c: velocity command, v: velocity, w: wind = air velocity, b: integrator state in m/s,
a: acceleration; constants tau, deficit d, t_int, lag; horizontal and vertical sets):

    a_target = ((1 - d) c + b - v) / tau + (d / tau) w     fast lag, steady deficit d c
    a'       = (a_target - a) / lag                         attitude / thrust lag
    v'       = a
    b'       = (c - v) / t_int                              deficit integrates out slowly

Equivalent PX4 form: a = Kp (c - v) + I - kd (v - w) with Kp + kd = 1/tau, kd = d/tau,
I = b/tau, Ki = 1/(tau t_int) (the lag is applied to the sum, drag included). After a
stop the integrator still holds the drag compensation b, so the vehicle creeps on at
v = b, which bleeds off with time constant t_int: the slow tail. Wind acts through the
drag term only, so an axis with d = 0 (vertical, as fitted) ignores it. Bounds:
|c| <= v_max (setpoint clamp), |a_target|, |a| <= a_max (3D norm), |v| <= v_max (3D
norm, by metric projection, so |dv/dt| <= a_max still holds); the integrator is frozen
while a bound is active (anti-windup).

Axes: any right-handed Cartesian frame whose last axis (index 2) is vertical, e.g. the
mission's ENU world (z up). The PX4 log is NED: it is converted as (e, n, -d).
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass

import numpy as np
from numba import njit

from mission.declare import Settings, setting

__all__ = [
    "N_STATE",
    "VehicleModel",
    "VehicleParams",
    "fit",
    "gust_init",
    "gust_step",
    "gust_step_noise",
    "load_log",
    "replay",
    "vehicle_init_state",
    "vehicle_step",
]

# Packed parameter layout (VehicleParams.packed()), read by the njit kernels.
P_TAU_H, P_DEF_H, P_TINT_H, P_LAG_H = 0, 1, 2, 3
P_TAU_V, P_DEF_V, P_TINT_V, P_LAG_V = 4, 5, 6, 7
P_A_MAX, P_V_MAX = 8, 9

# State per vehicle: [b_x, b_y, b_z, a_x, a_y, a_z] (integrator m/s, acceleration m/s^2).
N_STATE = 6

# Sub-step length as a fraction of the fastest time constant: keeps the semi-implicit
# update within 1 % of a step's size of a fine-step solution on the fitted parameters.
SUBSTEP_FRACTION = 0.25


@dataclass(frozen=True)
class VehicleParams(Settings):
    """Constants of the velocity response; defaults = fit() on the PX4 SIH step log.

    Ranges: what a flyable multirotor could have. The log shows no vertical deficit and
    no vertical tail; a_max is fitted (the log's large steps peak near it; the fit is
    flat from 4.6 to 5.0 m/s^2); v_max, not reached by the log, is PX4's MPC_XY_VEL_MAX
    default. Mission speed limits are the controllers' job.
    """

    tau_h: float = setting(0.548, unit="s", ge=0.01, le=10.0,
                           doc="horizontal fast time constant")
    deficit_h: float = setting(0.310, ge=0.0, le=0.95,
                               doc="horizontal steady fraction missing before the "
                                   "integrator removes it (drag / (Kp + drag))")
    t_int_h: float = setting(10.0, unit="s", ge=0.1, le=math.inf, finite=False,
                             doc="horizontal integration time of the deficit, the tail's "
                                 "decay time (inf: no integrator)")
    lag_h: float = setting(0.185, unit="s", ge=0.001, le=2.0,
                           doc="horizontal attitude lag on the acceleration")
    tau_v: float = setting(0.282, unit="s", ge=0.01, le=10.0,
                           doc="vertical fast time constant")
    deficit_v: float = setting(0.0, ge=0.0, le=0.95, doc="vertical steady deficit")
    t_int_v: float = setting(10.1, unit="s", ge=0.1, le=math.inf, finite=False,
                             doc="vertical integration time")
    lag_v: float = setting(0.0392, unit="s", ge=0.001, le=2.0, doc="vertical thrust lag")
    a_max: float = setting(4.73, unit="m/s^2", ge=0.1, le=100.0,
                           doc="bound on the 3D acceleration")
    v_max: float = setting(12.0, unit="m/s", ge=0.1, le=100.0,
                           doc="bound on the 3D speed")

    def packed(self) -> np.ndarray:
        """The constants as a float64 array in the P_* layout, for the njit kernels."""
        return np.array(astuple(self), dtype=np.float64)

    @classmethod
    def from_packed(cls, p: np.ndarray) -> VehicleParams:
        """Inverse of packed()."""
        return cls(*(float(x) for x in p))


# ---------------------------------------------------------------------------- kernels


@njit(cache=True)
def vehicle_init_state(vel, state, p):
    """Set `state` (N, N_STATE) for steady flight at `vel` (N, 3): integrator holding
    the drag compensation (b = deficit * v), zero acceleration."""
    for i in range(vel.shape[0]):
        for k in range(3):
            d = p[P_DEF_V] if k == 2 else p[P_DEF_H]
            state[i, k] = d * vel[i, k]
            state[i, 3 + k] = 0.0


@njit(cache=True)
def vehicle_step(pos, vel, state, cmd, wind, dt, p):
    """Advance N vehicles by dt in place.

    pos, vel, cmd, wind: (N, 3) float64 (m, m/s; wind = air velocity); state: (N, 6);
    p: VehicleParams.packed(). Sub-steps so that no sub-step exceeds SUBSTEP_FRACTION
    of the fastest time constant. Returns nothing.
    """
    if dt <= 0.0:
        return
    a_max = p[P_A_MAX]
    v_max = p[P_V_MAX]
    h_max = SUBSTEP_FRACTION * min(min(p[P_TAU_H], p[P_TAU_V]), min(p[P_LAG_H], p[P_LAG_V]))
    m = int(math.ceil(dt / h_max - 1e-9))
    h = dt / m
    # Per-axis coefficients (axes 0, 1 horizontal; axis 2 vertical).
    itau_h = 1.0 / p[P_TAU_H]
    itau_v = 1.0 / p[P_TAU_V]
    g_h = 1.0 - p[P_DEF_H]
    g_v = 1.0 - p[P_DEF_V]
    kd_h = p[P_DEF_H] * itau_h
    kd_v = p[P_DEF_V] * itau_v
    ki_h = h / p[P_TINT_H]  # t_int = inf gives 0
    ki_v = h / p[P_TINT_V]
    al_h = 1.0 - math.exp(-h / p[P_LAG_H])  # exact lag update for a held target
    al_v = 1.0 - math.exp(-h / p[P_LAG_V])
    mu_h = al_h * p[P_LAG_H] / h  # weight of the initial a in the sub-step's mean a
    mu_v = al_v * p[P_LAG_V] / h
    for i in range(pos.shape[0]):
        c0, c1, c2 = cmd[i, 0], cmd[i, 1], cmd[i, 2]
        cn = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        if cn > v_max:
            s = v_max / cn
            c0, c1, c2 = c0 * s, c1 * s, c2 * s
        w0, w1, w2 = wind[i, 0], wind[i, 1], wind[i, 2]
        v0, v1, v2 = vel[i, 0], vel[i, 1], vel[i, 2]
        b0, b1, b2 = state[i, 0], state[i, 1], state[i, 2]
        a0, a1, a2 = state[i, 3], state[i, 4], state[i, 5]
        x0, x1, x2 = pos[i, 0], pos[i, 1], pos[i, 2]
        for _ in range(m):
            t0 = (g_h * c0 + b0 - v0) * itau_h + kd_h * w0
            t1 = (g_h * c1 + b1 - v1) * itau_h + kd_h * w1
            t2 = (g_v * c2 + b2 - v2) * itau_v + kd_v * w2
            sat = False
            tn = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
            if tn > a_max:
                s = a_max / tn
                t0, t1, t2 = t0 * s, t1 * s, t2 * s
                sat = True
            # Exact for a target held over the sub-step: a relaxes exponentially, and
            # v gains the mean of a over the sub-step. Both mix a and the target per axis
            # (different weights horizontally and vertically), so are re-bounded.
            m0 = t0 + (a0 - t0) * mu_h
            m1 = t1 + (a1 - t1) * mu_h
            m2 = t2 + (a2 - t2) * mu_v
            mn = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
            if mn > a_max:
                s = a_max / mn
                m0, m1, m2 = m0 * s, m1 * s, m2 * s
                sat = True
            a0 += al_h * (t0 - a0)
            a1 += al_h * (t1 - a1)
            a2 += al_v * (t2 - a2)
            an = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
            if an > a_max:
                s = a_max / an
                a0, a1, a2 = a0 * s, a1 * s, a2 * s
            n0, n1, n2 = v0 + m0 * h, v1 + m1 * h, v2 + m2 * h
            vn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            if vn > v_max:
                s = v_max / vn
                n0, n1, n2 = n0 * s, n1 * s, n2 * s
                sat = True
            if not sat:
                b0 += ki_h * (c0 - v0)
                b1 += ki_h * (c1 - v1)
                b2 += ki_v * (c2 - v2)
            x0 += 0.5 * (v0 + n0) * h
            x1 += 0.5 * (v1 + n1) * h
            x2 += 0.5 * (v2 + n2) * h
            v0, v1, v2 = n0, n1, n2
        pos[i, 0], pos[i, 1], pos[i, 2] = x0, x1, x2
        vel[i, 0], vel[i, 1], vel[i, 2] = v0, v1, v2
        state[i, 0], state[i, 1], state[i, 2] = b0, b1, b2
        state[i, 3], state[i, 4], state[i, 5] = a0, a1, a2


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
    state: (n, N_STATE). Commands and wind may be (3,) when n == 1 or (n, 3).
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
        speed = np.linalg.norm(self.vel, axis=1)
        if np.any(speed > self.params.v_max):
            raise ValueError(f"reset speed {speed.max():.3g} m/s exceeds v_max")
        vehicle_init_state(self.vel, self.state, self._p)

    def step(self, cmd, dt: float, wind=None) -> None:
        """Advance by dt (s) under velocity command cmd (m/s) and optional wind (m/s)."""
        w = self._zero_wind if wind is None else self._as_n3(wind, "wind")
        vehicle_step(self.pos, self.vel, self.state, self._as_n3(cmd, "cmd"), w, float(dt), self._p)

    @property
    def acc(self) -> np.ndarray:
        """Current acceleration (n, 3), m/s^2."""
        return self.state[:, 3:6].copy()


# ------------------------------------------------------------------------ calibration


def load_log(csv_path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a PX4 velocity-step log (t_s, cmd_vn..vd, vn..vd, ...) as (t, cmd, vel),
    with cmd and vel converted from NED to the model's ENU axes (e, n, -d)."""
    d = np.genfromtxt(csv_path, delimiter=",", names=True)
    cmd = np.column_stack([d["cmd_ve"], d["cmd_vn"], -d["cmd_vd"]])
    vel = np.column_stack([d["ve"], d["vn"], -d["vd"]])
    return np.asarray(d["t_s"], dtype=np.float64), cmd, vel


@njit(cache=True)
def _replay(t, cmd, vel0, p):
    n = t.shape[0]
    out = np.empty((n, 3))
    pos = np.zeros((1, 3))
    vel = vel0.reshape(1, 3).copy()
    state = np.zeros((1, N_STATE))
    vehicle_init_state(vel, state, p)
    wind = np.zeros((1, 3))
    c = np.empty((1, 3))
    out[0] = vel[0]
    for k in range(1, n):
        c[0] = cmd[k - 1]  # zero-order hold of the logged setpoint
        vehicle_step(pos, vel, state, c, wind, t[k] - t[k - 1], p)
        out[k] = vel[0]
    return out


def replay(params: VehicleParams, t, cmd, vel0=None) -> np.ndarray:
    """Velocities (len(t), 3) of one model vehicle flown by the logged commands
    (held between samples), starting in steady flight at vel0 (default rest)."""
    v0 = np.zeros(3) if vel0 is None else np.asarray(vel0, dtype=np.float64)
    return _replay(
        np.asarray(t, dtype=np.float64), np.ascontiguousarray(cmd, np.float64), v0, params.packed()
    )


def _fit_group(t, cmd, vel, p, idx, axes, starts):
    """Fit p[idx] (tau, deficit, 1/t_int, lag of one axis group, optionally a_max) to the
    logged velocity on `axes`; best of several starts (the vertical leg is short and its
    cost has two shallow basins). Returns the updated packed params."""
    from scipy.optimize import least_squares

    lo = np.array([0.02, 0.0, 0.0, 0.005, 1.0])[: len(idx)]
    hi = np.array([5.0, 0.9, 5.0, 1.0, 30.0])[: len(idx)]

    def packed(x):
        q = p.copy()
        q[idx] = x
        q[idx[2]] = 1.0 / x[2] if x[2] > 1e-9 else np.inf
        return q

    def residual(x):
        return (_replay(t, cmd, vel[0], packed(x))[:, axes] - vel[:, axes]).ravel()

    best = None
    for x0 in starts:
        r = least_squares(residual, np.asarray(x0, float), bounds=(lo, hi), x_scale="jac")
        if best is None or r.cost < best.cost:
            best = r
    return packed(best.x)


def fit(csv_path, base: VehicleParams | None = None) -> VehicleParams:
    """Least-squares fit of the response constants to a PX4 velocity-step log.

    Replays the logged commands (from the first logged velocity) and matches the logged
    velocities: the vertical constants on the vertical axis, then the horizontal ones
    and a_max on the two horizontal axes (the model decouples the groups while a_max
    does not bind). t_int is fitted as its inverse, so "no integrator" (inf) is reachable. a_max
    is started where it binds (a_max above the log's peak has no gradient); v_max,
    which the log does not reach, is kept from `base`.
    """
    base = base if base is not None else VehicleParams()
    t, cmd, vel = load_log(csv_path)
    p = base.packed()
    hor = [P_TAU_H, P_DEF_H, P_TINT_H, P_LAG_H, P_A_MAX]
    ver = [P_TAU_V, P_DEF_V, P_TINT_V, P_LAG_V]
    starts = ([0.3, 0.02, 0.1, 0.05], [0.3, 0.3, 1.0, 0.05])
    p = _fit_group(t, cmd, vel, p, ver, [2], starts)
    p = _fit_group(t, cmd, vel, p, hor, [0, 1], [[0.5, 0.3, 0.1, 0.15, 5.0]])
    return VehicleParams.from_packed(p)
