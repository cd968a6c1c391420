"""Plain-numpy versions of the game solvers of `mission.game`, vectorised over pursuers.

A test oracle and the baseline of the numba-vs-numpy benchmark. Same conditions, same outputs,
same step rule (restarted GMRES, pursuers in lockstep), but no shared numerics: existence comes
from numpy.roots, P from numpy.linalg, and every sweep is an explicit RK4 over (M, 3) arrays.
"""

from __future__ import annotations

import numpy as np

from mission.game import DIVERGED, RESTART, GameWeights


def saddle_numpy(weights: GameWeights, horizon: float) -> bool:
    """No real root of det(I + Qf W(t)) in (0, horizon]."""
    s1, s2, s3, rp, re = weights.as_tuple()
    g = 1.0 / rp - 1.0 / re
    roots = np.roots([g * g * (s1 * s3 - s2 * s2) / 12.0, g * s1 / 3.0, g * s2, g * s3, 1.0])
    real = roots[np.abs(roots.imag) <= 1e-7 * np.maximum(1.0, np.abs(roots))].real
    return not np.any((real > 0.0) & (real <= horizon))


def p_matrix(weights: GameWeights, tgo: float) -> np.ndarray:
    """P(tgo) = Phi^T (I + Qf W)^-1 Qf Phi, so that lam = P z."""
    s1, s2, s3, rp, re = weights.as_tuple()
    g = 1.0 / rp - 1.0 / re
    qf = np.array([[s1, s2], [s2, s3]])
    w = g * np.array([[tgo**3 / 3.0, tgo**2 / 2.0], [tgo**2 / 2.0, tgo]])
    phi = np.array([[1.0, tgo], [0.0, 1.0]])
    return phi.T @ np.linalg.solve(np.eye(2) + qf @ w, qf) @ phi


def _no_saddle(d0, w0, lead):
    zero = np.zeros_like(d0)
    return zero, zero.copy(), d0 + w0 * lead, zero.copy()


def riccati_numpy(d0, w0, weights: GameWeights, horizon: float, lead: float):
    """Closed form for (M, 3) states: (a_p, a_e, pred, shift, saddle), as `riccati_batch`."""
    if not saddle_numpy(weights, horizon):
        return (*_no_saddle(d0, w0, lead), False)
    p = p_matrix(weights, horizon)
    lam_d = p[0, 0] * d0 + p[0, 1] * w0
    lam_w = p[1, 0] * d0 + p[1, 1] * w0
    q = lam_w * lead**2 / 2.0 - lam_d * lead**3 / 6.0
    g = 1.0 / weights.rp - 1.0 / weights.re
    return lam_w / weights.rp, lam_w / weights.re, d0 + w0 * lead - g * q, q / weights.re, True


def _rk4(d, w, b0, b1, tau, h):
    """RK4 step tau of d' = w, w' = b, b linear from b0 (t = 0) to b1 (t = h)."""
    bm = b0 + (b1 - b0) * (0.5 * tau / h)
    be = b0 + (b1 - b0) * (tau / h)
    k2d = w + 0.5 * tau * b0
    k3d = w + 0.5 * tau * bm
    k4d = w + tau * bm
    return (d + tau / 6.0 * (w + 2.0 * k2d + 2.0 * k3d + k4d),
            w + tau / 6.0 * (b0 + 4.0 * bm + be))


def _gradients(u, d0, w0, weights: GameWeights, h):
    """One sweep for all pursuers: u (M, 2, n + 1, 3) controls -> (g_p, g_e) like u."""
    s1, s2, s3, rp, re = weights.as_tuple()
    n = u.shape[2] - 1
    b = u[:, 1] - u[:, 0]
    d, w = d0, w0
    for k in range(n):
        d, w = _rk4(d, w, b[:, k], b[:, k + 1], h, h)
    lam_d = s1 * d + s2 * w
    lam_w = s2 * d + s3 * w
    lam = np.empty_like(b)
    lam[:, n] = lam_w
    for k in range(n - 1, -1, -1):
        slope = -lam_d  # RK4 step -h of lam_w' = -lam_d: four equal stages
        lam_w = lam_w + (-h) / 6.0 * (slope + 2.0 * slope + 2.0 * slope + slope)
        lam[:, k] = lam_w
    g = np.empty_like(u)
    g[:, 0] = rp * u[:, 0] - lam
    g[:, 1] = -re * u[:, 1] + lam
    return g


def _wdot(x, y, omega):
    return np.einsum("mbkc,mbkc,k->m", x, y, omega)


def _norms(r, omega):
    return (np.sqrt(np.einsum("mkc,mkc,k->m", r[:, 0], r[:, 0], omega)),
            np.sqrt(np.einsum("mkc,mkc,k->m", r[:, 1], r[:, 1], omega)))


