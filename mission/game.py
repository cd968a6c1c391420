"""Linear-quadratic pursuit-evasion game of each pursuer against the target, batched over M.

Relative state of pursuer i: d = x_e - x_i, w = v_e - v_i (target minus pursuer),
d' = w, w' = a_e - a_p. Payoff, pursuer minimises, target maximises:

    J = 1/2 z(T)^T Qf z(T) + 1/2 int_0^T (rp |a_p|^2 - re |a_e|^2) dt,  Qf = [[s1, s2], [s2, s3]]

with isotropic weights, so the three axes decouple and share one 2 x 2 problem. Receding
horizon: the time-to-go is always the full horizon T. Stationarity gives a_p = lam_w / rp,
a_e = lam_w / re with lam_d constant, lam_w' = -lam_d, lam(T) = Qf z(T).

Two solvers of the same conditions:
- `riccati_batch`, the closed form lam(0) = P z(0), P = Phi^T (I + Qf W)^-1 Qf Phi;
- `iterative_batch`, the paper's method: controls on a grid (linear interpolation between
  nodes), forward RK4 for the state, backward RK4 for the costate, then either fixed gradient
  steps (descent for a_p, ascent for a_e) or restarted GMRES on the stationarity system.

The saddle-point controls are linear in t and RK4 integrates the resulting cubic state exactly,
so the grid's fixed point is the continuous solution: the two solvers agree to rounding.
A saddle exists iff det(I + Qf W(t)) > 0 for all 0 < t <= T; where it does not, both kernels
write zero controls and the free-motion prediction and flag it.

Long because the game's two solvers (closed form and the paper's sweeps), its existence
test and their compiled batch kernels share one set of conventions and are read together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from mission.declare import Settings, setting

FIXED = 0
KRYLOV = 1
STEP_RULES = {"fixed": FIXED, "krylov": KRYLOV}
FIXED_STEP = 0.03
RESTART = 8
DIVERGED = 1e3
TICK = 0.03

_CONVERGED = 1
_UNCONVERGED = 0
_FAILED = -1
_BISECT = 2200  # halvings from 1e308 down to one ulp of a root near 1
MAX_T = 1e9  # s: conjugate times beyond this are reported as none


@dataclass(frozen=True)
class GameWeights(Settings):
    """Isotropic game weights: terminal s1 |d|^2 + 2 s2 d.w + s3 |w|^2, controls rp, re."""

    s1: float = setting(10.0, doc="terminal weight on the distance")
    s2: float = setting(0.0, doc="terminal cross weight")
    s3: float = setting(0.0, doc="terminal weight on the relative velocity")
    rp: float = setting(1.0, gt=0, doc="pursuer's control weight")
    re: float = setting(4.0, gt=0, doc="evader's control weight")

    def as_tuple(self) -> tuple[float, float, float, float, float]:
        return float(self.s1), float(self.s2), float(self.s3), float(self.rp), float(self.re)


# --- existence: the first zero of det(I + Qf W(t)), a quartic in t ---------------------------


@njit(cache=True)
def _det_coeffs(s1, s2, s3, rp, re):
    """Ascending coefficients of det(I + Qf W(t)) = 1 + tr(Qf W) + det(Qf) det(W)."""
    g = 1.0 / rp - 1.0 / re
    c = np.empty(5)
    c[0] = 1.0
    c[1] = g * s3
    c[2] = g * s2
    c[3] = g * s1 / 3.0
    c[4] = g * g * (s1 * s3 - s2 * s2) / 12.0
    return c


@njit(cache=True)
def _polyval(c, deg, t):
    value = c[deg]
    for i in range(deg - 1, -1, -1):
        value = value * t + c[i]
    return value


@njit(cache=True)
def _first_nonpositive(c, t_max):
    """Smallest t in (0, t_max] with p(t) <= 0 for the quartic p = c (p(0) = 1), else inf.

    Exact to rounding: the real roots of each derivative, from the linear one down, split
    (0, b] into intervals where the next one is monotone, and bisection finishes each root.
    """
    deg = 4
    while deg > 0 and c[deg] == 0.0:
        deg -= 1
    if deg == 0:
        return math.inf
    bound = 0.0
    for i in range(deg):
        bound = max(bound, abs(c[i] / c[deg]))
    # Cauchy: every root has |t| < 1 + bound. A vanishing leading coefficient (s1 s3 near
    # the smallest double) overflows the bound: roots beyond MAX_T are no conjugate points
    # of any horizon a mission uses.
    b = min(t_max, 1.0 + bound, MAX_T)
    der = np.zeros((deg + 1, deg + 1))
    der[0, : deg + 1] = c[: deg + 1]
    for k in range(1, deg + 1):
        for i in range(deg + 1 - k):
            der[k, i] = (i + 1) * der[k - 1, i + 1]
    brk = np.empty(deg + 2)
    roots = np.empty(deg + 2)
    nbrk = 0
    for k in range(deg - 1, -1, -1):
        kdeg = deg - k
        nroots = 0
        lo = 0.0
        f_lo = _polyval(der[k], kdeg, lo)
        for s in range(nbrk + 1):
            hi = brk[s] if s < nbrk else b
            f_hi = _polyval(der[k], kdeg, hi)
            if k == 0 and f_hi <= 0.0:
                for _ in range(_BISECT):  # invariant: p(lo) > 0 >= p(hi)
                    mid = 0.5 * (lo + hi)
                    if mid <= lo or mid >= hi:
                        break
                    if _polyval(der[0], deg, mid) > 0.0:
                        lo = mid
                    else:
                        hi = mid
                return hi
            if k > 0 and (f_lo < 0.0) != (f_hi < 0.0):
                a, z, f_a = lo, hi, f_lo
                for _ in range(_BISECT):
                    mid = 0.5 * (a + z)
                    if mid <= a or mid >= z:
                        break
                    if (_polyval(der[k], kdeg, mid) < 0.0) == (f_a < 0.0):
                        a = mid
                    else:
                        z = mid
                roots[nroots] = 0.5 * (a + z)
                nroots += 1
            lo, f_lo = hi, f_hi
        for s in range(nroots):
            brk[s] = roots[s]
        nbrk = nroots
    return math.inf


@njit(cache=True)
def saddle_exists_nb(s1, s2, s3, rp, re, horizon):
    """det(I + Qf W(t)) > 0 on (0, horizon]: the saddle point exists for this horizon."""
    return _first_nonpositive(_det_coeffs(s1, s2, s3, rp, re), horizon) == math.inf


def conjugate_time(weights: GameWeights) -> float:
    """First time-to-go t > 0 with det(I + Qf W(t)) <= 0 (math.inf if none).

    For s2 = s3 = 0 and re < rp this is (3 / (s1 |1/rp - 1/re|))^(1/3).
    """
    return float(_first_nonpositive(_det_coeffs(*weights.as_tuple()), math.inf))


def saddle_exists(weights: GameWeights, horizon: float) -> bool:
    """True iff the game has a saddle point on a horizon of `horizon` seconds."""
    return bool(conjugate_time(weights) > horizon)


# --- closed form -------------------------------------------------------------------------------


@njit(cache=True)
def _closed_form_p(s1, s2, s3, rp, re, horizon):
    """P = Phi^T (I + Qf W)^-1 Qf Phi for time-to-go `horizon`, as (p11, p12, p21, p22)."""
    t = horizon
    g = 1.0 / rp - 1.0 / re
    w11 = g * t * t * t / 3.0
    w12 = g * t * t / 2.0
    w22 = g * t
    a11 = 1.0 + s1 * w11 + s2 * w12
    a12 = s1 * w12 + s2 * w22
    a21 = s2 * w11 + s3 * w12
    a22 = 1.0 + s2 * w12 + s3 * w22
    det = a11 * a22 - a12 * a21
    x11 = (a22 * s1 - a12 * s2) / det
    x12 = (a22 * s2 - a12 * s3) / det
    x21 = (a11 * s2 - a21 * s1) / det
    x22 = (a11 * s3 - a21 * s2) / det
    return x11, x11 * t + x12, t * x11 + x21, t * (x11 * t + x12) + x21 * t + x22


@njit(cache=True)
def riccati_batch(d0, w0, s1, s2, s3, rp, re, horizon, lead, a_p, a_e, pred, shift):
    """Closed-form saddle point for M pursuers; returns whether the saddle exists.

    d0, w0: (M, 3) target-minus-pursuer position and velocity. Writes (M, 3) outputs:
    a_p, a_e at t0; pred = d(lead) on the saddle trajectories; shift = the target's
    displacement over [0, lead] due to its equilibrium acceleration alone. Needs
    0 <= lead <= horizon. Without a saddle: a_p = a_e = shift = 0, pred = d0 + w0 lead.
    """
    m = d0.shape[0]
    if not saddle_exists_nb(s1, s2, s3, rp, re, horizon):
        for i in range(m):
            for c in range(3):
                a_p[i, c] = 0.0
                a_e[i, c] = 0.0
                pred[i, c] = d0[i, c] + w0[i, c] * lead
                shift[i, c] = 0.0
        return False
    p11, p12, p21, p22 = _closed_form_p(s1, s2, s3, rp, re, horizon)
    g = 1.0 / rp - 1.0 / re
    l2 = lead * lead / 2.0
    l3 = lead * lead * lead / 6.0
    for i in range(m):
        for c in range(3):
            d = d0[i, c]
            w = w0[i, c]
            lam_d = p11 * d + p12 * w
            lam_w = p21 * d + p22 * w
            a_p[i, c] = lam_w / rp
            a_e[i, c] = lam_w / re
            q = lam_w * l2 - lam_d * l3  # int_0^lead int_0^s lam_w, lam_w linear in t
            pred[i, c] = d + w * lead - g * q
            shift[i, c] = q / re
    return True


# --- iterative method --------------------------------------------------------------------------


@njit(cache=True)
def _rk4(d, w, b0, b1, tau, h):
    """RK4 step tau of d' = w, w' = b(t), b linear from b0 (t = 0) to b1 (t = h)."""
    bm = b0 + (b1 - b0) * (0.5 * tau / h)
    be = b0 + (b1 - b0) * (tau / h)
    k1d, k1w = w, b0
    k2d, k2w = w + 0.5 * tau * k1w, bm
    k3d, k3w = w + 0.5 * tau * k2w, bm
    k4d, k4w = w + tau * k3w, be
    return (
        d + tau / 6.0 * (k1d + 2.0 * k2d + 2.0 * k3d + k4d),
        w + tau / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w),
    )


@njit(cache=True)
def _gradient(ap, ae, d0, w0, s1, s2, s3, rp, re, h, gp, ge):
    """One sweep: forward RK4 state, backward RK4 costate, node gradients g_p, g_e."""
    n = ap.shape[0] - 1
    d = d0.copy()
    w = w0.copy()
    for k in range(n):
        for c in range(3):
            d[c], w[c] = _rk4(d[c], w[c], ae[k, c] - ap[k, c], ae[k + 1, c] - ap[k + 1, c], h, h)
    lam_d = s1 * d + s2 * w
    lam_w = s2 * d + s3 * w
    for c in range(3):
        gp[n, c] = rp * ap[n, c] - lam_w[c]
        ge[n, c] = -re * ae[n, c] + lam_w[c]
    for k in range(n - 1, -1, -1):
        for c in range(3):
            # RK4 step -h of lam_d' = 0, lam_w' = -lam_d: all four stages equal -lam_d.
            lam_w[c] += h * lam_d[c]
            gp[k, c] = rp * ap[k, c] - lam_w[c]
            ge[k, c] = -re * ae[k, c] + lam_w[c]


@njit(cache=True)
def _wdot(x, y, omega):
    """Node-weighted inner product sum_k omega_k x_k . y_k of (n + 1, 3) or (2, n + 1, 3)."""
    total = 0.0
    if x.ndim == 2:
        for k in range(omega.shape[0]):
            for c in range(3):
                total += omega[k] * x[k, c] * y[k, c]
    else:
        for b in range(x.shape[0]):
            for k in range(omega.shape[0]):
                for c in range(3):
                    total += omega[k] * x[b, k, c] * y[b, k, c]
    return total


@njit(cache=True)
def _axpy(a, x, y):
    """y += a x for (2, n + 1, 3) arrays."""
    for b in range(y.shape[0]):
        for k in range(y.shape[1]):
            for c in range(3):
                y[b, k, c] += a * x[b, k, c]


@njit(cache=True)
def _norms(r, omega):
    return math.sqrt(_wdot(r[0], r[0], omega)), math.sqrt(_wdot(r[1], r[1], omega))


@njit(cache=True)
def _solve_fixed(u, r, d0, w0, s1, s2, s3, rp, re, h, omega, tol, max_iter):
    """Descent in a_p, ascent in a_e with alpha = beta = FIXED_STEP."""
    it = 0
    r0 = 0.0
    while True:
        _gradient(u[0], u[1], d0, w0, s1, s2, s3, rp, re, h, r[0], r[1])
        it += 1
        np_, ne_ = _norms(r, omega)
        if np_ < tol and ne_ < tol:
            return it, _CONVERGED
        res = math.hypot(np_, ne_)
        if it == 1:
            r0 = res
        if not math.isfinite(res) or res > DIVERGED * r0:
            return it, _FAILED
        if it >= max_iter:
            return it, _UNCONVERGED
        for k in range(u.shape[1]):
            for c in range(3):
                u[0, k, c] -= FIXED_STEP * r[0, k, c]
                u[1, k, c] += FIXED_STEP * r[1, k, c]


@njit(cache=True)
def _solve_krylov(u, r, v, hess, cs, sn, gv, y, zero, d0, w0, s1, s2, s3, rp, re, h, omega,
                  tol, max_iter):
    """Restarted GMRES on F(u) = (g_p, g_e) = 0, F affine: one sweep per product.

    The Jacobian is diag(rp, -re) plus a term whose range is {(-f, f): f in span(1, T - t)}
    (lam_w depends on z(T) only), so the Krylov space closes after at most 4 products.
    """
    _gradient(u[0], u[1], d0, w0, s1, s2, s3, rp, re, h, r[0], r[1])
    it = 1
    np_, ne_ = _norms(r, omega)
    if np_ < tol and ne_ < tol:
        return it, _CONVERGED
    r0 = math.hypot(np_, ne_)
    m = v.shape[0] - 1
    while it < max_iter:
        beta = math.hypot(np_, ne_)
        v[0] = 0.0
        _axpy(-1.0 / beta, r, v[0])
        gv[:] = 0.0
        gv[0] = beta
        k = 0
        for j in range(m):
            if it >= max_iter - 1:  # keep one sweep to verify the update
                break
            wj = v[j + 1]
            _gradient(v[j, 0], v[j, 1], zero, zero, s1, s2, s3, rp, re, h, wj[0], wj[1])
            it += 1
            size = math.sqrt(_wdot(wj, wj, omega))
            for i in range(j + 1):
                hij = _wdot(wj, v[i], omega)
                hess[i, j] = hij
                _axpy(-hij, v[i], wj)
            hn = math.sqrt(_wdot(wj, wj, omega))
            for i in range(j):
                a = cs[i] * hess[i, j] + sn[i] * hess[i + 1, j]
                hess[i + 1, j] = -sn[i] * hess[i, j] + cs[i] * hess[i + 1, j]
                hess[i, j] = a
            den = math.hypot(hess[j, j], hn)
            if den == 0.0:
                break
            cs[j] = hess[j, j] / den
            sn[j] = hn / den
            hess[j, j] = den
            gv[j + 1] = -sn[j] * gv[j]
            gv[j] = cs[j] * gv[j]
            k = j + 1
            if abs(gv[j + 1]) < 0.25 * tol or hn <= 1e-12 * size:
                break
            wj *= 1.0 / hn
        if k == 0:
            break
        for i in range(k - 1, -1, -1):
            acc = gv[i]
            for q in range(i + 1, k):
                acc -= hess[i, q] * y[q]
            y[i] = acc / hess[i, i]
        for i in range(k):
            _axpy(y[i], v[i], u)
        _gradient(u[0], u[1], d0, w0, s1, s2, s3, rp, re, h, r[0], r[1])
        it += 1
        np_, ne_ = _norms(r, omega)
        if np_ < tol and ne_ < tol:
            return it, _CONVERGED
        res = math.hypot(np_, ne_)
        if not math.isfinite(res) or res > DIVERGED * r0:
            return it, _FAILED
    return it, _UNCONVERGED


@njit(cache=True)
def _predict(ap, ae, d0, w0, h, lead, pred, shift):
    """d(lead) and the target's own double-integrated a_e over [0, lead], on the grid."""
    n = ap.shape[0] - 1
    kf = min(int(lead / h), n - 1)
    tau = lead - kf * h
    for c in range(3):
        d, w = d0[c], w0[c]
        p, q = 0.0, 0.0
        for k in range(kf + 1):
            step = h if k < kf else tau
            d, w = _rk4(d, w, ae[k, c] - ap[k, c], ae[k + 1, c] - ap[k + 1, c], step, h)
            p, q = _rk4(p, q, ae[k, c], ae[k + 1, c], step, h)
        pred[c] = d
        shift[c] = p


