"""The closed circular pipeline (SPEC.md section 2): torus geometry and its controller.

The centreline is a horizontal circle of radius r_l around the ring centre, at the
centre's altitude; the tube is every point within r_x of it. N(x) is the unit tangent at
the centreline point nearest to x, counter-clockwise seen from above. Capture points sit
evenly on the centreline and rotate with the circulation speed v_e.

The compiled kernels take the flat `KernelParams` tuple (`MissionParams.kernel()`);
the Python wrappers take arrays and a `MissionParams` and return arrays.

Long because the pipeline's geometry, its four-term controller, the approach and the
baselines' ring laws are one set of compiled kernels that call each other.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, vectorize

SPACING_PAPER = 0
SPACING_EQUALISE = 1
SPACING_SLOTS = 2
TUBE_PAPER = 0
TUBE_LINEAR = 1
_EPS = 1e-9


@njit(cache=True)
def sigma(x, d1, d2):
    """Smooth step: 1 for x <= d1, 0 for x >= d2, C1 cubic between (SPEC.md [fix]).

    SPEC.md's (2x^3 - 3(d1+d2)x^2 + 6 d1 d2 x + d2^2 (d2 - 3 d1)) / (d2 - d1)^3 is
    evaluated as 1 - 3s^2 + 2s^3 with s = (x - d1)/(d2 - d1): the same cubic, without
    the cancellation the expanded form suffers when d1 >> d2 - d1.
    """
    if x <= d1:
        return 1.0
    if x >= d2:
        return 0.0
    s = (x - d1) / (d2 - d1)
    return 1.0 - s * s * (3.0 - 2.0 * s)


@vectorize(["float64(float64, float64, float64)"], cache=True)
def smooth_step(x, d1, d2):
    """`sigma` as a ufunc: smooth_step(x, d1, d2) over arrays (broadcasting)."""
    return sigma(x, d1, d2)


@njit(cache=True)
def wrap_pi(a):
    """Angle wrapped to (-pi, pi]."""
    return math.pi - wrap_2pi(math.pi - a)


@njit(cache=True)
def wrap_2pi(a):
    """Angle wrapped to [0, 2 pi)."""
    a -= 2 * math.pi * math.floor(a / (2 * math.pi))
    return 0.0 if a >= 2 * math.pi else a


@njit(cache=True)
def radial(x, centre):
    """Horizontal unit vector from the centre to x, its azimuth and horizontal distance.

    At the ring's centre the direction is undefined: +x is used, deterministically.
    """
    rx = x[0] - centre[0]
    ry = x[1] - centre[1]
    rho = math.hypot(rx, ry)
    if rho < _EPS:
        return 1.0, 0.0, 0.0, rho
    return rx / rho, ry / rho, math.atan2(ry, rx), rho


@njit(cache=True)
def tube_offset(x, centre, r_l):
    """x minus its nearest centreline point, and the distance between them."""
    ex, ey, _, _ = radial(x, centre)
    ox = x[0] - (centre[0] + r_l * ex)
    oy = x[1] - (centre[1] + r_l * ey)
    oz = x[2] - centre[2]
    return ox, oy, oz, math.sqrt(ox * ox + oy * oy + oz * oz)


@njit(cache=True)
def sat3(v, m):
    """Saturate vector v (3,) in place to norm m."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n > m:
        s = m / n
        v[0] *= s
        v[1] *= s
        v[2] *= s


@njit(cache=True)
def capture_points_kernel(centre, r_l, k, angle, out):
    """K points evenly on the centreline, the first at azimuth `angle`."""
    for i in range(k):
        a = angle + 2 * math.pi * i / k
        out[i, 0] = centre[0] + r_l * math.cos(a)
        out[i, 1] = centre[1] + r_l * math.sin(a)
        out[i, 2] = centre[2]


@njit(cache=True)
def ring_neighbours(pos, ring, centre, ahead, behind, gap_ahead, gap_behind, rank):
    """Angular neighbours on the ring of every UAV with ring[i] set; returns their count.

    ahead[i] / behind[i]: the next UAV counter-clockwise / clockwise (-1 when alone);
    gap_ahead / gap_behind: the angular gaps to them in (0, 2 pi]; rank[i]: the UAV's
    place in azimuth order (-1 off the ring).
    """
    n = pos.shape[0]
    idx = np.empty(n, np.int64)
    az = np.empty(n)
    m = 0
    for i in range(n):
        ahead[i] = -1
        behind[i] = -1
        gap_ahead[i] = 2 * math.pi
        gap_behind[i] = 2 * math.pi
        rank[i] = -1
        if ring[i]:
            _, _, a, _ = radial(pos[i], centre)
            idx[m] = i
            az[m] = a
            m += 1
    if m < 2:
        if m == 1:
            rank[idx[0]] = 0
        return m
    order = np.argsort(az[:m], kind="mergesort")
    for q in range(m):
        i = idx[order[q]]
        rank[i] = q
        j = idx[order[(q + 1) % m]]
        g = az[order[(q + 1) % m]] - az[order[q]]
        if g <= 0:
            g += 2 * math.pi
        ahead[i] = j
        behind[j] = i
        gap_ahead[i] = g
        gap_behind[j] = g
    return m


