"""Target strategies: how a target we simulate or fly moves.

All return a velocity command bounded by the target's own v_max and kept inside
`geofence.target_box` (the arena less room for a ring around it), braking in time.
Strategies, by name (and kernel code):
- `game` (0): its pairwise equilibrium strategy against the nearest capture UAV (SPEC.md
  section 1), command = v + a_e * accel_time with its own accel_time and a_e within its
  own a_max (the pursuers' method does not change how it flies);
- `flee` (1): full speed away from the capture UAVs, weighted by inverse square distance;
- `straight` (2): constant heading at full speed, reflected off the arena walls;
- `random` (3): full speed with a random-walk heading (turn_rate_std rad/sqrt(s));
- `scripted` (4): through `waypoints` in a loop at full speed;
- `still` (5): hover.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mission.declare import kernel_type, kernel_values
from mission.game import riccati_batch
from mission.geofence import fence_clamp, target_box
from mission.params import TargetParams
from mission.pipeline import sat3

GAME, FLEE, STRAIGHT, RANDOM, SCRIPTED, STILL = range(6)


TargetKernel = kernel_type(TargetParams(), "TargetKernel", __name__)


def target_kernel(target: TargetParams):
    """`TargetParams` -> the flat TargetKernel tuple (v_max, a_max, strategy index, ...)."""
    return kernel_values(target, TargetKernel)


def waypoint_array(target) -> np.ndarray:
    """The scripted waypoints as an (W, 3) array (W >= 1, zeros when unused)."""
    if len(target.waypoints) == 0:
        return np.zeros((1, 3))
    return np.asarray(target.waypoints, float).reshape(-1, 3)


def slew_limited(prev, cmd, step):
    """cmd (3,) moved at most `step` (m/s) from prev (None: taken as it is): a target we
    fly on a vehicle agiler than its own a_max (a PX4 vehicle takes a new velocity at its
    tilt limit, 6.5 m/s^2 fitted) turns its command at a_max dt per tick instead."""
    if prev is None:
        return cmd
    d = cmd - prev
    n = float(np.linalg.norm(d))
    return cmd if n <= step else prev + d * (step / n)


@njit(cache=True)
def initial_state(tk):
    """The strategy's state [heading, waypoint index] at the start (tk: TargetKernel)."""
    return np.array([tk.heading, 0.0])


@njit(cache=True)
def evader_command(kp, tk, tpos, tvel, pos, vel, active, waypoints, state, out):
    """The target's velocity command into out (3,); state (2,) evolves in place."""
    out[:] = 0.0
    s = tk.strategy
    nearest = -1
    best = math.inf
    for j in range(pos.shape[0]):
        if active[j]:
            d = (pos[j, 0] - tpos[0]) ** 2 + (pos[j, 1] - tpos[1]) ** 2
            d += (pos[j, 2] - tpos[2]) ** 2
            if d < best:
                best = d
                nearest = j
    if s == GAME and nearest >= 0:
        d0 = np.empty((1, 3))
        w0 = np.empty((1, 3))
        for a in range(3):
            d0[0, a] = tpos[a] - pos[nearest, a]
            w0[0, a] = tvel[a] - vel[nearest, a]
        a_p = np.empty((1, 3))
        a_e = np.empty((1, 3))
        pred = np.empty((1, 3))
        shift = np.empty((1, 3))
        riccati_batch(d0, w0, kp.s1, kp.s2, kp.s3, kp.rp, kp.re, kp.horizon, kp.lead,
                      a_p, a_e, pred, shift)
        an = math.sqrt(a_e[0, 0] ** 2 + a_e[0, 1] ** 2 + a_e[0, 2] ** 2)
        g = tk.accel_time * (min(1.0, tk.a_max / an) if an > 0 else 1.0)
        for a in range(3):
            out[a] = tvel[a] + a_e[0, a] * g
    elif s == FLEE:
        for j in range(pos.shape[0]):
            if not active[j]:
                continue
            dx = tpos[0] - pos[j, 0]
            dy = tpos[1] - pos[j, 1]
            dz = tpos[2] - pos[j, 2]
            d2 = max(dx * dx + dy * dy + dz * dz, 1e-6)
            w = 1.0 / (d2 * math.sqrt(d2))
            out[0] += w * dx
            out[1] += w * dy
            out[2] += w * dz
        n = math.sqrt(out[0] ** 2 + out[1] ** 2 + out[2] ** 2)
        if n > 0:
            for a in range(3):
                out[a] *= tk.v_max / n
    elif s == STRAIGHT or s == RANDOM:
        if s == RANDOM:
            state[0] += tk.turn_rate_std * math.sqrt(kp.dt) * np.random.standard_normal()
        out[0] = tk.v_max * math.cos(state[0])
        out[1] = tk.v_max * math.sin(state[0])
    elif s == SCRIPTED:
        w = int(state[1]) % waypoints.shape[0]
        dx = waypoints[w, 0] - tpos[0]
        dy = waypoints[w, 1] - tpos[1]
        dz = waypoints[w, 2] - tpos[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if d < 0.5:
            state[1] = (w + 1) % waypoints.shape[0]
        if d > 0:
            g = min(tk.v_max, 1.5 * d) / d
            out[0], out[1], out[2] = g * dx, g * dy, g * dz
    sat3(out, tk.v_max)
    lo, hi = target_box(kp)
    before_x, before_y = out[0], out[1]
    if fence_clamp(tpos, out, lo, hi, 0.0, tk.a_max, kp.tau):
        # A straight or random runner turns away from the wall it met.
        if s == STRAIGHT or s == RANDOM:
            hx, hy = math.cos(state[0]), math.sin(state[0])
            if out[0] != before_x:
                hx = -hx
            if out[1] != before_y:
                hy = -hy
            state[0] = math.atan2(hy, hx)
