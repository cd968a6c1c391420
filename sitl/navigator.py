"""Velocity commands of the simulated PX4's automatic modes (world ENU, m/s).

Hold, takeoff, land and return are small position controllers whose output, a velocity
command, goes into the same calibrated response (`mission.vehicle`) as an offboard
velocity setpoint does (`Navigator`). Gains and limits are PX4's parameters of the same
name.
"""

from __future__ import annotations

import math

import numpy as np

from mission.frames import ned_to_enu
from sitl.modes import Mode

__all__ = ["Navigator", "land_speed", "limit_velocity", "track"]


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


class Navigator:
    """The automatic modes of one autopilot: the velocity command of its navigation
    state (Hold, Takeoff, Land, Return in its phases climb / return / descend / land, and
    Offboard's setpoints), re-entered whenever the state changes."""

    def __init__(self, ap) -> None:
        self.ap = ap
        self.target = np.array(ap.spawn, float)  # hold / takeoff / land / return position
        self.rtl_phase = ""
        self.nav = None

    def reset(self) -> None:
        """Enter the current state afresh at the next command (a mode change, arming)."""
        self.nav = None

    def take_off_to(self, target) -> None:
        self.target = np.asarray(target, float)
        self.nav = Mode.TAKEOFF

    def enter(self, nav) -> None:
        """Initialise the navigator for a newly active navigation state."""
        ap = self.ap
        self.nav = nav
        pos = ap.nav_position
        if nav is Mode.HOLD or nav is Mode.LAND:
            self.target = pos.copy()
        elif nav is Mode.RTL:
            climb_to = ap.home[2] + ap.params["RTL_RETURN_ALT"]
            self.target = np.array([pos[0], pos[1], max(pos[2], climb_to)])
            self.rtl_phase = "climb"
        elif nav is Mode.TAKEOFF:  # entered by a mode change: PX4's default altitude
            self.target = np.array([pos[0], pos[1],
                                     ap.nav_ground(pos) + ap.params["MIS_TAKEOFF_ALT"]])

    def command(self) -> np.ndarray:
        """The velocity command (world ENU) of the active navigation state."""
        ap = self.ap
        nav = ap.nav_mode
        if nav is not self.nav:
            self.enter(nav)
        p, pos = ap.params, ap.nav_position
        if nav is Mode.OFFBOARD:
            return self.offboard_command()
        if nav is Mode.TAKEOFF:
            v = track(pos, self.target, p)
            v[2] = min(v[2], p["MPC_TKO_SPEED"])
            if abs(self.target[2] - pos[2]) < 0.1:
                ap.user_mode = ap.after_disarm = Mode.HOLD  # PX4 loiters once there
                self.enter(Mode.HOLD)
            return v
        if nav is Mode.LAND or (nav is Mode.RTL and self.rtl_phase == "land"):
            # Descend without a position: level, no horizontal control.
            v = track(pos, self.target, p) if ap.position_ok else np.zeros(3)
            v[2] = -land_speed(pos[2] - ap.nav_ground(pos), p)
            return v
        if nav is Mode.RTL:
            if self.rtl_phase == "climb" and abs(self.target[2] - pos[2]) < 0.2:
                self.rtl_phase = "return"
                self.target = np.array([ap.home[0], ap.home[1], self.target[2]])
            if (self.rtl_phase == "return"
                    and math.hypot(*(self.target[:2] - pos[:2])) < 0.3):
                self.rtl_phase = "descend"
                self.target[2] = min(self.target[2], ap.home[2] + p["RTL_DESCEND_ALT"])
            if self.rtl_phase == "descend" and abs(self.target[2] - pos[2]) < 0.2:
                self.rtl_phase = "land"
            return track(pos, self.target, p)
        return track(pos, self.target, p)  # HOLD (and any state that holds)

    def offboard_command(self) -> np.ndarray:
        ap = self.ap
        sp, p = ap.setpoint, ap.params
        if sp is None:
            return np.zeros(3)
        v = np.zeros(3)
        if sp.velocity is not None:
            vel = np.asarray(sp.velocity, dtype=np.float64)
            if sp.body:  # forward-right-down at the current heading
                c, s = math.cos(ap.yaw), math.sin(ap.yaw)
                vel = np.array([c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2]])
            v = ned_to_enu(vel)
        if sp.position is not None:
            target = ap.spawn + ned_to_enu(sp.position)
            v = track(ap.nav_position, target, p, feedforward=v,
                      xy_max=p["MPC_XY_VEL_MAX"])
        return limit_velocity(v, p["MPC_XY_VEL_MAX"], p["MPC_Z_VEL_MAX_UP"],
                              p["MPC_Z_VEL_MAX_DN"])
