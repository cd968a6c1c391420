"""Separation safety filter: clip velocity commands so no pair comes closer than r_min.

Why: the paper's avoidance term acts inside 0.6 m, shorter than the braking distance at
5 m/s, and the vehicles follow a velocity command only with lag. The filter sits after
either mission method and before the vehicle link.

Rule, per pair (i, j), from measured positions and velocities only:

    n  = (x_i - x_j) / d                       line of centres, d = |x_i - x_j|
    s  = -n . (v_i - v_j)                      measured closing speed
    c  = -n . (u_i - u_j)                      commanded closing speed
    x  = d - (r_min + margin) - s tau          clearance left once the lag has played out
    c <= c_max(x) = sqrt((a_b dt)^2 + 2 a_b x) - a_b dt      (x >= 0)
                  = x / max(tau, dt)                          (x < 0: must separate)

Why this keeps d >= r_min + margin: for a first-order velocity lag with time constant
tau_v (vdot = (u - v)/tau_v) and a pure delay L, take tau = tau_v + L. Then x, up to
the commands still in flight during L (estimated by s L), changes exactly as
xdot = -c: the lag makes up for its own overshoot s tau_v. The bound is the largest
closing command held for one period dt from which braking at a_b still ends with x >= 0,
so x stays >= 0 from tick to tick, and d - r_min - margin = x + s tau >= 0 while closing.
The braking it asks for tends to a_b, which the vehicles must be able to give along n
on top of their other manoeuvres: a_b = BRAKE_SHARE * a_max per active vehicle in the
pair (an inactive one is assumed to keep its measured velocity and brakes nothing).

Resolution: the constraints are half-spaces in the commands. Violated ones are projected
out in a few Gauss-Seidel passes, the correction split equally between two active
vehicles (all of it to the active one against an inactive obstacle). Each vehicle's step
is the exact projection onto its half-space within the ball |u| <= v_max, so speed
saturation never undoes a correction; what one vehicle cannot give, the other takes.
Only pairs whose c_max is below the sum of their speed caps can ever bind; the others
cost one distance test. With no pair at risk the commands pass unchanged (apart from
saturating to v_max). Coincident vehicles (d < 1e-9 m) are pushed apart along +x for
the lower index, -x for the higher.

Assumptions, i.e. where the guarantee ends: the lag model above with tau not
underestimated; the braking share available along n; obstacles holding their velocity;
the pass budget enough to satisfy every constraint at once (crowds past the ring's
capacity may leave residual violations, reported by `constraint_violations`).
"""

import numpy as np
from numba import njit

__all__ = [
    "BRAKE_SHARE",
    "MAX_PASSES",
    "DT",
    "MARGIN",
    "braking_speed",
    "required_opening_accel",
    "separation_filter",
    "constraint_violations",
    "filter_commands",
    "predict_state",
]

BRAKE_SHARE = 0.5  # fraction of a_max one active vehicle commits to braking in one pair
MAX_PASSES = 12  # Gauss-Seidel passes over the binding-capable pairs
DT = 0.03  # control period (s), SPEC
MARGIN = 0.05  # metres kept beyond r_min: discretisation, measurement noise
_COINCIDENT = 1e-9  # metres
_TOL = 1e-9  # m/s of closing command tolerated before correcting


@njit(cache=True)
def braking_speed(y, a_b, dt):
    """Braking curve S(y): the largest closing speed (m/s) from which braking at a_b,
    after holding for one period dt, ends within clearance y (m): S dt + S^2/(2 a_b) = y.
    Below y = 0 it goes on with its slope at 0, y / dt, as a required separating speed
    (steep, so that a bias in the vehicle model cannot park a pair inside the margin)."""
    if y < 0.0:
        return y / dt
    v0 = a_b * dt
    return np.sqrt(v0 * v0 + 2.0 * a_b * y) - v0  # absolute error ~1e-16 m/s


@njit(cache=True)
def _opening_accel(d, s, keep, a_b, beta, tau, dt):
    """`required_opening_accel` with beta = 1 - exp(-dt/tau) precomputed."""
    y = d - keep
    v0 = a_b * dt
    v02 = v0 * v0
    ta = 2.0 * a_b
    slope = 1.0 / dt
    s_l = np.sqrt(v02 + ta * y) - v0 if y >= 0.0 else y * slope
    y1 = y - s * dt
    s_1 = np.sqrt(v02 + ta * y1) - v0 if y1 >= 0.0 else y1 * slope
    s_next = s_1 - (1.0 - beta) * max(s_l - s, 0.0)
    return (s - s_next) / (beta * tau)