@njit(cache=True)
def iterative_batch(d0, w0, s1, s2, s3, rp, re, horizon, lead, ap_grid, ae_grid, tol, max_iter,
                    rule, a_p, a_e, pred, shift, converged, iterations):
    """The paper's iterative method for M pursuers; returns whether the saddle exists.

    ap_grid, ae_grid: (M, steps + 1, 3) controls at nodes t_k = k horizon / steps, the warm
    start, updated in place with the solution. rule: FIXED (alpha = beta = FIXED_STEP) or
    KRYLOV (restarted GMRES). One iteration = one forward + backward sweep. Converged: both
    node-weighted RMS gradients sqrt(sum_k omega_k |g_k|^2), omega = trapezoid weights / T,
    below tol. Writes a_p, a_e, pred, shift (M, 3) as riccati_batch, converged (M,) bool,
    iterations (M,) int. A diverging pursuer keeps its starting grid; without a saddle nothing
    iterates and the outputs are those of riccati_batch (iterations 0, converged False).
    """
    m = d0.shape[0]
    n = ap_grid.shape[1] - 1
    h = horizon / n
    if not saddle_exists_nb(s1, s2, s3, rp, re, horizon):
        for i in range(m):
            converged[i] = False
            iterations[i] = 0
            for c in range(3):
                a_p[i, c] = 0.0
                a_e[i, c] = 0.0
                pred[i, c] = d0[i, c] + w0[i, c] * lead
                shift[i, c] = 0.0
        return False
    omega = np.full(n + 1, h / horizon)
    omega[0] *= 0.5
    omega[n] *= 0.5
    u = np.empty((2, n + 1, 3))
    r = np.empty((2, n + 1, 3))
    v = np.empty((RESTART + 1, 2, n + 1, 3))
    hess = np.zeros((RESTART + 1, RESTART))
    cs = np.empty(RESTART)
    sn = np.empty(RESTART)
    gv = np.empty(RESTART + 1)
    y = np.empty(RESTART)
    zero = np.zeros(3)
    for i in range(m):
        u[0] = ap_grid[i]
        u[1] = ae_grid[i]
        if rule == FIXED:
            it, status = _solve_fixed(u, r, d0[i], w0[i], s1, s2, s3, rp, re, h, omega, tol,
                                      max_iter)
        else:
            it, status = _solve_krylov(u, r, v, hess, cs, sn, gv, y, zero, d0[i], w0[i], s1,
                                       s2, s3, rp, re, h, omega, tol, max_iter)
        if status != _FAILED:
            ap_grid[i] = u[0]
            ae_grid[i] = u[1]
        converged[i] = status == _CONVERGED
        iterations[i] = it
        for c in range(3):
            a_p[i, c] = ap_grid[i, 0, c]
            a_e[i, c] = ae_grid[i, 0, c]
        _predict(ap_grid[i], ae_grid[i], d0[i], w0[i], h, lead, pred[i], shift[i])
    return True


