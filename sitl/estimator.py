"""The simulated EKF2 with external vision (EV) as its position source: no I/O, no physics.

PX4 flies indoors on a motion-capture or VIO pose sent as VISION_POSITION_ESTIMATE or
ODOMETRY, with EKF2_GPS_CTRL = 0 and EKF2_EV_CTRL bit 1 (horizontal position), bit 2
(vertical, with EKF2_HGT_REF = 3) and bit 8 (yaw). The model: the estimate is the last
vision sample propagated to now by the IMU, i.e. by the true motion since the sample's
time (an ideal IMU), rotated by the heading error when the heading comes from vision. So
an error in what the ground station sends (an offset, a scale, a wrong quaternion) is
what the vehicle believes, and since it flies on the estimate, it moves the real vehicle.

Timing, from PX4's EKF (src/modules/ekf2/EKF/common.h: EV_MAX_INTERVAL = 200 ms;
aid_sources/external_vision/ev_control.cpp): fusion starts once two samples arrive less
than EV_MAX_INTERVAL apart, and stops when the newest sample is older than
2 EV_MAX_INTERVAL = 0.4 s. Simplification: at that point the local position is declared
invalid at once (PX4 dead-reckons on the IMU, drifting, until its position checks fail),
which is the conservative side for a ground station. A sample is valid at its stamp
minus EKF2_EV_DELAY; the simulated vehicle stamps samples with their arrival, as PX4 does
without a converged TIMESYNC (sitl.sim_vehicle), so the mocap's and the link's latency
are compensated by EKF2_EV_DELAY alone (the parameter is the measurement's lag behind the
IMU); a stamp in the future or older than MAX_STAMP_AGE is replaced by the arrival. Not
modelled: the innovation gate (EKF2_EVP_GATE: PX4 would reject a single large outlier),
vision velocity fusion (bit 4), noise weighting, the EV-to-NED frame rotation estimate of
LOCAL_FRD poses without EV yaw (their frame is taken as the local NED frame as it is).

Frames: positions world ENU (m) unless named _ned; yaws NED (rad from north, clockwise).
The heading error e = yaw_estimated - yaw_true; a command the controller computes in its
(estimated) frame is flown rotated by +e about up in the true frame (derivation: a
vehicle facing north that believes it faces east (e = +90 deg) tilts to its left to go
"north" and goes west), and the estimated velocity is the true one rotated by -e.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from mission.frames import ned_to_enu, wrap_pi

__all__ = ["EV_MAX_INTERVAL", "EV_TIMEOUT", "MAX_STAMP_AGE", "VisionEstimator", "rotate_up",
           "vision_mode"]

EV_MAX_INTERVAL = 0.2  # s: PX4 EKF's longest gap between samples to start fusion
EV_TIMEOUT = 2 * EV_MAX_INTERVAL  # s: newest sample older than this: fusion stops
MAX_STAMP_AGE = 0.5  # s: older (or future) timestamps are replaced by the arrival time
HISTORY = 1.0  # s of truth kept to propagate delayed samples

EV_HPOS, EV_VPOS, EV_VEL, EV_YAW = 1, 2, 4, 8  # EKF2_EV_CTRL bits
HGT_REF_VISION = 3


def rotate_up(v, angle: float) -> np.ndarray:
    """v (ENU) rotated by `angle` (rad, counter-clockwise seen from above) about up."""
    c, s = math.cos(angle), math.sin(angle)
    x, y, z = (float(a) for a in v)
    return np.array([c * x - s * y, s * x + c * y, z])


def vision_mode(params) -> bool:
    """Whether EKF2's position comes from vision: GPS not fused, EV horizontal position on."""
    return int(params["EKF2_GPS_CTRL"]) == 0 and bool(int(params["EKF2_EV_CTRL"]) & EV_HPOS)


