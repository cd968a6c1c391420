"""Velocity commands of the simulated PX4's automatic modes (world ENU, m/s).

Hold, takeoff, land and return are small position controllers whose output, a velocity
command, goes into the same calibrated response (`mission.vehicle`) as an offboard
velocity setpoint does. Gains and limits are PX4's parameters of the same name.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["limit_velocity", "track", "land_speed"]


def limit_velocity(v, xy_max: float, up_max: float, down_max: float) -> np.ndarray:
    """v with its horizontal norm <= xy_max and its vertical part in [-down_max, up_max]."""
    out = np.array(v, dtype=np.float64)
    h = math.hypot(out[0], out[1])
    if h > xy_max > 0.0:
        out[:2] *= xy_max / h
    elif xy_max <= 0.0:
        out[:2] = 0.0
    out[2] = min(max(out[2], -down_max), up_max)
    return out


def track(pos, target, params, feedforward=None, xy_max: float | None = None) -> np.ndarray:
    """P position control to `target` (MPC_XY_P, MPC_Z_P) plus an optional feedforward
    velocity, within the horizontal limit (default MPC_XY_CRUISE) and MPC_Z_VEL_MAX_*."""
    err = np.asarray(target, dtype=np.float64) - pos
    v = np.array([params["MPC_XY_P"] * err[0], params["MPC_XY_P"] * err[1],
                  params["MPC_Z_P"] * err[2]])
    if feedforward is not None:
        v += feedforward
    lim = params["MPC_XY_CRUISE"] if xy_max is None else xy_max
    return limit_velocity(v, lim, params["MPC_Z_VEL_MAX_UP"], params["MPC_Z_VEL_MAX_DN"])


def land_speed(height: float, params) -> float:
    """Descent speed of PX4's land: MPC_Z_VEL_MAX_DN high up, MPC_LAND_SPEED below
    MPC_LAND_ALT2 (m above ground)."""
    if height > params["MPC_LAND_ALT2"]:
        return max(params["MPC_Z_VEL_MAX_DN"], params["MPC_LAND_SPEED"])
    return params["MPC_LAND_SPEED"]