# --- Python API --------------------------------------------------------------------------------


def shift_grid(grid: np.ndarray, horizon: float, dt: float) -> np.ndarray:
    """Controls on (M, steps + 1, 3) nodes resampled at t + dt; beyond T, the last interval's
    line is extrapolated. Moves a warm start one receding-horizon tick on."""
    n = grid.shape[1] - 1
    h = horizon / n
    s = np.arange(n + 1) + dt / h
    j = np.minimum(np.floor(s).astype(np.int64), n - 1)
    f = (s - j)[None, :, None]
    return (1.0 - f) * grid[:, j] + f * grid[:, j + 1]


@dataclass(frozen=True, eq=False)
class GameWarm:
    """Control grids of the last iterative solve, (M, steps + 1, 3), to pass back as warm=.

    Pays for the fixed rule (about a sixth fewer sweeps per tick); krylov needs no warm start:
    from zero controls its residual spans fewer Krylov directions than from a shifted plan.
    """

    ap: np.ndarray
    ae: np.ndarray
    horizon: float

    @property
    def steps(self) -> int:
        return self.ap.shape[1] - 1

    def advanced(self, dt: float) -> GameWarm:
        """The same plan seen dt seconds later (one receding-horizon tick)."""
        return GameWarm(shift_grid(self.ap, self.horizon, dt),
                        shift_grid(self.ae, self.horizon, dt), self.horizon)