class VisionEstimator:
    """Vision fusion state of one vehicle; `record()` the truth every physics step and feed
    `sample()` the vision messages, both with the autopilot's time (s since boot)."""

    def __init__(self) -> None:
        self._hist: deque[tuple[float, np.ndarray, float]] = deque()
        self.samples = 0  # vision samples accepted
        self.ignored = 0  # vision messages not usable (bad frame, NaN, estimator type)
        self.last_arrival = -math.inf  # autopilot time of the newest sample's arrival
        self.last_sample_time = -math.inf  # its time of validity (stamp - EKF2_EV_DELAY)
        self._prev_arrival = -math.inf
        self.fusing = False
        self._vis_enu: np.ndarray | None = None  # last sample, local frame in ENU axes
        self._anchor: np.ndarray | None = None  # true world position at the sample's time
        self.yaw_error = 0.0  # rad, estimated - true (NED yaw)

    # ------------------------------------------------------------------ inputs

    def record(self, t: float, pos_enu, yaw_true: float) -> None:
        """The truth after a physics step at time t."""
        self._hist.append((t, np.array(pos_enu, dtype=np.float64), float(yaw_true)))
        while self._hist and self._hist[0][0] < t - HISTORY:
            self._hist.popleft()

    def sample(self, now: float, stamp: float | None, pos_ned, yaw: float | None,
               params) -> bool:
        """A vision pose: stamp (s, autopilot time, None = unknown), position in the local
        NED frame (m), yaw (rad, NED; None or NaN = none). False if it is unusable."""
        pos = np.asarray(pos_ned, dtype=np.float64)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            self.ignored += 1
            return False
        if stamp is None or not now - MAX_STAMP_AGE <= stamp <= now + 1e-3:
            stamp = now
        t_s = min(stamp, now) - float(params["EKF2_EV_DELAY"]) * 1e-3
        self.last_sample_time = t_s
        true_pos, true_yaw = self.truth_at(t_s)
        self._prev_arrival, self.last_arrival = self.last_arrival, now
        self.samples += 1
        self._vis_enu = ned_to_enu(pos)
        self._anchor = true_pos
        ctrl = int(params["EKF2_EV_CTRL"])
        if ctrl & EV_YAW:
            if yaw is not None and math.isfinite(yaw):
                self.yaw_error = wrap_pi(yaw - true_yaw)
        else:
            self.yaw_error = 0.0
        if self.last_arrival - self._prev_arrival < EV_MAX_INTERVAL:
            self.fusing = True
        return True

    def update(self, now: float, params) -> None:
        """Timeouts: fusion stops when the newest sample is older than EV_TIMEOUT."""
        if now - self.last_arrival > EV_TIMEOUT:
            self.fusing = False
        if not int(params["EKF2_EV_CTRL"]) & EV_YAW:
            self.yaw_error = 0.0

    # ------------------------------------------------------------------ outputs

    def truth_at(self, t: float) -> tuple[np.ndarray, float]:
        """True position and yaw at time t (linear between records; clamped)."""
        h = self._hist
        if not h:
            return np.zeros(3), 0.0
        if t >= h[-1][0]:
            return h[-1][1].copy(), h[-1][2]
        if t <= h[0][0]:
            return h[0][1].copy(), h[0][2]
        for i in range(len(h) - 1, 0, -1):
            t0, p0, y0 = h[i - 1]
            if t0 <= t:
                t1, p1, y1 = h[i]
                a = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
                return p0 + a * (p1 - p0), wrap_pi(y0 + a * wrap_pi(y1 - y0))
        return h[0][1].copy(), h[0][2]

    def position(self, spawn, true_pos, params) -> np.ndarray:
        """Estimated world ENU position (spawn + the local estimate): the last sample plus
        the true displacement since, as the IMU sees it (rotated by -yaw_error)."""
        true_pos = np.asarray(true_pos, dtype=np.float64)
        if self._vis_enu is None:
            return true_pos.copy()
        est = np.asarray(spawn, dtype=np.float64) + self._vis_enu + rotate_up(
            true_pos - self._anchor, -self.yaw_error)
        vertical = (int(params["EKF2_EV_CTRL"]) & EV_VPOS
                    and int(params["EKF2_HGT_REF"]) == HGT_REF_VISION)
        if not vertical:  # height from the barometer: true
            est[2] = true_pos[2]
        return est