@njit(cache=True)
def required_opening_accel(d, s, keep, a_b, tau, dt):
    """Opening acceleration n.(a_i - a_j) (m/s^2) a pair needs over the next period.

    d: distance, s: closing speed, keep: distance to keep, a_b: braking the curve may
    ask of the pair. Discrete control-barrier condition on h = S(y) - s (closing speed
    under the braking curve, y = d - keep): h(next) >= (1 - beta) h(now) while h >= 0,
    h(next) >= 0 once h < 0, where beta = 1 - exp(-dt/tau) is what the velocity lag
    closes in one period; the closing speed changes by -beta tau n.(a_i - a_j) in one
    period (exact without saturation, conservative with it).
    """
    tau = max(tau, 1e-3)
    return _opening_accel(d, s, keep, a_b, 1.0 - np.exp(-dt / tau), tau, dt)


@njit(cache=True)
def _accel(u, vel, i, tau, a_max, acc):
    """Lag-model acceleration of vehicle i: sat((u_i - v_i) / tau, a_max) into acc[i]."""
    ex = u[i, 0] - vel[i, 0]
    ey = u[i, 1] - vel[i, 1]
    ez = u[i, 2] - vel[i, 2]
    e = np.sqrt(ex * ex + ey * ey + ez * ez)
    k = 1.0 / tau
    if e * k > a_max:
        k = a_max / e
    acc[i, 0] = ex * k
    acc[i, 1] = ey * k
    acc[i, 2] = ez * k


@njit(cache=True)
def _steer(u, acc, vel, i, nx, ny, nz, alpha, tau, a_max, v_max):
    """Change u_i so that the lag model gives vehicle i an acceleration alpha along n:
    set the along-n velocity error to alpha tau, shrink the sideways error just enough to
    stay unsaturated (braking first) and inside |u| <= v_max. Never lowers the along-n
    acceleration; returns the one obtained."""
    old = nx * acc[i, 0] + ny * acc[i, 1] + nz * acc[i, 2]
    alpha = min(alpha, a_max)
    vx = vel[i, 0]
    vy = vel[i, 1]
    vz = vel[i, 2]
    ex = u[i, 0] - vx
    ey = u[i, 1] - vy
    ez = u[i, 2] - vz
    en = nx * ex + ny * ey + nz * ez
    tx = ex - en * nx
    ty = ey - en * ny
    tz = ez - en * nz
    t2 = tx * tx + ty * ty + tz * tz
    en = alpha * tau
    room = (a_max * tau) ** 2 - en * en
    if t2 > room:
        k = np.sqrt(max(room, 0.0) / t2)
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
        k = v_max / np.sqrt(bb)
        wx, wy, wz = bx * k, by * k, bz * k
    else:
        bt = bx * tx + by * ty + bz * tz
        k = 1.0
        if bb + 2.0 * bt + t2 > vm2:  # shrink the sideways part onto the speed sphere
            k = (-bt + np.sqrt(bt * bt + t2 * (vm2 - bb))) / t2
        wx, wy, wz = bx + k * tx, by + k * ty, bz + k * tz
    px, py, pz = u[i, 0], u[i, 1], u[i, 2]
    u[i, 0] = wx
    u[i, 1] = wy
    u[i, 2] = wz
    _accel(u, vel, i, tau, a_max, acc)
    got = nx * acc[i, 0] + ny * acc[i, 1] + nz * acc[i, 2]
    if got < old:  # speed limit made it worse: keep the previous command
        u[i, 0], u[i, 1], u[i, 2] = px, py, pz
        _accel(u, vel, i, tau, a_max, acc)
        return old
    return got


