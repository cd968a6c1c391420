"""Geofence: keep velocity commands inside the arena box with room to brake.

A command component v towards a wall is limited so that the vehicle's stopping distance,
v tau (its response lag) + v^2 / (2 a) (braking), fits in the room left to the held edge
`margin` inside the box; a vehicle that would leave the box stops there instead.
`hold_safe_clamp` bounds a command by what PX4 does with it when the link is lost.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def stopping_speed(room, a_max, tau):
    """Largest speed whose stopping distance v tau + v^2 / (2 a_max) is within room."""
    if room <= 0:
        return 0.0
    return a_max * (math.sqrt(tau * tau + 2 * room / a_max) - tau)


@njit(cache=True)
def fence_clamp(x, v, lo, hi, margin, a_max, tau):
    """Clamp velocity command v (3,) in place for a vehicle at x; True if it changed."""
    changed = False
    for a in range(3):
        room_hi = hi[a] - margin - x[a]
        room_lo = x[a] - (lo[a] + margin)
        if v[a] > 0:
            lim = stopping_speed(room_hi, a_max, tau)
            if v[a] > lim:
                v[a] = lim
                changed = True
        elif v[a] < 0:
            lim = stopping_speed(room_lo, a_max, tau)
            if -v[a] > lim:
                v[a] = -lim
                changed = True
        # Outside the held box: come back in gently.
        if room_hi < 0 and v[a] > room_hi:
            v[a] = max(room_hi, -1.0)
            changed = True
        elif room_lo < 0 and v[a] < -room_lo:
            v[a] = min(-room_lo, 1.0)
            changed = True
    return changed


# A command PX4 may be left holding: with the link lost (or the ground station killed)
# PX4 flies the last setpoint for COM_OF_LOSS_T (PX4's default 1 s, which --set-params
# keeps), then its Land mode brakes at ~1.4 m/s^2 (measured on PX4 SIH: a 5 m/s tracker
# command 4.6 m from the held edge took a vehicle 2.1 m past the fence's outer margin).
LINK_LOSS_HOLD = 1.0  # s
LINK_LOSS_DECEL = 1.4  # m/s^2


@njit(cache=True)
def hold_safe_clamp(x, v, lo, hi, margin):
    """Clamp v's horizontal components so that PX4 holding it through a link loss
    (LINK_LOSS_HOLD s, then braking at LINK_LOSS_DECEL) stops inside the box grown by
    `margin` (2 margin beyond the held edge); True if it changed. (Vertically Land goes
    down and brakes harder: fence_clamp's bound holds there.)"""
    changed = False
    for a in range(2):
        if v[a] > 0:
            lim = stopping_speed(hi[a] + margin - x[a], LINK_LOSS_DECEL, LINK_LOSS_HOLD)
            if v[a] > lim:
                v[a] = lim
                changed = True
        elif v[a] < 0:
            lim = stopping_speed(x[a] - (lo[a] - margin), LINK_LOSS_DECEL, LINK_LOSS_HOLD)
            if -v[a] > lim:
                v[a] = -lim
                changed = True
    return changed


@njit(cache=True)
def target_box(kp):
    """The box a target we fly keeps to: the arena shrunk so that a ring around it (r_l +
    r_x wide, r_x tall) still fits inside the held geofence. Returns (lo, hi)."""
    ih = kp.r_l + kp.r_x + kp.fence_margin
    iv = kp.r_x + kp.fence_margin
    lo = np.array([kp.lo_x + ih, kp.lo_y + ih, kp.lo_z + iv])
    hi = np.array([kp.hi_x - ih, kp.hi_y - ih, kp.hi_z - iv])
    for a in range(3):
        if lo[a] > hi[a]:
            lo[a] = hi[a] = 0.5 * (lo[a] + hi[a])
    return lo, hi


@njit(cache=True)
def inside(x, lo, hi):
    """True if x (3,) is inside the box."""
    for a in range(3):
        if x[a] < lo[a] or x[a] > hi[a]:
            return False
    return True
