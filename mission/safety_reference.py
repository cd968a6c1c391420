"""The separation safety filter in plain numpy: a readable reference and a benchmark yardstick.

`separation_filter_numpy` returns the commands that the compiled
`mission.safety.separation_filter` writes into `out`, to rounding (the same operations in
the same order, so in practice bit for bit). The parts without a loop-carried dependency
(saturation, the all-pairs screen, pair geometry, the required accelerations) are
vectorised over vehicles or pairs; the Gauss-Seidel passes are sequential by nature
(each correction changes the commands the next pair sees), so they stay a Python loop
over the few pairs that can bind, in the same order and with the same per-vehicle
steering rule. See `mission.safety` for the model, the rule and the guarantee.
"""

from __future__ import annotations

import math

import numpy as np

from mission.safety import (
    _COINCIDENT,
    _SLACK,
    _TOL,
    BRAKE_SHARE,
    DT,
    MARGIN,
    MAX_PASSES,
    MIN_PASSES,
    PASS_WORK,
)

__all__ = ["separation_filter_numpy"]


def _accel(u, vel, i, tau, a_max, acc):
    """Lag-model acceleration of vehicle i, sat((u_i - v_i) / tau, a_max), into acc[i]."""
    ex = u[i][0] - vel[i][0]
    ey = u[i][1] - vel[i][1]
    ez = u[i][2] - vel[i][2]
    e = math.sqrt(ex * ex + ey * ey + ez * ez)
    k = 1.0 / tau
    if e * k > a_max:
        k = a_max / e
    acc[i] = [ex * k, ey * k, ez * k]


def _steer(u, acc, vel, i, nx, ny, nz, alpha, tau, a_max, v_max):
    """Change u_i so that vehicle i accelerates at alpha along n (as `safety._steer`).

    Sets the along-n velocity error to alpha tau, shrinks the sideways error just enough
    to stay unsaturated and inside |u| <= v_max, keeps the old command if the speed limit
    would lower the along-n acceleration; returns the along-n acceleration obtained.
    """
    old = nx * acc[i][0] + ny * acc[i][1] + nz * acc[i][2]
    alpha = min(alpha, a_max)
    vx, vy, vz = vel[i]
    ex = u[i][0] - vx
    ey = u[i][1] - vy
    ez = u[i][2] - vz
    en = nx * ex + ny * ey + nz * ez
    tx = ex - en * nx
    ty = ey - en * ny
    tz = ez - en * nz
    t2 = tx * tx + ty * ty + tz * tz
    en = alpha * tau
    room = (a_max * tau) * (a_max * tau) - en * en
    if t2 > room:  # sideways error shrunk to stay unsaturated
        k = math.sqrt(max(room, 0.0) / t2)
        tx *= k
        ty *= k
        tz *= k
        t2 = tx * tx + ty * ty + tz * tz
    bx = vx + en * nx
    by = vy + en * ny
    bz = vz + en * nz
    bb = bx * bx + by * by + bz * bz
    vm2 = v_max * v_max
    if bb >= vm2:  # the along-n part alone leaves the speed ball: drop sideways, project
        k = v_max / math.sqrt(bb)
        w = [bx * k, by * k, bz * k]
    else:
        bt = bx * tx + by * ty + bz * tz
        k = 1.0
        if bb + 2.0 * bt + t2 > vm2:  # shrink the sideways part onto the speed sphere
            k = (-bt + math.sqrt(bt * bt + t2 * (vm2 - bb))) / t2
        w = [bx + k * tx, by + k * ty, bz + k * tz]
    prev = u[i]
    u[i] = w
    _accel(u, vel, i, tau, a_max, acc)
    got = nx * acc[i][0] + ny * acc[i][1] + nz * acc[i][2]
    if got < old:  # speed limit made it worse: keep the previous command
        u[i] = prev
        _accel(u, vel, i, tau, a_max, acc)
        return old
    return got


def _saturate(v, v_max):
    """Rows of v scaled onto |v| <= v_max (the filter's own rounding: k = v_max / |v|)."""
    c2 = v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2]
    over = c2 > v_max * v_max
    k = np.where(over, v_max / np.sqrt(np.where(over, c2, 1.0)), 1.0)
    return v * k[:, None]


def _braking(y, v0, ta, slope):
    """S(y) elementwise: sqrt(v0^2 + 2 a_b y) - v0 for y >= 0, y / dt below."""
    return np.where(y >= 0.0, np.sqrt(np.maximum(v0 * v0 + ta * y, 0.0)) - v0, y * slope)


