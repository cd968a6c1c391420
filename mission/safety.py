"""Separation safety filter: adjust velocity commands so no pair comes closer than r_min.

Why: the paper's avoidance term acts inside 0.6 m, shorter than the braking distance at
5 m/s, and the vehicles follow a velocity command only with lag. The filter sits after
either mission method and before the vehicle link, every control period dt.

Vehicle model (the filter's own): vdot = sat((u - v) / tau, a_max), a first-order
velocity lag with bounded acceleration. Latency is not in it: pass the state at the time
the command takes effect, e.g. from `predict_state` with the commands still in flight.

Rule, per pair (i, j), with y = d - (r_min + margin), n = (x_i - x_j) / d, closing speed
s = -n . (v_i - v_j), opening acceleration A = n . (a_i - a_j) under the commands:

    S(y) = sqrt((a_b dt)^2 + 2 a_b y) - a_b dt  (y >= 0),  y / dt  (y < 0)
    h = S(y) - s                     closing speed below the braking curve: h >= 0 safe
    s' = s - beta tau A,  beta = 1 - exp(-dt / tau)       the lag over one period
    h' >= (1 - beta) h  if h >= 0,  h' >= 0  if h < 0     =>   A >= A_req(d, s)

S(y) is the fastest closing from which holding one period and then braking at a_b stops
within y; below y = 0 it asks for separation. a_b = BRAKE_SHARE * a_max per active
vehicle in the pair (an inactive one is assumed to keep its velocity and brakes nothing),
so a pair riding the curve needs half of each vehicle's acceleration, and the rest is
left for other neighbours and for model error.

Guarantee (for the model): if every pair starts with h >= 0 and every tick meets its
constraint, h stays >= 0, so S(y) >= s at every tick, hence s dt <= y, and the distance
never falls below r_min + margin - a_max dt^2 (5 mm at 6 m/s^2, 33 Hz). The prediction
of s' is exact while the lag is unsaturated and within 4 % of the increment when
saturated; margin (default 5 cm) takes that, the in-period curvature and noise.

Resolution: the constraints are met in a few Gauss-Seidel passes over the pairs that can
bind. A violated pair asks each active vehicle for half the missing acceleration (all of
it from the active one against an inactive obstacle; what one cannot give, the other
takes). A vehicle gives it by setting its along-n velocity error to alpha tau and
shrinking its sideways error just enough to stay unsaturated (braking first) and inside
|u| <= v_max: speed saturation is part of each step and never undoes a correction; a
pair neither vehicle can give more waits until one of their commands changes. Pairs are
found by a sweep over the vehicles sorted by x, so those beyond the largest screen radius
are never visited; pairs beyond their own screen radius, or whose requirement no command
can miss, cost one distance test. When no pair is at risk the commands pass unchanged
(after saturation to v_max). Coincident vehicles (d < 1e-9 m) are pushed apart along +x
for the lower index.

Obstacles (inactive rows: the target, a vehicle out of the mission) are taken to keep
their velocity; with surge > 0, a vehicle heading at one and gaining on it counts up to
surge more closing speed (min(surge, its own speed toward it, the closing speed)): what
the obstacle adds by braking or turning toward it before the vehicle's command acts (the
mission passes the target's 4 m/s^2 over the vehicle's dead time). A vehicle keeping its
place while an obstacle comes at it, or following one at its speed, is not charged.

Where the guarantee ends: model error (tau, a_max, gain) beyond what margin and the
braking share absorb; obstacles that accelerate beyond surge; crowds that no commands can
separate (more than one pass budget, or more vehicles than the ring holds): such pairs
are left violated and counted by `constraint_violations`.

Long because the separation filter is one constrained problem: its constraints, solver
and the compiled kernel that runs both are read together.
"""

import numpy as np
from numba import njit