@njit(cache=True, error_model="numpy")
def separation_filter(pos, vel, cmd, active, r_min, a_max, v_max, tau, out, dt=DT, margin=MARGIN):
    """Filter velocity commands for separation; returns the number of pairs corrected.

    pos, vel (N,3): measured positions (m) and velocities (m/s), world frame.
    cmd (N,3): desired velocity commands. active (N,) bool: commands of inactive vehicles
    are copied unchanged, but they stay obstacles (assumed to keep their velocity).
    r_min: separation to keep (m). a_max: vehicle acceleration limit (m/s^2).
    v_max: speed limit; active commands are saturated to it. tau: velocity-lag time
    constant (s), > 0. dt: control period (s). margin: metres kept beyond r_min.
    out (N,3): filtered commands (may alias cmd). With latency, pass the state at the
    time this command takes effect (`predict_state`).
    """
    n = pos.shape[0]
    tau = max(tau, 1e-3)
    keep = r_min + margin
    u = np.empty((n, 3))  # working commands; for inactive vehicles, their velocity
    acc = np.zeros((n, 3))  # lag-model accelerations under u (zero for inactive)
    for i in range(n):
        if active[i]:
            c2 = cmd[i, 0] ** 2 + cmd[i, 1] ** 2 + cmd[i, 2] ** 2
            k = 1.0
            if c2 > v_max * v_max:
                k = v_max / np.sqrt(c2)
            for a in range(3):
                u[i, a] = cmd[i, a] * k
            _accel(u, vel, i, tau, a_max, acc)
        else:
            for a in range(3):
                u[i, a] = vel[i, a]
    # Pair screen in two vectorisable stages. (1) Distance and closing speed s of every
    # pair; a pair closing at s >= 0 cannot bind beyond
    #   R(s) = keep + (2 s + K) dt + (s + K)^2 / (2 a_b),
    #   K = c tau + a_b dt s / (beta (s + c tau)),
    # c the most acceleration its commands give: there S(y - s dt) >= s + K makes the
    # required opening acceleration less than -c. (2) The exact requirement for the rest.
    px = np.ascontiguousarray(pos[:, 0])
    py = np.ascontiguousarray(pos[:, 1])
    pz = np.ascontiguousarray(pos[:, 2])
    vx = np.ascontiguousarray(vel[:, 0])
    vy = np.ascontiguousarray(vel[:, 1])
    vz = np.ascontiguousarray(vel[:, 2])
    na = np.empty(n)
    for i in range(n):
        na[i] = 1.0 if active[i] else 0.0
    a_lo = BRAKE_SHARE * a_max
    beta = 1.0 - np.exp(-dt / tau)
    t_b = dt / beta
    h1 = 0.5 / a_lo
    rd = np.empty(n)
    rs = np.empty(n)
    rf = np.empty(n, dtype=np.int64)
    m_max = n * (n - 1) // 2  # only the used part of these is ever touched
    ci = np.empty(m_max, dtype=np.int32)
    cj = np.empty(m_max, dtype=np.int32)
    cd = np.empty(m_max)
    cs = np.empty(m_max)
    m1 = 0
    for i in range(n):
        xi, yi, zi = px[i], py[i], pz[i]
        ui, wi, ti = vx[i], vy[i], vz[i]
        ai = na[i]
        for j in range(i + 1, n):
            dx = xi - px[j]
            dy = yi - py[j]
            dz = zi - pz[j]
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            near = d < _COINCIDENT
            s = -(dx * (ui - vx[j]) + dy * (wi - vy[j]) + dz * (ti - vz[j])) / (
                _COINCIDENT if near else d
            )
            c = ai + na[j]
            sp = s if s > 0.0 else 0.0
            ct = a_max * c * tau
            a_b = a_lo * c
            k = ct + a_b * t_b * sp / (sp + ct + 1e-12)
            r = keep + (2.0 * sp + k) * dt + (sp + k) * (sp + k) * h1 * (1.5 - 0.5 * c)
            rd[j] = d
            rs[j] = s
            rf[j] = 1 if (c > 0.0) & ((d < r) | near) else 0
        for j in range(i + 1, n):  # branch-free compaction
            ci[m1] = i
            cj[m1] = j
            cd[m1] = rd[j]
            cs[m1] = rs[j]
            m1 += rf[j]
    slope = 1.0 / dt
    rq = np.empty(m1)
    for q in range(m1):
        c = na[ci[q]] + na[cj[q]]
        a_b = a_lo * c
        v0 = a_b * dt
        v02 = v0 * v0
        ta = 2.0 * a_b
        s = cs[q]
        y = cd[q] - keep
        yp = y if y > 0.0 else 0.0
        s_l = np.sqrt(v02 + ta * yp) - v0 + (y - yp) * slope
        y1 = y - s * dt
        y1p = y1 if y1 > 0.0 else 0.0
        s_1 = np.sqrt(v02 + ta * y1p) - v0 + (y1 - y1p) * slope
        gap = s_l - s
        s_next = s_1 - (1.0 - beta) * (gap if gap > 0.0 else 0.0)
        rq[q] = (s - s_next) / (beta * tau)
    pi = np.empty(m1, dtype=np.int32)
    pj = np.empty(m1, dtype=np.int32)
    geo = np.empty((m1, 4))  # nx, ny, nz, required opening acceleration
    m = 0
    for q in range(m1):
        i = ci[q]
        j = cj[q]
        if rq[q] <= -a_max * (na[i] + na[j]):  # no command can make this pair bind
            continue
        d = cd[q]
        if d < _COINCIDENT:
            nx, ny, nz = 1.0, 0.0, 0.0
        else:
            nx = (px[i] - px[j]) / d
            ny = (py[i] - py[j]) / d
            nz = (pz[i] - pz[j]) / d
        pi[m] = i
        pj[m] = j
        geo[m, 0] = nx
        geo[m, 1] = ny
        geo[m, 2] = nz
        geo[m, 3] = rq[q]
        m += 1
    hit = np.zeros(m, dtype=np.bool_)
    stamp = np.zeros(n, dtype=np.int64)  # step at which each vehicle's command last changed
    seen = np.full(m, -1, dtype=np.int64)  # step at which each pair was last found met
    step = 0
    for _ in range(MAX_PASSES):
        fixes = 0
        for q in range(m):
            i = pi[q]
            j = pj[q]
            if stamp[i] <= seen[q] and stamp[j] <= seen[q]:
                continue  # met, and neither command changed since
            nx = geo[q, 0]
            ny = geo[q, 1]
            nz = geo[q, 2]
            ai_n = nx * acc[i, 0] + ny * acc[i, 1] + nz * acc[i, 2]
            aj_n = nx * acc[j, 0] + ny * acc[j, 1] + nz * acc[j, 2]
            e = geo[q, 3] - (ai_n - aj_n)
            if e <= _TOL:
                seen[q] = step
                continue
            fixes += 1
            hit[q] = True
            step += 1
            if active[i] and active[j]:
                got = _steer(u, acc, vel, i, nx, ny, nz, ai_n + 0.5 * e, tau, a_max, v_max) - ai_n
                got += _steer(u, acc, vel, j, -nx, -ny, -nz, -aj_n + e - got, tau, a_max, v_max)
                got += aj_n
                if e - got > _TOL:  # j could not give its share: i takes the rest
                    a_now = nx * acc[i, 0] + ny * acc[i, 1] + nz * acc[i, 2]
                    got += _steer(u, acc, vel, i, nx, ny, nz, a_now + e - got, tau, a_max, v_max)
                    got -= a_now
                stamp[i] = step
                stamp[j] = step
            elif active[i]:
                got = _steer(u, acc, vel, i, nx, ny, nz, ai_n + e, tau, a_max, v_max) - ai_n
                stamp[i] = step
            else:
                got = _steer(u, acc, vel, j, -nx, -ny, -nz, -aj_n + e, tau, a_max, v_max) + aj_n
                stamp[j] = step
            if e - got <= _TOL:
                seen[q] = step
        if fixes == 0:
            break
    for i in range(n):
        if active[i]:
            c2 = u[i, 0] ** 2 + u[i, 1] ** 2 + u[i, 2] ** 2
            k = 1.0
            if c2 > v_max * v_max:  # rounding only
                k = v_max / np.sqrt(c2)
            for a in range(3):
                out[i, a] = u[i, a] * k
        else:
            for a in range(3):
                out[i, a] = cmd[i, a]
    corrected = 0
    for q in range(m):
        if hit[q]:
            corrected += 1
    return corrected


