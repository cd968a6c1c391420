"""The mission step in plain, vectorised numpy: the benchmark's yardstick and a test oracle.

It computes what `step.step_kernel` computes for a mid-mission state whose phases do
not change this tick (UAVs in pursuit or on the ring, no assignment event): the game
for every pursuer, the ring centre, pursuit and pipeline commands (any spacing law), the
geofence and the separation filter. `tests/test_step.py` holds the two to the same
commands; `swarmcap bench` times both on the same states.
"""

from __future__ import annotations

import math

import numpy as np

from mission.capture import CAPTURED, PIPELINE, PURSUIT
from mission.game import shift_grid
from mission.game_reference import iterative_numpy, riccati_numpy
from mission.geofence import LINK_LOSS_DECEL, LINK_LOSS_HOLD
from mission.params import MissionParams
from mission.safety_reference import separation_filter_numpy


def _sat(v: np.ndarray, m: float) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > m, v * (m / np.maximum(n, 1e-300)), v)


def _sigma(x, d1, d2):
    s = np.clip((x - d1) / (d2 - d1), 0.0, 1.0)
    return 1.0 - s * s * (3.0 - 2.0 * s)


def _wrap_pi(a):
    return math.pi - np.mod(math.pi - a, 2 * math.pi)


def _stopping_speed(room, a_max, tau):
    r = np.maximum(room, 0.0)
    return a_max * (np.sqrt(tau * tau + 2 * r / a_max) - tau)


def pipeline_numpy(p: MissionParams, pos, active, ring, centre, tvel):
    """Pipeline commands (N, 3) for the rows with ring set (others zero)."""
    q = p.pipeline
    n = len(pos)
    rel = pos - centre
    rho = np.hypot(rel[:, 0], rel[:, 1])
    far = rho >= 1e-9
    ex = np.where(far, rel[:, 0] / np.where(far, rho, 1), 1.0)
    ey = np.where(far, rel[:, 1] / np.where(far, rho, 1), 0.0)
    az = np.where(far, np.arctan2(rel[:, 1], rel[:, 0]), 0.0)
    t = np.stack([-ey, ex, np.zeros(n)], 1)
    u1 = q.v_e * t
    # u2: pairwise.
    dx = pos[:, None, :] - pos[None, :, :]
    d = np.linalg.norm(dx, axis=2)
    mask = active[None, :] & (d < q.r_s + q.r_a) & ~np.eye(n, dtype=bool)
    s = np.where(mask, _sigma(d, 2 * q.r_s, q.r_s + q.r_a), 0.0)
    coinc = mask & (d < 1e-9)
    unit = dx / np.where(d < 1e-9, 1.0, d)[..., None]
    u2 = (s[..., None] * unit).sum(1)
    idx = np.arange(n)
    u2[:, 0] += (s * coinc * np.where(idx[:, None] > idx[None, :], 1.0, -1.0)).sum(1)
    # u3: tube.
    c = np.stack([centre[0] + q.r_l * ex, centre[1] + q.r_l * ey, np.full(n, centre[2])], 1)
    off = pos - c
    delta = np.linalg.norm(off, axis=1)
    s3 = np.where(delta > 1e-9, _sigma(q.r_x - delta, q.r_s, q.r_x) / np.maximum(delta, 1e-9),
                  0.0)
    u3 = -s3[:, None] * off
    # u4: spacing among the ring's members, in azimuth order.
    members = np.flatnonzero(ring)
    m = len(members)
    u4 = np.zeros(n)
    if m >= 2:
        order = members[np.argsort(az[members], kind="mergesort")]
        rank = np.empty(n, np.int64)
        rank[order] = np.arange(m)
        a_sorted = az[order]
        gap_a = np.empty(n)
        gap_b = np.empty(n)
        g = np.mod(np.roll(a_sorted, -1) - a_sorted, 2 * math.pi)
        g = np.where(g <= 0, g + 2 * math.pi, g)
        gap_a[order] = g
        gap_b[np.roll(order, -1)] = g
        even = 2 * math.pi / m
        if q.spacing == "paper":
            l_e = math.pi * q.r_l / m
            u4 = _sigma(q.r_l * gap_b, 2 * l_e, 2 * q.alpha * l_e)
            u4 = u4 - _sigma(q.r_l * gap_a, 2 * l_e, 2 * q.alpha * l_e)
        elif q.spacing == "equalise":
            u4 = np.clip((gap_a - gap_b) / even, -1.0, 1.0)
        else:
            ref = math.atan2(np.sin(az[order] - even * rank[order]).sum(),
                             np.cos(az[order] - even * rank[order]).sum())
            u4 = np.clip(_wrap_pi(ref + even * rank - az) / (0.5 * even), -1.0, 1.0)
        u4 = np.where(ring, u4, 0.0)
    v = q.k1 * u1 + q.k2 * u2 + q.k3 * u3 + q.k4 * u4[:, None] * t
    if q.feedforward:
        v = v + tvel
    return np.where(ring[:, None], _sat(v, q.v_max), 0.0)