def separation_filter_numpy(pos, vel, cmd, active, r_min, a_max, v_max, tau, dt=DT,
                            margin=MARGIN, surge=0.0):
    """Filtered velocity commands (N, 3): what `mission.safety.separation_filter` writes.

    Same arguments as the compiled filter without `out` (see its docstring); inactive
    rows are `cmd` unchanged. Plain numpy and Python, for checking and timing only.
    """
    pos = np.asarray(pos, dtype=np.float64)
    vel = np.asarray(vel, dtype=np.float64)
    cmd = np.asarray(cmd, dtype=np.float64)
    active = np.asarray(active, dtype=bool)
    n = len(pos)
    tau = max(tau, 1e-3)
    keep = r_min + margin
    a_lo = BRAKE_SHARE * a_max
    beta = 1.0 - math.exp(-dt / tau)  # libm exp, as numba's
    slope = 1.0 / dt

    # Working commands: active ones saturated to v_max; inactive vehicles keep their
    # velocity (zero lag-model acceleration).
    u0 = vel.copy()
    u0[active] = _saturate(cmd[active], v_max)
    e = u0 - vel
    en = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2])
    k = np.full(n, 1.0 / tau)
    sat = en * k > a_max
    k[sat] = a_max / en[sat]
    acc0 = np.where(active[:, None], e * k[:, None], 0.0)

    # Screen over all pairs i < j (row-major, the filter's order): keep those within the
    # radius inside which some command could make them bind, or coincident.
    ii, jj = np.triu_indices(n, 1)
    dx = pos[ii] - pos[jj]
    dv = vel[ii] - vel[jj]
    d = np.sqrt(dx[:, 0] * dx[:, 0] + dx[:, 1] * dx[:, 1] + dx[:, 2] * dx[:, 2])
    near = d < _COINCIDENT
    s = -(dx[:, 0] * dv[:, 0] + dx[:, 1] * dv[:, 1] + dx[:, 2] * dv[:, 2]) / np.where(
        near, _COINCIDENT, d)
    na = active.astype(np.float64)
    c = na[ii] + na[jj]  # active vehicles in the pair
    s = np.where(c == 1.0, s + surge, s)  # the most the surge below adds
    sp = np.maximum(s, 0.0)
    ct = a_max * c * tau
    kk = ct + a_lo * c * (dt / beta) * sp / (sp + ct + 1e-12)
    r = keep + (2.0 * sp + kk) * dt + (sp + kk) * (sp + kk) * (0.5 / a_lo) * (1.5 - 0.5 * c)
    cand = (c > 0.0) & ((d < r) | near)
    ii, jj, dx, dv, d, c = ii[cand], jj[cand], dx[cand], dv[cand], d[cand], c[cand]

    # Geometry and the exact required opening acceleration; drop pairs no command binds.
    far = d >= _COINCIDENT
    dd = np.where(far, d, 1.0)[:, None]
    nv = np.where(far[:, None], dx / dd, np.array([1.0, 0.0, 0.0]))
    s = -(nv[:, 0] * dv[:, 0] + nv[:, 1] * dv[:, 1] + nv[:, 2] * dv[:, 2])
    # Against an obstacle (one vehicle active): it may have braked or turned toward the
    # vehicle by `surge`, counted while the vehicle heads at it and gains on it.
    vi, vj = vel[ii], vel[jj]
    own = np.where(active[ii], -(nv * vi).sum(axis=1), (nv * vj).sum(axis=1))
    s = np.where(c == 1.0, s + np.maximum(np.minimum(np.minimum(surge, own), s), 0.0), s)
    a_b = a_lo * c
    v0 = a_b * dt
    y = d - keep
    s_l = _braking(y, v0, 2.0 * a_b, slope)
    s_1 = _braking(y - s * dt, v0, 2.0 * a_b, slope)
    s_next = s_1 - (1.0 - beta) * np.maximum(s_l - s, 0.0)
    areq = (s - s_next) / (beta * tau)
    bind = ~(areq <= -a_max * c)
    pairs = list(zip(ii[bind].tolist(), jj[bind].tolist(), nv[bind].tolist(),
                     areq[bind].tolist(), strict=True))

    # Gauss-Seidel passes, sequential: Python floats, one pair at a time. A pair met at
    # step seen[q] is skipped until one of its vehicles' commands changes (stamp).
    act = active.tolist()
    u = u0.tolist()
    acc = acc0.tolist()
    v = vel.tolist()
    m = len(pairs)
    hit = [False] * m
    stamp = [0] * n
    seen = [-1] * m
    step = 0
    for _ in range(min(MAX_PASSES, max(MIN_PASSES, PASS_WORK // max(m, 1)))):
        fixes = 0
        for q, (i, j, (nx, ny, nz), req) in enumerate(pairs):
            if stamp[i] <= seen[q] and stamp[j] <= seen[q]:
                continue  # met, and neither command changed since
            ai_n = nx * acc[i][0] + ny * acc[i][1] + nz * acc[i][2]
            aj_n = nx * acc[j][0] + ny * acc[j][1] + nz * acc[j][2]
            e = req - (ai_n - aj_n)
            if e <= _TOL:
                seen[q] = step
                continue
            fixes += 1
            hit[q] = True
            step += 1
            e += _SLACK
            if act[i] and act[j]:  # half each; what j cannot give, i takes
                got = _steer(u, acc, v, i, nx, ny, nz, ai_n + 0.5 * e, tau, a_max, v_max) - ai_n
                got += _steer(u, acc, v, j, -nx, -ny, -nz, -aj_n + e - got, tau, a_max, v_max)
                got += aj_n
                if e - got > _TOL:
                    a_now = nx * acc[i][0] + ny * acc[i][1] + nz * acc[i][2]
                    got += _steer(u, acc, v, i, nx, ny, nz, a_now + e - got, tau, a_max, v_max)
                    got -= a_now
                stamp[i] = step
                stamp[j] = step
            elif act[i]:  # all of it from the active one
                got = _steer(u, acc, v, i, nx, ny, nz, ai_n + e, tau, a_max, v_max) - ai_n
                stamp[i] = step
            else:
                got = _steer(u, acc, v, j, -nx, -ny, -nz, -aj_n + e, tau, a_max, v_max) + aj_n
                stamp[j] = step
            if e - got <= _TOL or got <= _TOL:  # met, or nothing more to give
                seen[q] = step
        if fixes == 0:
            break

    out = cmd.copy()
    out[active] = _saturate(np.array(u).reshape(n, 3)[active], v_max)  # rounding only
    return out