@dataclass(frozen=True, eq=False)
class GameSolution:
    """Saddle-point accelerations (m/s^2) at t0 and predictions (m), one row per pursuer."""

    a_p: np.ndarray
    a_e: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    predicted: np.ndarray
    shift: np.ndarray
    warm: GameWarm | None


def _states(d0, w0) -> tuple[np.ndarray, np.ndarray]:
    arrays = []
    for name, value in (("d0", d0), ("w0", w0)):
        try:
            a = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a numeric array of shape (M, 3) or (3,)") from None
        if a.ndim == 1:
            a = a.reshape(1, -1)
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"{name} must have shape (M, 3) or (3,), got {np.shape(value)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite")
        arrays.append(np.ascontiguousarray(a))
    if arrays[0].shape != arrays[1].shape:
        raise ValueError(f"d0 and w0 shapes differ: {arrays[0].shape} vs {arrays[1].shape}")
    return arrays[0], arrays[1]


def _number(name: str, value) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return x


def _positive(name: str, value, integer: bool = False):
    if integer:
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
        return int(value)
    x = _number(name, value)
    if x <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return x


def solve_game(d0, w0, weights: GameWeights, horizon: float, steps: int | None = None,
               method: str = "riccati", lead: float | None = None, warm: GameWarm | None = None,
               advance: float = 0.0, tol: float = 1e-6, max_iter: int = 1000,
               step_rule: str = "krylov") -> GameSolution:
    """Solve the pursuit-evasion game for M pursuers against one target.

    d0, w0: (M, 3) or (3,) target-minus-pursuer position (m) and velocity (m/s); horizon (s),
    also the time-to-go; lead (s, default horizon) is where `predicted` = d(lead) and `shift`
    are taken. method "riccati" (closed form) or "iterative" (grid of `steps` intervals,
    default round(horizon / 0.03); step_rule "krylov" or "fixed"; tol on the RMS gradients;
    max_iter sweeps). warm: a previous solution's `warm`, moved on by `advance` seconds first.
    Where no saddle exists, converged is False and a_p = a_e = 0.
    """
    if not isinstance(weights, GameWeights):
        raise ValueError(f"weights must be a GameWeights, got {type(weights).__name__}")
    d0, w0 = _states(d0, w0)
    horizon = _positive("horizon", horizon)
    lead = horizon if lead is None else _number("lead", lead)
    if not (0.0 <= lead <= horizon):
        raise ValueError(f"lead must be in [0, horizon={horizon}], got {lead}")
    if method not in ("riccati", "iterative"):
        raise ValueError(f"unknown method {method!r}: use 'riccati' or 'iterative'")
    m = d0.shape[0]
    a_p = np.empty((m, 3))
    a_e = np.empty((m, 3))
    pred = np.empty((m, 3))
    shift = np.empty((m, 3))
    if method == "riccati":
        ok = riccati_batch(d0, w0, *weights.as_tuple(), horizon, lead, a_p, a_e, pred, shift)
        return GameSolution(a_p, a_e, np.full(m, bool(ok)), np.zeros(m, dtype=np.int64), pred,
                            shift, None)

    if step_rule not in STEP_RULES:
        raise ValueError(f"unknown step_rule {step_rule!r}: use 'krylov' or 'fixed'")
    tol = _positive("tol", tol)
    max_iter = _positive("max_iter", max_iter, integer=True)
    if warm is not None and not isinstance(warm, GameWarm):
        raise ValueError(f"warm must be a GameWarm, got {type(warm).__name__}")
    advance = _number("advance", advance)
    if advance < 0.0:
        raise ValueError(f"advance must be >= 0, got {advance}")
    if steps is None:
        steps = warm.steps if warm is not None else max(1, round(horizon / TICK))
    steps = _positive("steps", steps, integer=True)
    if warm is None:
        ap_grid = np.zeros((m, steps + 1, 3))
        ae_grid = np.zeros((m, steps + 1, 3))
    else:
        if warm.ap.shape != (m, steps + 1, 3) or warm.ae.shape != (m, steps + 1, 3):
            raise ValueError(f"warm grids have shape {warm.ap.shape}, need {(m, steps + 1, 3)}")
        if warm.horizon != horizon:
            raise ValueError(f"warm horizon {warm.horizon} differs from horizon {horizon}")
        moved = warm.advanced(advance) if advance > 0.0 else warm
        ap_grid = np.array(moved.ap, dtype=np.float64, order="C")
        ae_grid = np.array(moved.ae, dtype=np.float64, order="C")
    converged = np.empty(m, dtype=np.bool_)
    iterations = np.empty(m, dtype=np.int64)
    iterative_batch(d0, w0, *weights.as_tuple(), horizon, lead, ap_grid, ae_grid, tol, max_iter,
                    STEP_RULES[step_rule], a_p, a_e, pred, shift, converged, iterations)
    return GameSolution(a_p, a_e, converged, iterations, pred, shift,
                        GameWarm(ap_grid, ae_grid, horizon))


@njit(cache=True)
def shift_grid_kernel(grid, horizon, dt):
    """In-place `shift_grid` for compiled callers (the mission step's warm start)."""
    n = grid.shape[1] - 1
    h = horizon / n
    off = dt / h
    tail = grid[:, n - 1:, :].copy()  # the last interval, read after being overwritten
    for q in range(n + 1):
        s = q + off
        j = min(int(math.floor(s)), n - 1)
        f = s - j
        for m in range(grid.shape[0]):
            for a in range(3):
                if j == n - 1:
                    g0, g1 = tail[m, 0, a], tail[m, 1, a]
                else:
                    g0, g1 = grid[m, j, a], grid[m, j + 1, a]
                grid[m, q, a] = (1.0 - f) * g0 + f * g1