@njit(cache=True)
def constraint_violations(pos, vel, out, active, r_min, a_max, tau, tol, dt=DT, margin=MARGIN):
    """Number of pairs whose filtered commands still miss the required opening
    acceleration by more than tol (m/s^2): 0 after a fully resolved filter call."""
    n = pos.shape[0]
    tau = max(tau, 1e-3)
    keep = r_min + margin
    u = np.empty((n, 3))
    acc = np.zeros((n, 3))
    for i in range(n):
        for a in range(3):
            u[i, a] = out[i, a] if active[i] else vel[i, a]
        if active[i]:
            _accel(u, vel, i, tau, a_max, acc)
    bad = 0
    for i in range(n):
        for j in range(i + 1, n):
            if not (active[i] or active[j]):
                continue
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            dz = pos[i, 2] - pos[j, 2]
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            if d < _COINCIDENT:
                nx, ny, nz = 1.0, 0.0, 0.0
            else:
                nx, ny, nz = dx / d, dy / d, dz / d
            s = -(nx * (vel[i, 0] - vel[j, 0]) + ny * (vel[i, 1] - vel[j, 1])
                  + nz * (vel[i, 2] - vel[j, 2]))
            na = (1 if active[i] else 0) + (1 if active[j] else 0)
            areq = required_opening_accel(d, s, keep, BRAKE_SHARE * a_max * na, tau, dt)
            have = (nx * (acc[i, 0] - acc[j, 0]) + ny * (acc[i, 1] - acc[j, 1])
                    + nz * (acc[i, 2] - acc[j, 2]))
            if have < areq - tol:
                bad += 1
    return bad