@njit(cache=True)
def avoidance(pos, i, active, r_s, r_a, out):
    """u2 for UAV i: the smooth-step push away from every active UAV within r_s + r_a.

    Coincident UAVs push apart along +-x by index order, so the result stays finite.
    """
    out[:] = 0.0
    for j in range(pos.shape[0]):
        if j == i or not active[j]:
            continue
        dx = pos[i, 0] - pos[j, 0]
        dy = pos[i, 1] - pos[j, 1]
        dz = pos[i, 2] - pos[j, 2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if d >= r_s + r_a:
            continue
        s = sigma(d, 2 * r_s, r_s + r_a)
        if d < _EPS:
            out[0] += s if i > j else -s
        else:
            out[0] += s * dx / d
            out[1] += s * dy / d
            out[2] += s * dz / d


@njit(cache=True)
def pipeline_kernel(kp, pos, active, ring, ctrl, centre, tvel, cmd, sub):
    """Velocity commands of the UAVs with ctrl[i] set (SPEC.md's four-term controller).

    v_i = sat(v_target + k1 u1 + k2 u2 + k3 u3 + k4 u4, v_max); ring marks the UAVs that
    count as angular neighbours for u4 (the controlled ones and those approaching), and
    sub (4, N, 3) receives u1..u4 (unweighted). Other rows are left untouched.
    """
    n = pos.shape[0]
    ahead = np.empty(n, np.int64)
    behind = np.empty(n, np.int64)
    gap_a = np.empty(n)
    gap_b = np.empty(n)
    rank = np.empty(n, np.int64)
    m = ring_neighbours(pos, ring, centre, ahead, behind, gap_a, gap_b, rank)
    u2 = np.empty(3)
    even = 2 * math.pi / max(m, 1)
    l_e = math.pi * kp.r_l / max(m, 1)  # L / (2N)
    ref = 0.0
    if kp.spacing == SPACING_SLOTS and m >= 2:
        # Slots: evenly spaced, in the UAVs' own azimuth order, rotated to fit them best.
        sx = 0.0
        sy = 0.0
        for i in range(n):
            if ring[i]:
                _, _, a, _ = radial(pos[i], centre)
                sx += math.cos(a - even * rank[i])
                sy += math.sin(a - even * rank[i])
        ref = math.atan2(sy, sx)
    for i in range(n):
        if not ctrl[i]:
            continue
        ex, ey, _, _ = radial(pos[i], centre)
        tx, ty = -ey, ex
        # u1: circulate.
        sub[0, i, 0] = kp.v_e * tx
        sub[0, i, 1] = kp.v_e * ty
        sub[0, i, 2] = 0.0
        # u2: avoid the other active UAVs.
        avoidance(pos, i, active, kp.r_s, kp.r_a, u2)
        sub[1, i, :] = u2
        # u3: stay in the tube ([fix]: sigma(d_t, r_s, r_x), zero on the centreline), or
        # (tube = "linear") in proportion to the offset, 1 at r_x - r_s and bounded there:
        # the paper's cubic is flat at the centreline and steep (8.6 / s at k3 = 2)
        # halfway out, which a delayed vehicle turns into a limit cycle.
        ox, oy, oz, delta = tube_offset(pos[i], centre, kp.r_l)
        if delta > _EPS and kp.tube == TUBE_LINEAR:
            s3 = min(1.0 / (kp.r_x - kp.r_s), 1.0 / delta)
            sub[2, i, 0] = -s3 * ox
            sub[2, i, 1] = -s3 * oy
            sub[2, i, 2] = -s3 * oz
        elif delta > _EPS:
            s3 = sigma(kp.r_x - delta, kp.r_s, kp.r_x) / delta
            sub[2, i, 0] = -s3 * ox
            sub[2, i, 1] = -s3 * oy
            sub[2, i, 2] = -s3 * oz
        else:
            sub[2, i, :] = 0.0
        # u4: spacing along the tangent.
        u4 = 0.0
        if m >= 2 and ring[i]:
            if kp.spacing == SPACING_PAPER:
                # s_ij = +1 for the neighbour behind, -1 for the one ahead: the paper's
                # sign(N^T (x_i - x_j)) wherever the gap is below pi, and defined at pi
                # (N = 2), where the printed test is 0 against 0.
                u4 = sigma(kp.r_l * gap_b[i], 2 * l_e, 2 * kp.alpha * l_e)
                u4 -= sigma(kp.r_l * gap_a[i], 2 * l_e, 2 * kp.alpha * l_e)
            elif kp.spacing == SPACING_EQUALISE:
                u4 = (gap_a[i] - gap_b[i]) / even
                u4 = min(1.0, max(-1.0, u4))
            else:
                # Full push half a slot away, or `spacing_arc` (m) of arc when that is
                # longer: a crowded ring's slots are short, and the same push over a
                # shorter arc is a stiffer loop than PX4's lag allows.
                _, _, a, _ = radial(pos[i], centre)
                band = max(0.5 * even, kp.spacing_arc / kp.r_l)
                u4 = wrap_pi(ref + even * rank[i] - a) / band
                u4 = min(1.0, max(-1.0, u4))
        sub[3, i, 0] = u4 * tx
        sub[3, i, 1] = u4 * ty
        sub[3, i, 2] = 0.0
        for a in range(3):
            v = kp.k1 * sub[0, i, a] + kp.k2 * sub[1, i, a] + kp.k3 * sub[2, i, a]
            v += kp.k4 * sub[3, i, a]
            if kp.feedforward:
                v += tvel[a]
            cmd[i, a] = v
        sat3(cmd[i], kp.v_max)


@njit(cache=True)
def approach_kernel(kp, pos, active, approach, assigned, k, ring_angle, centre, tvel, cmd):
    """Commands of the UAVs with approach[i] set: track the assigned rotating point.

    The aim is a via point on the centreline at most `approach_arc` of azimuth away from
    the UAV's own, so a UAV on the far side goes round the ring instead of through the
    target; the point's own rotation and the target velocity are fed forward.
    """
    u2 = np.empty(3)
    omega = kp.v_e / kp.r_l
    for i in range(pos.shape[0]):
        if not approach[i]:
            continue
        _, _, az, _ = radial(pos[i], centre)
        phi = ring_angle + 2 * math.pi * assigned[i] / k
        delta = wrap_pi(phi - az)
        step = min(kp.approach_arc, max(-kp.approach_arc, delta))
        a = az + step
        via_x = centre[0] + kp.r_l * math.cos(a)
        via_y = centre[1] + kp.r_l * math.sin(a)
        via_z = centre[2]
        avoidance(pos, i, active, kp.r_s, kp.r_a, u2)
        ff = 1.0 if kp.feedforward else 0.0
        vp = omega * kp.r_l if step == delta else 0.0
        cmd[i, 0] = ff * tvel[0] - vp * math.sin(a) + kp.k_approach * (via_x - pos[i, 0])
        cmd[i, 1] = ff * tvel[1] + vp * math.cos(a) + kp.k_approach * (via_y - pos[i, 1])
        cmd[i, 2] = ff * tvel[2] + kp.k_approach * (via_z - pos[i, 2])
        for q in range(3):
            cmd[i, q] += kp.k2 * u2[q]
        sat3(cmd[i], kp.v_max)


# ---------------------------------------------------------------------------------------
# Python wrappers: arrays in, arrays out.


def _kernel_params(params):
    from mission.params import MissionParams, PipelineParams

    if params is None:
        params = MissionParams()
    elif isinstance(params, PipelineParams):
        params = MissionParams(pipeline=params)
    return params.kernel()


def _positions(positions) -> np.ndarray:
    pos = np.ascontiguousarray(positions, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions: expected shape (N, 3), got {pos.shape}")
    if not np.isfinite(pos).all():
        raise ValueError("positions: must be finite")
    return pos


def capture_points(centre, r_l: float, k: int, angle: float = 0.0) -> np.ndarray:
    """(K, 3) capture points evenly on the centreline, the first at azimuth `angle`."""
    if k < 1:
        raise ValueError(f"k = {k}: must be >= 1")
    out = np.empty((k, 3))
    capture_points_kernel(np.asarray(centre, float), float(r_l), int(k), float(angle), out)
    return out


def tangent(positions, centre) -> np.ndarray:
    """(N, 3) unit tangent N(x) of the centreline point nearest each position."""
    pos = _positions(positions)
    c = np.asarray(centre, float)
    out = np.zeros_like(pos)
    for i in range(len(pos)):
        ex, ey, _, _ = radial(pos[i], c)
        out[i, 0], out[i, 1] = -ey, ex
    return out


def gaps(positions, centre) -> np.ndarray:
    """Angular gaps (rad) between ring neighbours, sorted by azimuth: sums to 2 pi."""
    pos = _positions(positions)
    d = pos - np.asarray(centre, float)
    az = np.sort(np.arctan2(d[:, 1], d[:, 0]))
    if len(az) < 2:
        return np.array([2 * math.pi])
    return np.diff(np.append(az, az[0] + 2 * math.pi))


def pipeline_command(positions, centre, target_velocity=(0.0, 0.0, 0.0), params=None,
                     ring=None, active=None, return_sub=False):
    """Pipeline velocity commands (N, 3) for UAVs at `positions` around `centre`.

    `params`: MissionParams or PipelineParams (defaults if None); `ring`: which UAVs the
    pipeline controls (all by default), `active`: which count as neighbours / obstacles.
    With return_sub, also the unweighted sub-commands u1..u4 as a (4, N, 3) array.
    """
    pos = _positions(positions)
    n = len(pos)
    kp = _kernel_params(params)
    ring = np.ones(n, bool) if ring is None else np.asarray(ring, bool)
    active = np.ones(n, bool) if active is None else np.asarray(active, bool)
    cmd = np.zeros((n, 3))
    sub = np.zeros((4, n, 3))
    pipeline_kernel(kp, pos, active, ring, ring, np.asarray(centre, float),
                    np.asarray(target_velocity, float), cmd, sub)
    return (cmd, sub) if return_sub else cmd


@njit(cache=True)
def field_ring_kernel(kp, pos, active, ctrl, centre, tvel, cmd):
    """Baseline ring: a potential field instead of the pipeline (no assignment).

    Radial and vertical attraction to the centreline, circulation at v_e, and a pairwise
    repulsion reaching to the chord of even spacing, 2 r_l sin(pi/N), which spreads the
    ring. What a user would otherwise write first.
    """
    n = pos.shape[0]
    m = 0
    for i in range(n):
        if ctrl[i]:
            m += 1
    reach = 2 * kp.r_l * math.sin(math.pi / max(m, 2))
    for i in range(n):
        if not ctrl[i]:
            continue
        ex, ey, _, rho = radial(pos[i], centre)
        g = kp.k_field
        cmd[i, 0] = g * (kp.r_l - rho) * ex - kp.v_e * ey
        cmd[i, 1] = g * (kp.r_l - rho) * ey + kp.v_e * ex
        cmd[i, 2] = g * (centre[2] - pos[i, 2])
        for j in range(n):
            if j == i or not active[j]:
                continue
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            dz = pos[i, 2] - pos[j, 2]
            d = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-6)
            if d < reach:
                s = g * (reach - d) / d
                cmd[i, 0] += s * dx
                cmd[i, 1] += s * dy
                cmd[i, 2] += s * dz
        if kp.feedforward:
            for a in range(3):
                cmd[i, a] += tvel[a]
        sat3(cmd[i], kp.v_max)


@njit(cache=True)
def pursuit_kernel(kp, pos, vel, tpos, tvel, a_p, sel, cmd):
    """Pursuit-phase commands of the UAVs with sel[i] set, by the configured law.

    game: v + a_p * accel_time (the saddle point, realised over the vehicle's lag);
    pure: full speed at the target; pn: full speed along the line of sight plus the
    proportional-navigation lateral acceleration pn_gain * Vc * (Omega x los).
    """
    for i in range(pos.shape[0]):
        if not sel[i]:
            continue
        if kp.pursuit == 0:
            for a in range(3):
                cmd[i, a] = vel[i, a] + a_p[i, a] * kp.accel_time
        else:
            rx = tpos[0] - pos[i, 0]
            ry = tpos[1] - pos[i, 1]
            rz = tpos[2] - pos[i, 2]
            r = max(math.sqrt(rx * rx + ry * ry + rz * rz), 1e-6)
            lx, ly, lz = rx / r, ry / r, rz / r
            cmd[i, 0] = kp.v_max * lx
            cmd[i, 1] = kp.v_max * ly
            cmd[i, 2] = kp.v_max * lz
            if kp.pursuit == 2:
                vx = tvel[0] - vel[i, 0]
                vy = tvel[1] - vel[i, 1]
                vz = tvel[2] - vel[i, 2]
                vc = -(lx * vx + ly * vy + lz * vz)
                # Omega = (r x v) / r^2; lateral acceleration N Vc (Omega x los).
                ox = (ry * vz - rz * vy) / (r * r)
                oy = (rz * vx - rx * vz) / (r * r)
                oz = (rx * vy - ry * vx) / (r * r)
                g = kp.pn_gain * vc * kp.accel_time
                cmd[i, 0] += g * (oy * lz - oz * ly)
                cmd[i, 1] += g * (oz * lx - ox * lz)
                cmd[i, 2] += g * (ox * ly - oy * lx)
        sat3(cmd[i], kp.v_max)
