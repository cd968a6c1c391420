"""The target's state from position fixes: a constant-velocity Kalman filter.

A non-cooperative target is seen only as positions (motion capture, world ENU). The filter
estimates position and velocity with their covariance, for the mission step (the ring
follows v_hat_target, SPEC.md section 2). Pure numpy, no I/O, no clock: every call takes
the measurement time, so irregular intervals and missed frames are just longer predictions.

Model, per axis: x = (p, v), p' = v, v' = w with w white acceleration of power spectral
density q (m^2/s^3), discretised exactly over dt:

    F = [[1, dt], [0, 1]],  Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]

A fix z = p + n, n ~ N(0, R). Outliers are gated by the Mahalanobis distance of the
innovation (chi-square, 3 degrees of freedom); after `max_rejects` gated fixes in a row the
filter re-starts on the new fix (the target really is there, or the track was wrong).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["CHI2_3DOF_999", "TargetFilter", "cv_filter_step", "cv_process_noise",
           "cv_transition"]

CHI2_3DOF_999 = 16.27  # chi-square, 3 dof, 99.9 %: gate of the innovation


def cv_transition(dt: float, dim: int = 3) -> np.ndarray:
    """F of the constant-velocity model over dt, state (p (dim), v (dim))."""
    F = np.eye(2 * dim)
    F[range(dim), range(dim, 2 * dim)] = dt
    return F


def cv_process_noise(dt: float, q: float, dim: int = 3) -> np.ndarray:
    """Q of white acceleration with spectral density q (m^2/s^3) over dt."""
    Q = np.zeros((2 * dim, 2 * dim))
    i, j = np.arange(dim), np.arange(dim, 2 * dim)
    Q[i, i] = q * dt**3 / 3
    Q[i, j] = Q[j, i] = q * dt**2 / 2
    Q[j, j] = q * dt
    return Q


@dataclass
class TargetFilter:
    """Constant-velocity Kalman filter on 3D position fixes.

    q: white-acceleration spectral density (m^2/s^3); about a^2 * tau for a target
    manoeuvring at a (m/s^2) for tau (s) at a time. Measured on a body circling at 2.5 m/s
    with 2-6 m/s^2 and 1 mm fixes at 100 Hz: q = 1 gives 0.10-0.12 m/s RMS velocity error
    without a gated fix; q = 0.1 lags (gates 1 fix in 8 at 6 m/s^2), q = 30 is noisy (0.27).
    r: position std of a fix (m).
    gate: chi-square bound on the innovation's squared Mahalanobis distance (None: off).
    v0: velocity std at the first fix (m/s). max_rejects: gated fixes in a row before a
    restart on the fix.
    """

    q: float = 1.0
    r: float = 0.002
    gate: float | None = CHI2_3DOF_999
    v0: float = 3.0
    max_rejects: int = 10

    def __post_init__(self) -> None:
        for name in ("q", "r", "v0"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"TargetFilter.{name} = {v!r}: must be a positive number")
        self.reset()

    def reset(self) -> None:
        """Forget the track: the next fix starts it."""
        self.x = np.zeros(6)
        self.P = np.eye(6)
        self.t = math.nan
        self.started = False
        self.rejects = 0  # gated fixes in a row
        self.rejected = 0  # gated fixes, whole track
        self.updates = 0
        self.nis = math.nan  # last innovation's squared Mahalanobis distance

    def start(self, t: float, z, velocity=None) -> None:
        """Start the track at fix z (3,) taken at time t."""
        self.x = np.concatenate([np.asarray(z, float),
                                 np.zeros(3) if velocity is None else np.asarray(velocity, float)])
        self.P = np.diag([self.r**2] * 3 + [self.v0**2] * 3)
        self.t = float(t)
        self.started = True
        self.rejects = 0

    def predicted(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(x (6,), P (6, 6)) at time t, the filter unchanged; t before the last fix gives
        the last estimate (no retrodiction)."""
        if not self.started:
            raise RuntimeError("TargetFilter: no fix yet")
        dt = max(0.0, float(t) - self.t)
        if dt == 0.0:
            return self.x.copy(), self.P.copy()
        F = cv_transition(dt)
        return F @ self.x, F @ self.P @ F.T + cv_process_noise(dt, self.q)

    def update(self, t: float, z, r: float | None = None) -> bool:
        """Fuse fix z (3,) taken at t (s, any clock, non-decreasing); False if gated out.
        The first fix starts the track; a fix older than the last is ignored (False)."""
        z = np.asarray(z, float)
        if not self.started:
            self.start(t, z)
            self.updates += 1
            return True
        if t < self.t:
            return False
        x, P = self.predicted(t)
        R = (self.r if r is None else r) ** 2 * np.eye(3)
        y = z - x[:3]
        S = P[:3, :3] + R
        Sinv = np.linalg.inv(S)
        d2 = float(y @ Sinv @ y)
        self.nis = d2
        if self.gate is not None and d2 > self.gate:
            self.rejects += 1
            self.rejected += 1
            if self.rejects >= self.max_rejects:
                self.start(t, z)
                return True
            return False
        K = P[:, :3] @ Sinv
        self.x = x + K @ y
        # Joseph form: stays symmetric positive definite at any gain.
        IKH = np.eye(6)
        IKH[:, :3] -= K
        self.P = IKH @ P @ IKH.T + K @ R @ K.T
        self.t = float(t)
        self.rejects = 0
        self.updates += 1
        return True

    def estimate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position (3,), velocity (3,), covariance (6, 6)) predicted to t."""
        x, P = self.predicted(t)
        return x[:3], x[3:], P


@njit(cache=True)
def cv_filter_step(x, P, z, dt, q, r):
    """The same filter, per axis and without the gate, for the compiled simulator: one
    predict (dt) and update on the fix z (3,), in place. x (3, 2): (p, v) per axis;
    P (3, 3): (P_pp, P_pv, P_vv) per axis; an all-zero P starts the track on z (velocity
    zero, std v0 = 3 m/s)."""
    for a in range(3):
        if P[a, 0] == 0.0 and P[a, 2] == 0.0:
            x[a, 0] = z[a]
            x[a, 1] = 0.0
            P[a, 0] = r * r
            P[a, 1] = 0.0
            P[a, 2] = 9.0
            continue
        # predict
        x[a, 0] += dt * x[a, 1]
        pp = P[a, 0] + 2.0 * dt * P[a, 1] + dt * dt * P[a, 2] + q * dt ** 3 / 3.0
        pv = P[a, 1] + dt * P[a, 2] + q * dt * dt / 2.0
        vv = P[a, 2] + q * dt
        # update
        s = pp + r * r
        k0 = pp / s
        k1 = pv / s
        e = z[a] - x[a, 0]
        x[a, 0] += k0 * e
        x[a, 1] += k1 * e
        P[a, 0] = (1.0 - k0) * pp
        P[a, 1] = (1.0 - k0) * pv
        P[a, 2] = vv - k1 * pv