@njit(cache=True)
def predict_state(pos, vel, pending, tau, a_max, dt, pos_out, vel_out):
    """State once the commands already sent have acted: the latency term of the filter.

    pending (D,N,3): the commands that will still act before the next one, oldest
    first, each held for dt (for an unflown vehicle, its velocity). Integrates the
    filter's model vdot = sat((u - v) / tau, a_max) in 4 steps per period into
    pos_out, vel_out (N,3). With D = latency / dt it gives the state the next command
    meets; feed that to `separation_filter`.
    """
    n = pos.shape[0]
    tau = max(tau, 1e-3)
    h = dt / 4.0
    for i in range(n):
        for a in range(3):
            pos_out[i, a] = pos[i, a]
            vel_out[i, a] = vel[i, a]
    for q in range(pending.shape[0]):
        for i in range(n):
            for _ in range(4):
                ex = pending[q, i, 0] - vel_out[i, 0]
                ey = pending[q, i, 1] - vel_out[i, 1]
                ez = pending[q, i, 2] - vel_out[i, 2]
                e = np.sqrt(ex * ex + ey * ey + ez * ez)
                k = h / tau
                if e / tau > a_max:
                    k = h * a_max / e
                vel_out[i, 0] += k * ex
                vel_out[i, 1] += k * ey
                vel_out[i, 2] += k * ez
                for a in range(3):
                    pos_out[i, a] += h * vel_out[i, a]


def filter_commands(
    positions, velocities, commands, active=None, *, r_min=0.3, a_max=6.0, v_max=5.0,
    tau=0.4, dt=DT, margin=MARGIN,
):
    """Python front end of `separation_filter`: returns (filtered (N,3), pairs corrected).

    Defaults: r_min = 2 r_s = 0.3 m, a_max 6 m/s^2, v_max 5 m/s, tau 0.4 s (SPEC).
    """
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    vel = np.ascontiguousarray(velocities, dtype=np.float64)
    cmd = np.ascontiguousarray(commands, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), got {pos.shape}")
    if vel.shape != pos.shape or cmd.shape != pos.shape:
        raise ValueError("positions, velocities and commands must all have shape (N, 3)")
    n = pos.shape[0]
    act = np.ones(n, dtype=np.bool_) if active is None else np.asarray(active, dtype=np.bool_)
    if act.shape != (n,):
        raise ValueError(f"active must have shape ({n},), got {act.shape}")
    if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
        raise ValueError("positions and velocities must be finite")
    if not np.isfinite(cmd[act]).all():
        raise ValueError("commands of active vehicles must be finite")
    for name, val in (("r_min", r_min), ("margin", margin)):
        if not (np.isfinite(val) and val >= 0.0):
            raise ValueError(f"{name} must be finite and >= 0, got {val}")
    for name, val in (("a_max", a_max), ("v_max", v_max), ("tau", tau), ("dt", dt)):
        if not (np.isfinite(val) and val > 0.0):
            raise ValueError(f"{name} must be finite and > 0, got {val}")
    out = np.empty_like(cmd)
    k = separation_filter(
        pos, vel, cmd, act, float(r_min), float(a_max), float(v_max), float(tau), out,
        float(dt), float(margin),
    )
    return out, int(k)