__all__ = [
    "BRAKE_SHARE",
    "MAX_PASSES",
    "MIN_PASSES",
    "PASS_WORK",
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
MAX_PASSES = 40  # Gauss-Seidel passes over the pairs that can bind, at most ...
PASS_WORK = 60000  # ... and no more than this many pair visits, but ...
MIN_PASSES = 8  # ... at least this many passes
DT = 0.03  # control period (s), SPEC
MARGIN = 0.05  # metres kept beyond r_min: discretisation, measurement noise
_COINCIDENT = 1e-9  # metres
_TOL = 1e-9  # m/s^2 of opening acceleration missed before a pair is corrected
_SLACK = 1e-3  # m/s^2 a correction overshoots by, so that the passes settle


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


@njit(cache=True, error_model="numpy", inline="always")
def _screen_radius(sp, c, keep, a_max, tau, dt, a_lo, t_b, h1):
    """The screen's distance at closing speed sp >= 0 for c active vehicles in the pair:
    a pair at least this far apart cannot bind this period, whatever the commands."""
    ct = a_max * c * tau
    k = ct + a_lo * c * t_b * sp / (sp + ct + 1e-12)
    return keep + (2.0 * sp + k) * dt + (sp + k) * (sp + k) * h1 * (1.5 - 0.5 * c)


@njit(cache=True, error_model="numpy", inline="always")
def _screen_bound(sp, keep, a_max, tau, dt, a_lo, t_b, h1):
    """Above the screen radius of any pair closing at most sp (one or two active)."""
    r = max(_screen_radius(sp, 1.0, keep, a_max, tau, dt, a_lo, t_b, h1),
            _screen_radius(sp, 2.0, keep, a_max, tau, dt, a_lo, t_b, h1))
    return r * (1.0 + 1e-9) + 1e-9


@njit(cache=True, error_model="numpy", inline="always")
def _surge(nx, ny, nz, vx, vy, vz, i, j, i_active, s, surge):
    """Closing speed added to a pair of one vehicle and one obstacle closing at s: the
    obstacle may have braked or turned toward the vehicle by `surge` before the
    vehicle's command acts. It counts while the vehicle itself heads at the obstacle and
    gains on it, up to the smaller of those speeds (a vehicle keeping its place on a ring
    the obstacle moves in, or following it at its speed, is not the one closing)."""
    if i_active:
        own = -(nx * vx[i] + ny * vy[i] + nz * vz[i])
    else:
        own = nx * vx[j] + ny * vy[j] + nz * vz[j]
    return max(min(surge, own, s), 0.0)


@njit(cache=True, error_model="numpy", inline="always")
def _screened_in(px, py, pz, vx, vy, vz, na, i, j, keep, a_max, tau, dt, a_lo, t_b, h1,
                 surge):
    """The pair screen's test (1) for i < j: True if the pair may bind this period."""
    dx = px[i] - px[j]
    dy = py[i] - py[j]
    dz = pz[i] - pz[j]
    d = np.sqrt(dx * dx + dy * dy + dz * dz)
    near = d < _COINCIDENT
    s = -(dx * (vx[i] - vx[j]) + dy * (vy[i] - vy[j]) + dz * (vz[i] - vz[j])) / (
        _COINCIDENT if near else d
    )
    c = na[i] + na[j]
    if c == 1.0:
        s += surge  # the most _surge adds
    sp = s if s > 0.0 else 0.0
    r = _screen_radius(sp, c, keep, a_max, tau, dt, a_lo, t_b, h1)
    return (c > 0.0) and (near or d < r)


@njit(cache=True, error_model="numpy")
def separation_filter(pos, vel, cmd, active, r_min, a_max, v_max, tau, out, dt=DT, margin=MARGIN,
                      surge=0.0):
    """Filter velocity commands for separation; returns the number of pairs corrected.

    pos, vel (N,3): measured positions (m) and velocities (m/s), world frame.
    cmd (N,3): desired velocity commands. active (N,) bool: commands of inactive vehicles
    are copied unchanged, but they stay obstacles (assumed to keep their velocity).
    r_min: separation to keep (m). a_max: vehicle acceleration limit (m/s^2).
    v_max: speed limit; active commands are saturated to it. tau: velocity-lag time
    constant (s), > 0. dt: control period (s). margin: metres kept beyond r_min.
    surge: closing speed (m/s) an obstacle may add toward a vehicle gaining on it (see
    the module docstring; 0: obstacles keep their velocity).
    out (N,3): filtered commands (may alias cmd). With latency, pass the state at the
    time this command takes effect (`predict_state`). Inputs must be finite. From
    Python pass every argument (numba dispatches omitted defaults slowly), or use
    `filter_commands`.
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
    # Pair screen. (1) Over the pairs the sweep (0) below visits: distance d and closing
    # speed s; with
    # c = a_max (number of active vehicles), the most closing acceleration any commands
    # give, a pair cannot bind if, with s+ = max(s, 0),
    #   d >= keep + (2 s+ + K) dt + (s+ + K)^2 / (2 a_b),
    #   K = c tau + a_b dt s+ / (beta (s+ + c tau))
    # (then S(y - s dt) >= s + K, and by the concavity of S the requirement is below -c).
    # (2) Exact requirement for the rest; keep those above -c.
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
    # (0) Sweep: vehicles sorted by x; a pair farther apart than the screen radius at the
    # largest closing speed it can have (s+ <= |v_i| + the fastest speed) is never
    # visited, so the pairwise work grows with the neighbours, not with N^2.
    speed = np.empty(n)
    v_big = 0.0
    for i in range(n):
        speed[i] = np.sqrt(vx[i] * vx[i] + vy[i] * vy[i] + vz[i] * vz[i])
        v_big = max(v_big, speed[i])
    order = np.argsort(px)
    m_max = n * (n - 1) // 2  # only the used part of this is ever touched
    keys = np.empty(m_max, dtype=np.int64)  # survivors, as lo * n + hi
    m1 = 0
    for a in range(n):
        i = order[a]
        rb = _screen_bound(speed[i] + v_big + surge, keep, a_max, tau, dt, a_lo, t_b, h1)
        rb2 = rb * rb
        for b in range(a + 1, n):
            j = order[b]
            if px[j] - px[i] > rb:
                break
            dx = px[i] - px[j]
            dy = py[i] - py[j]
            dz = pz[i] - pz[j]
            if dx * dx + dy * dy + dz * dz >= rb2:
                continue
            lo, hi = (i, j) if i < j else (j, i)
            if _screened_in(px, py, pz, vx, vy, vz, na, lo, hi, keep, a_max, tau, dt, a_lo,
                            t_b, h1, surge):
                keys[m1] = lo * n + hi
                m1 += 1
    keys = np.sort(keys[:m1])  # the pairs in (i, j) order, as a full scan finds them
    slope = 1.0 / dt
    pi = np.empty(m1, dtype=np.int32)
    pj = np.empty(m1, dtype=np.int32)
    geo = np.empty((m1, 4))  # nx, ny, nz, required opening acceleration
    m = 0
    for q0 in range(m1):
        i = keys[q0] // n
        j = keys[q0] % n
        dx = px[i] - px[j]
        dy = py[i] - py[j]
        dz = pz[i] - pz[j]
        d = np.sqrt(dx * dx + dy * dy + dz * dz)
        if d < _COINCIDENT:
            nx, ny, nz = 1.0, 0.0, 0.0
        else:
            nx, ny, nz = dx / d, dy / d, dz / d
        s = -(nx * (vx[i] - vx[j]) + ny * (vy[i] - vy[j]) + nz * (vz[i] - vz[j]))
        c = na[i] + na[j]
        if c == 1.0:
            s += _surge(nx, ny, nz, vx, vy, vz, i, j, active[i], s, surge)
        a_b = a_lo * c
        v0 = a_b * dt
        v02 = v0 * v0
        ta = 2.0 * a_b
        y = d - keep
        s_l = np.sqrt(v02 + ta * y) - v0 if y >= 0.0 else y * slope
        y1 = y - s * dt
        s_1 = np.sqrt(v02 + ta * y1) - v0 if y1 >= 0.0 else y1 * slope
        gap = s_l - s
        s_next = s_1 - (1.0 - beta) * (gap if gap > 0.0 else 0.0)
        areq = (s - s_next) / (beta * tau)
        if areq <= -a_max * c:  # no command can make this pair bind
            continue
        pi[m] = i
        pj[m] = j
        geo[m, 0] = nx
        geo[m, 1] = ny
        geo[m, 2] = nz
        geo[m, 3] = areq
        m += 1
    hit = np.zeros(m, dtype=np.bool_)
    stamp = np.zeros(n, dtype=np.int64)  # step at which each vehicle's command last changed
    seen = np.full(m, -1, dtype=np.int64)  # step at which each pair was last found met
    step = 0
    passes = min(MAX_PASSES, max(MIN_PASSES, PASS_WORK // max(m, 1)))
    for _ in range(passes):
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
            e += _SLACK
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
            if e - got <= _TOL or got <= _TOL:  # met, or nothing more to give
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
def constraint_violations(pos, vel, out, active, r_min, a_max, tau, tol, dt=DT, margin=MARGIN,
                          surge=0.0):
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
            if na == 1:
                s += _surge(nx, ny, nz, vel[:, 0], vel[:, 1], vel[:, 2], i, j, active[i], s,
                            surge)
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
