"""The vehicle model before issue 15 (mission/vehicle.py at commit ef4f519), frozen for
the comparison in benchmarks/fit_vehicle.py: PX4's velocity response as a fast lag with
a steady deficit, a slow integrator tail and an attitude lag, no transport delay, fitted
to the PX4 SIH velocity-step log (tests/data/px4-sih-velocity-steps.csv).

    a_target = ((1 - d) c + b - v) / tau + (d / tau) w,   a' = (a_target - a) / lag,
    v' = a,   b' = (c - v) / t_int;   |c|, |v| <= v_max, |a| <= a_max (3D norms)
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass

import numpy as np
from numba import njit

# Packed parameter layout (VehicleParamsV1.packed()), read by the njit kernels.
P_TAU_H, P_DEF_H, P_TINT_H, P_LAG_H = 0, 1, 2, 3
P_TAU_V, P_DEF_V, P_TINT_V, P_LAG_V = 4, 5, 6, 7
P_A_MAX, P_V_MAX = 8, 9

# State per vehicle: [b_x, b_y, b_z, a_x, a_y, a_z] (integrator m/s, acceleration m/s^2).
N_STATE = 6

# Sub-step length as a fraction of the fastest time constant: keeps the semi-implicit
# update within 1 % of a step's size of a fine-step solution on the fitted parameters.
SUBSTEP_FRACTION = 0.25


@dataclass(frozen=True)
class VehicleParamsV1:
    """Constants of the old response (its fit to the step log); times s, m/s^2, m/s."""

    tau_h: float = 0.548  # horizontal fast time constant
    deficit_h: float = 0.310  # horizontal steady deficit
    t_int_h: float = 10.0  # horizontal tail (integration) time
    lag_h: float = 0.185  # horizontal attitude lag
    tau_v: float = 0.282
    deficit_v: float = 0.0
    t_int_v: float = 10.1
    lag_v: float = 0.0392
    a_max: float = 4.73  # 3D acceleration bound
    v_max: float = 12.0  # 3D speed bound

    def packed(self) -> np.ndarray:
        """The constants as a float64 array in the P_* layout, for the njit kernels."""
        return np.array(astuple(self), dtype=np.float64)

    @classmethod
    def from_packed(cls, p: np.ndarray) -> VehicleParamsV1:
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
    p: VehicleParamsV1.packed(). Sub-steps so that no sub-step exceeds SUBSTEP_FRACTION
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
def _replay(tg, cg, vel0, p, meas, kforce):
    """Velocities at the grid times tg of one vehicle flown by cg (cg[k] held over
    [tg[k], tg[k+1]]) from steady flight at vel0; for k < kforce the velocity is set to
    meas[k] where finite (the warm-up of mission.vehicle_fit.replay)."""
    n = tg.shape[0]
    out = np.empty((n, 3))
    pos = np.zeros((1, 3))
    vel = vel0.reshape(1, 3).copy()
    state = np.zeros((1, N_STATE))
    vehicle_init_state(vel, state, p)
    wind = np.zeros((1, 3))
    c = np.empty((1, 3))
    out[0] = vel[0]
    for k in range(1, n):
        c[0] = cg[k - 1]
        vehicle_step(pos, vel, state, c, wind, tg[k] - tg[k - 1], p)
        if k < kforce and not math.isnan(meas[k, 0]):
            vel[0] = meas[k]
        out[k] = vel[0]
    return out


def replay(params: VehicleParamsV1, t_cmd, cmd, t_out, vel0, v_meas=None,
           t_force: float = -math.inf) -> np.ndarray:
    """As mission.vehicle_fit.replay for the old model (which has no delay line)."""
    t_cmd = np.asarray(t_cmd, float)
    cmd = np.asarray(cmd, float)
    t_out = np.asarray(t_out, float)
    t0 = t_out[0]
    tg = np.unique(np.round(np.concatenate([t_cmd[t_cmd >= t0], t_out]), 6))
    idx = np.searchsorted(t_cmd, tg, side="right") - 1
    cg = cmd[np.clip(idx, 0, None)].copy()
    cg[idx < 0] = cmd[0]
    where = np.searchsorted(tg, np.round(t_out, 6))
    meas = np.full((len(tg), 3), np.nan)
    if v_meas is not None:
        meas[where] = v_meas
    kforce = int(np.searchsorted(tg, t_force))
    return _replay(tg, np.ascontiguousarray(cg), np.asarray(vel0, float), params.packed(),
                   meas, kforce)[where]


def replay_window(params: VehicleParamsV1, w) -> np.ndarray:
    """The old model's velocities at a mission.vehicle_fit.Window's scored samples."""
    tf = w.t_out[w.n_warm] if w.n_warm else -math.inf
    return replay(params, w.t_cmd, w.cmd, w.t_out, w.vel[0], w.vel, tf)[w.n_warm:]
