"""The vehicle model (mission.vehicle) against recorded flights: open-loop replay of the
commands a vehicle was sent, and least-squares fits of the model's constants to the
velocities it flew (benchmarks/fit_vehicle.py on PX4 SIH, `swarmcap fit` on any
recording).

A replay starts in steady flight at the first measured velocity; a warm-up can hold the
model's velocity to the measurements first, while an observer corrects PX4's slow
integrator (which forcing the velocity alone leaves at its initial error), so a window
cut from a closed-loop flight starts from the flight's state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
from numba import njit

from mission.vehicle import (
    N_STATE,
    P_DELAY_H,
    P_DELAY_V,
    RING,
    S_I,
    S_NW,
    S_RH,
    S_RING,
    S_RV,
    VehicleParams,
    vehicle_init_state,
    vehicle_step,
)

__all__ = ["FIT_BOUNDS", "FIT_HORIZONTAL", "FIT_VERTICAL", "GroupFit", "Window", "fit",
           "fit_group", "load_log", "replay", "replay_window", "window_errors"]

WARM_GAIN = 0.05  # replay warm-up: integrator correction per unit innovation rate


@njit(cache=True)
def _replay(tg, cg, vel0, hist_t, hist_c, p, meas, kforce):
    """Velocities at the grid times tg (n,) of one vehicle flown by cg (n, 3) (cg[k] held
    over [tg[k], tg[k+1]]), from steady flight at vel0 at tg[0]. hist_t, hist_c: commands
    sent before tg[0] (ascending; may be empty), written into the delay line (the first
    one counts as active since ever). Warm-up: for k < kforce the velocity is set to
    meas[k] where that is finite (the model's other states run on)."""
    n = tg.shape[0]
    out = np.empty((n, 3))
    pos = np.zeros((1, 3))
    vel = vel0.reshape(1, 3).copy()
    state = np.zeros((1, N_STATE))
    vehicle_init_state(vel, state, p)
    wind = np.zeros((1, 3))
    nw = 1
    start = max(0, hist_t.shape[0] - (RING - 2))
    if hist_t.shape[0] > 0:
        for k in range(3):
            state[0, S_RING + 1 + k] = hist_c[start, k]
    for j in range(start + 1, hist_t.shape[0]):
        slot = S_RING + 4 * (nw % RING)
        state[0, slot] = hist_t[j] - tg[0]
        for k in range(3):
            state[0, slot + 1 + k] = hist_c[j, k]
        nw += 1
    state[0, S_NW] = nw
    for which in (S_RH, S_RV):
        d = p[P_DELAY_H] if which == S_RH else p[P_DELAY_V]
        r = 0
        while r + 1 < nw and state[0, S_RING + 4 * ((r + 1) % RING)] <= -d:
            r += 1
        state[0, which] = r
    c = np.empty((1, 3))
    out[0] = vel[0]
    for k in range(1, n):
        c[0] = cg[k - 1]
        vehicle_step(pos, vel, state, c, wind, tg[k] - tg[k - 1], p)
        if k < kforce and not math.isnan(meas[k, 0]):
            # Warm-up observer: the integrator (unmeasured, and slow: forcing the
            # velocity alone would keep its initial error) learns from the innovation.
            h = tg[k] - tg[k - 1]
            if h > 0.0:
                for a in range(3):
                    state[0, S_I + a] += WARM_GAIN * (meas[k, a] - vel[0, a]) / h
            vel[0] = meas[k]
        out[k] = vel[0]
    return out


def replay(params: VehicleParams, t_cmd, cmd, t_out=None, vel0=None, history: bool = True,
           v_meas=None, t_force: float = -math.inf) -> np.ndarray:
    """Model velocities (len(t_out), 3) at the times t_out (ascending; default t_cmd) of
    one vehicle flown by the commands cmd (K, 3) sent at t_cmd (each held until the
    next), from steady flight at vel0 (default: rest) at t_out[0]. With `history`, the
    commands sent before t_out[0] are already in the delay line. Warm-up: at output
    times before t_force the velocity is set to v_meas (len(t_out), 3), so the model's
    unmeasured states (integrator, attitude) settle on the flight's."""
    t_cmd = np.asarray(t_cmd, np.float64)
    cmd = np.asarray(cmd, np.float64)
    t_out = t_cmd if t_out is None else np.asarray(t_out, np.float64)
    v0 = np.zeros(3) if vel0 is None else np.asarray(vel0, np.float64)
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
    sel = t_cmd < t0
    if history and sel.any():
        ht, hc = t_cmd[sel], cmd[sel]
    else:
        ht, hc = np.zeros(0), np.zeros((0, 3))
    v = _replay(tg, np.ascontiguousarray(cg), v0, np.ascontiguousarray(ht),
                np.ascontiguousarray(hc), params.packed(), meas, kforce)
    return v[where]


@dataclass
class Window:
    """A stretch of flight for open-loop replay: the commands sent (t_cmd ascending, s;
    those before t_out[0] are the delay line's history) and the velocities measured at
    t_out. The replay starts in steady flight at vel[0]; with n_warm > 0 the first n_warm
    samples are a warm-up (velocity set to the measurement) and are not scored."""

    t_cmd: np.ndarray  # (K,)
    cmd: np.ndarray  # (K, 3)
    t_out: np.ndarray  # (S,)
    vel: np.ndarray  # (S, 3)
    axes: tuple[int, ...] = (0, 1, 2)  # the axes it scores (e.g. the commanded ones)
    label: str = ""
    n_warm: int = 0


def replay_window(params: VehicleParams, w: Window) -> np.ndarray:
    """The model's velocities at the window's scored samples (after the warm-up)."""
    tf = w.t_out[w.n_warm] if w.n_warm else -math.inf
    v = replay(params, w.t_cmd, w.cmd, w.t_out, w.vel[0], v_meas=w.vel, t_force=tf)
    return v[w.n_warm:]


def window_errors(params: VehicleParams, windows, axes=None) -> np.ndarray:
    """Model minus measured velocity (M, 3) over the windows' scored samples, with the
    axes a window does not score (or not in `axes`) set to NaN."""
    out = []
    for w in windows:
        e = replay_window(params, w) - w.vel[w.n_warm:]
        keep = np.zeros(3, bool)
        keep[list(w.axes if axes is None else axes)] = True
        e[:, ~keep] = np.nan
        out.append(e)
    return np.concatenate(out) if out else np.zeros((0, 3))


# What `fit` adjusts by default: the constants the data identify (PX4's PID gains and
# limits stay at PX4's defaults: freeing them gains 6 % and makes them unidentifiable).
FIT_HORIZONTAL = ("drag_h", "att_p", "att_tau", "delay_h")
FIT_VERTICAL = ("ki_v", "lag_v", "delay_v")
FIT_BOUNDS = {
    "kp_h": (0.3, 6.0), "ki_h": (0.0, 3.0), "kd_h": (0.0, 1.5), "drag_h": (0.0, 3.0),
    "att_p": (0.5, 40.0), "att_tau": (0.005, 0.5), "delay_h": (0.0, 0.45),
    "a_h_max": (1.0, 20.0), "kp_v": (0.3, 12.0), "ki_v": (0.0, 12.0), "kd_v": (0.0, 1.5),
    "drag_v": (0.0, 4.0), "lag_v": (0.005, 0.5), "delay_v": (0.0, 0.3), "gain": (0.2, 3.0),
}


@dataclass
class GroupFit:
    """The result of `fit_group`: the parameters, the RMS error before and after on the
    group's axes, and which fields the data did not move (flat cost: not identified)."""

    params: VehicleParams
    free: tuple[str, ...]
    axes: tuple[int, ...]
    rms_before: float
    rms_after: float
    samples: int
    unidentified: tuple[str, ...] = field(default_factory=tuple)


def fit_group(windows, base: VehicleParams, free, axes, stride: int = 1) -> GroupFit:
    """Least-squares fit of the fields `free` of `base` to the windows' velocities on
    `axes` (open-loop replays; every `stride`-th sample)."""
    from scipy.optimize import least_squares

    names = [f.name for f in fields(VehicleParams)]
    ix = [names.index(f) for f in free]
    lo = np.array([FIT_BOUNDS[f][0] for f in free])
    hi = np.array([FIT_BOUNDS[f][1] for f in free])
    p0 = base.packed()

    def params(x) -> VehicleParams:
        q = p0.copy()
        q[ix] = x
        return VehicleParams.from_packed(q)

    def residual(x) -> np.ndarray:
        p = params(x)
        out = [(replay_window(p, w) - w.vel[w.n_warm:])[::stride, list(axes)]
               for w in windows]
        return np.concatenate([e.ravel() for e in out])

    r0 = residual(p0[ix])
    x0 = np.clip(p0[ix], lo + 1e-9, hi - 1e-9)
    res = least_squares(residual, x0, bounds=(lo, hi), x_scale="jac", diff_step=1e-4)
    flat = tuple(f for f, col in zip(free, res.jac.T, strict=True)
                 if not np.any(np.abs(col) > 1e-9))
    x = res.x.copy()
    for f in flat:  # no gradient: keep the base value, not the start's clip
        x[free.index(f)] = p0[names.index(f)]
    out = params(x)
    rms = lambda e: float(np.sqrt(np.mean(e * e))) if len(e) else math.nan  # noqa: E731
    return GroupFit(out, tuple(free), tuple(axes), rms(r0), rms(residual(x)),
                    len(res.fun), flat)


def fit(windows, base: VehicleParams | None = None, horizontal=FIT_HORIZONTAL,
        vertical=FIT_VERTICAL, stride: int = 1) -> tuple[VehicleParams, list[GroupFit]]:
    """Fit the model to open-loop windows: the horizontal constants on axes 0 and 1, then
    the vertical ones on axis 2 (the model decouples the two groups). Returns the fitted
    parameters and each group's GroupFit."""
    base = base if base is not None else VehicleParams()
    groups = []
    p = base
    for free, axes in ((tuple(horizontal), (0, 1)), (tuple(vertical), (2,))):
        if not free:
            continue
        g = fit_group(windows, p, free, axes, stride)
        p = g.params
        groups.append(g)
    return p, groups


def load_log(csv_path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a PX4 velocity-step log (t_s, cmd_vn..vd, vn..vd, ...) as (t, cmd, vel),
    with cmd and vel converted from NED to the model's ENU axes (e, n, -d)."""
    d = np.genfromtxt(csv_path, delimiter=",", names=True)
    cmd = np.column_stack([d["cmd_ve"], d["cmd_vn"], -d["cmd_vd"]])
    vel = np.column_stack([d["ve"], d["vn"], -d["vd"]])
    return np.asarray(d["t_s"], dtype=np.float64), cmd, vel
