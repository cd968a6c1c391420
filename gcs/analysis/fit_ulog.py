"""Fit windows from a PX4 ULog: the vehicle model from PX4's own setpoints and velocities
(`swarmcap fit LOG.ulg`), with no link in between, from any PX4 flight flown in Offboard on
velocity or position setpoints.

The command is the velocity setpoint as PX4 had it: `trajectory_setpoint` (5 Hz in PX4's
default logging profile) and `vehicle_local_position_setpoint` (10 Hz; the same values in
Offboard velocity control), merged and held between samples; the measurement is
`vehicle_local_position`'s velocity (full rate on SITL, 10 Hz on a vehicle's default
profile), thinned to 50 Hz. Both on PX4's clock, NED turned to the model's ENU. Windows
are cut as from a recording (gcs.analysis.fit.recording_windows): only where PX4 flew
Offboard, armed, in the air. A setpoint with no velocity (NaN: a position setpoint) is
left out, so position-only flights give no window: the model needs velocity commands.
"""

from __future__ import annotations

import numpy as np

from gcs.log.ulog import Px4Log, state_at
from mission.frames import ned_to_enu
from mission.vehicle_fit import Window

__all__ = ["MEASURE_HZ", "ulog_windows"]

MEASURE_HZ = 50.0


def _offboard_flying(log: Px4Log, t: np.ndarray) -> np.ndarray:
    """Samples where PX4 flew Offboard, armed and not landed."""
    offboard = np.zeros(len(t), bool)
    for (t0, m), nxt in zip(log.modes, [*log.modes[1:], (np.inf, "")], strict=True):
        if m == "OFFBOARD":
            offboard |= (t >= t0) & (t < nxt[0])
    return offboard & state_at(log.armed, t, False) & ~state_at(log.landed, t, True)


def ulog_windows(log: Px4Log, window: float = 3.0, hop: float = 1.5, warm: float = 3.0
                 ) -> list[Window]:
    """Open-loop replay windows of one ULog's Offboard flight (see the module)."""
    t_cmd = np.concatenate([log.setpoint_t, log.lpsp_t])
    cmd = np.concatenate([log.setpoint_vel, log.lpsp_vel]) if len(t_cmd) else np.zeros((0, 3))
    ok = np.isfinite(cmd).all(axis=1)
    t_cmd, cmd = t_cmd[ok], cmd[ok]
    order = np.argsort(t_cmd, kind="stable")
    t_cmd, cmd = t_cmd[order], ned_to_enu(cmd[order])
    if len(log.est_t) < 2 or len(t_cmd) < 2:
        return []
    step = max(1, int(round(1.0 / (MEASURE_HZ * float(np.median(np.diff(log.est_t)))))))
    tm = log.est_t[::step]
    vel = ned_to_enu(log.est_vel[::step])
    good = np.isfinite(vel).all(axis=1)
    tm, vel = tm[good], vel[good]
    flying = _offboard_flying(log, tm)
    out: list[Window] = []
    idx = np.flatnonzero(flying)
    if len(idx) < 2:
        return out
    every = float(np.median(np.diff(tm)))
    gaps = np.flatnonzero(np.diff(tm[idx]) > 5 * every)
    for a, b in zip(np.concatenate([[0], gaps + 1]), np.concatenate([gaps, [len(idx) - 1]]),
                    strict=True):
        lo, hi = tm[idx[a]] + 1.0 + warm, tm[idx[b]]
        s = lo
        while s + window <= hi:
            sel = (tm >= s - warm) & (tm <= s + window)
            n_warm = int(np.sum((tm >= s - warm) & (tm < s)))
            use = (t_cmd >= tm[sel][0] - 1.0) & (t_cmd < tm[sel][-1])
            if use.sum() >= 2 and sel.sum() - n_warm > 0.5 * window / every:
                out.append(Window(t_cmd[use], cmd[use], tm[sel], vel[sel], (0, 1, 2),
                                  f"{log.path.stem}@{s:.1f}", n_warm))
            s += hop
    return out