class ReferenceStep:
    """The numpy step, holding the iterative solver's warm start like `Mission`."""

    def __init__(self, params: MissionParams, n: int):
        self.params = params.sized_for(n)
        g = self.params.game
        self.ap = np.zeros((n, g.steps + 1, 3))
        self.ae = np.zeros((n, g.steps + 1, 3))
        self.started = False

    def step(self, pos, vel, phase, tpos, tvel, active=None) -> np.ndarray:
        p = self.params
        g = p.game
        n = len(pos)
        active = np.ones(n, bool) if active is None else np.asarray(active, bool)
        d0 = tpos - pos
        w0 = tvel - vel
        if g.solver == "riccati":
            a_p, _, _, shift, _ = riccati_numpy(d0, w0, g.weights, g.horizon, g.lead)
            conv = np.ones(n, bool)
        else:
            if self.started:
                self.ap = shift_grid(self.ap, g.horizon, p.dt)
                self.ae = shift_grid(self.ae, g.horizon, p.dt)
            a_p, _, _, shift, conv, _ = iterative_numpy(d0, w0, g.weights, g.horizon, g.steps,
                                                        g.lead, self.ap, self.ae, g.tol,
                                                        g.max_iter)
        self.started = True
        dist = np.where(active, (d0 * d0).sum(1), np.inf)
        j = int(np.argmin(dist))
        centre = tpos.copy()
        if p.centre == "predicted" and conv[j]:
            centre = centre + tvel * g.lead + shift[j]
        purs = active & (phase == PURSUIT)
        ring = active & ((phase == PIPELINE) | (phase == CAPTURED))
        cmd = np.where(purs[:, None], _sat(vel + a_p * g.accel_time, p.pipeline.v_max), 0.0)
        cmd = cmd + pipeline_numpy(p, pos, active, ring, centre, tvel)
        k_vel = p.pipeline.k_vel
        if k_vel > 0 and p.ring == "pipeline":
            boosted = _sat(cmd + k_vel * (cmd - vel), p.pipeline.v_max)
            cmd = np.where(ring[:, None], boosted, cmd)
        s = p.safety
        if s.geofence:
            lo = np.asarray(p.arena.lo) + s.fence_margin
            hi = np.asarray(p.arena.hi) - s.fence_margin
            up = _stopping_speed(hi - pos, s.a_max, s.tau)
            down = _stopping_speed(pos - lo, s.a_max, s.tau)
            fenced = np.clip(cmd, -down, up)
            fenced = np.where(pos > hi, np.minimum(fenced, np.maximum(hi - pos, -1.0)), fenced)
            fenced = np.where(pos < lo, np.maximum(fenced, np.minimum(lo - pos, 1.0)), fenced)
            # what PX4 does with a command it holds through a link loss (geofence.py)
            lo, hi = lo - 2 * s.fence_margin, hi + 2 * s.fence_margin
            held = np.clip(fenced, -_stopping_speed(pos - lo, LINK_LOSS_DECEL, LINK_LOSS_HOLD),
                           _stopping_speed(hi - pos, LINK_LOSS_DECEL, LINK_LOSS_HOLD))
            fenced[:, :2] = held[:, :2]
            cmd = np.where(active[:, None], fenced, cmd)
        if s.separation_filter:
            allp = np.vstack([pos, tpos])
            allv = np.vstack([vel, tvel])
            allc = np.vstack([cmd, tvel])
            alla = np.append(active, False)
            keep = max(2 * p.pipeline.r_s, s.separation)
            surge = s.obstacle_accel * p.vehicle.dead_time
            out = separation_filter_numpy(allp, allv, allc, alla, keep, s.a_max,
                                          p.pipeline.v_max, s.tau, surge=surge)
            cmd = np.where(active[:, None], out[:n], cmd)
        return cmd