def _krylov(u, d0, w0, weights, h, omega, tol, max_iter):
    """Restarted GMRES, as `mission.game._solve_krylov`, all pursuers in lockstep."""
    m_count = u.shape[0]
    m = RESTART
    col = (slice(None), None, None, None)
    r = _gradients(u, d0, w0, weights, h)
    it = np.ones(m_count, dtype=np.int64)
    np_, ne_ = _norms(r, omega)
    conv = (np_ < tol) & (ne_ < tol)
    r0 = np.hypot(np_, ne_)
    failed = np.zeros(m_count, dtype=bool)
    stalled = np.zeros(m_count, dtype=bool)
    zero = np.zeros_like(d0)
    while True:
        live = ~conv & ~failed & ~stalled & (it < max_iter)
        if not live.any():
            break
        beta = np.where(live, np.hypot(np_, ne_), 1.0)
        v = np.zeros((m + 1, *u.shape))
        v[0] = np.where(live[col], -r / beta[col], 0.0)
        hess = np.zeros((m_count, m + 1, m))
        cs = np.zeros((m_count, m))
        sn = np.zeros((m_count, m))
        gv = np.zeros((m_count, m + 1))
        gv[:, 0] = beta
        k = np.zeros(m_count, dtype=np.int64)
        arn = live.copy()
        for j in range(m):
            arn &= it < max_iter - 1
            if not arn.any():
                break
            wj = _gradients(v[j], zero, zero, weights, h)
            it[arn] += 1
            size = np.sqrt(_wdot(wj, wj, omega))
            for i in range(j + 1):
                hij = _wdot(wj, v[i], omega)
                hess[:, i, j] = hij
                wj -= hij[col] * v[i]
            hn = np.sqrt(_wdot(wj, wj, omega))
            for i in range(j):
                a = cs[:, i] * hess[:, i, j] + sn[:, i] * hess[:, i + 1, j]
                hess[:, i + 1, j] = -sn[:, i] * hess[:, i, j] + cs[:, i] * hess[:, i + 1, j]
                hess[:, i, j] = a
            den = np.hypot(hess[:, j, j], hn)
            ok = arn & (den > 0.0)
            safe = np.where(ok, den, 1.0)
            cs[:, j] = np.where(ok, hess[:, j, j] / safe, 0.0)
            sn[:, j] = np.where(ok, hn / safe, 0.0)
            hess[:, j, j] = np.where(ok, den, hess[:, j, j])
            gv[:, j + 1] = np.where(ok, -sn[:, j] * gv[:, j], gv[:, j + 1])
            gv[:, j] = np.where(ok, cs[:, j] * gv[:, j], gv[:, j])
            k = np.where(ok, j + 1, k)
            arn = ok & (np.abs(gv[:, j + 1]) >= 0.25 * tol) & (hn > 1e-12 * size)
            v[j + 1] = np.where(arn[col], wj / np.where(arn, hn, 1.0)[col], 0.0)
        y = np.zeros((m_count, m))
        for i in range(m - 1, -1, -1):
            sel = i < k
            if sel.any():
                acc = gv[sel, i] - np.sum(hess[sel, i, i + 1:] * y[sel, i + 1:], axis=1)
                y[sel, i] = acc / hess[sel, i, i]
        stalled |= live & (k == 0)
        upd = live & (k > 0)
        u += np.einsum("mj,jmbkc->mbkc", y, v[:m])
        r_new = _gradients(u, d0, w0, weights, h)
        r = np.where(upd[col], r_new, r)
        it[upd] += 1
        np_new, ne_new = _norms(r_new, omega)
        np_ = np.where(upd, np_new, np_)
        ne_ = np.where(upd, ne_new, ne_)
        conv |= upd & (np_ < tol) & (ne_ < tol)
        res = np.hypot(np_, ne_)
        failed |= upd & ~conv & (~np.isfinite(res) | (res > DIVERGED * r0))
    return it, conv, failed


def _predict(ap, ae, d0, w0, h, lead):
    n = ap.shape[1] - 1
    kf = min(int(lead / h), n - 1)
    tau = lead - kf * h
    d, w = d0, w0
    p = q = np.zeros_like(d0)
    for k in range(kf + 1):
        step = h if k < kf else tau
        d, w = _rk4(d, w, ae[:, k] - ap[:, k], ae[:, k + 1] - ap[:, k + 1], step, h)
        p, q = _rk4(p, q, ae[:, k], ae[:, k + 1], step, h)
    return d, p


def iterative_numpy(d0, w0, weights: GameWeights, horizon: float, steps: int, lead: float,
                    ap_grid, ae_grid, tol: float, max_iter: int):
    """Iterative method (GMRES rule) for (M, 3) states, grids (M, steps + 1, 3) in place.

    Returns (a_p, a_e, pred, shift, converged, iterations), as `iterative_batch`.
    """
    m_count = d0.shape[0]
    if not saddle_numpy(weights, horizon):
        return (*_no_saddle(d0, w0, lead), np.zeros(m_count, dtype=bool),
                np.zeros(m_count, dtype=np.int64))
    h = horizon / steps
    omega = np.full(steps + 1, h / horizon)
    omega[[0, -1]] *= 0.5
    u = np.stack((ap_grid, ae_grid), axis=1)
    start = u.copy()
    it, conv, failed = _krylov(u, d0, w0, weights, h, omega, tol, max_iter)
    u[failed] = start[failed]
    ap_grid[...] = u[:, 0]
    ae_grid[...] = u[:, 1]
    pred, shift = _predict(ap_grid, ae_grid, d0, w0, h, lead)
    return ap_grid[:, 0].copy(), ae_grid[:, 0].copy(), pred, shift, conv, it
