"""A recorded flight held against the simulator's truth: what each vehicle's own estimate
(what the ground station flew on) was off by, and the ring as it really was.

Truth: the JSON lines `swarmcap px4 --states` (SIH's HIL_STATE_QUATERNION) or `swarmcap sitl
--states` write, each {"wall": epoch s, "vehicles": [{"sysid", "position_enu", ...}]}, in
system-id order: the capture UAVs, then the target, as the harnesses' configurations name
them. The recording is interpolated to each truth line's wall time (ticks at ~33 Hz, truth
at 2 Hz); only lines inside the window and the recording count.
"""

from __future__ import annotations

import numpy as np

__all__ = ["estimate_error", "north_check", "truth_positions"]


def truth_positions(lines: list[dict], t0: float = -np.inf, t1: float = np.inf
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(wall (K,), positions (K, V, 3)) of the truth lines with t0 <= wall <= t1."""
    keep = [s for s in lines if t0 <= s["wall"] <= t1]
    wall = np.array([s["wall"] for s in keep], dtype=np.float64)
    if not keep:
        return wall, np.zeros((0, 0, 3))
    pos = np.array([[v["position_enu"] for v in s["vehicles"]] for s in keep],
                   dtype=np.float64)
    return wall, pos


def estimate_error(rec, lines: list[dict], t0: float = -np.inf, t1: float = np.inf
                   ) -> dict[str, dict[str, float]]:
    """Each recorded vehicle's estimate against its truth over [t0, t1] (wall s):
    {name: {"median", "p95", "max", "horizontal_median", "vertical_median"}} in m; a
    vehicle with no sample in the window is left out."""
    wall, truth = truth_positions(lines, t0, t1)
    rw = rec.wall * 1e-9
    names = [*rec.captures, rec.target]
    out = {}
    for i, name in enumerate(names):
        if i >= truth.shape[1]:
            break
        est = rec.position[:, i]
        ok = np.isfinite(est).all(axis=1)
        if ok.sum() < 2:
            continue
        inside = (wall >= rw[ok][0]) & (wall <= rw[ok][-1])
        if not inside.any():
            continue
        at = np.stack([np.interp(wall[inside], rw[ok], est[ok, a]) for a in range(3)], axis=1)
        err = at - truth[inside, i]
        d = np.linalg.norm(err, axis=1)
        out[name] = {"median": round(float(np.median(d)), 3),
                     "p95": round(float(np.percentile(d, 95)), 3),
                     "max": round(float(d.max()), 3),
                     "horizontal_median": round(float(np.median(np.linalg.norm(err[:, :2],
                                                                               axis=1))), 3),
                     "vertical_median": round(float(np.median(np.abs(err[:, 2]))), 3)}
    return out


def north_check(rec, lines: list[dict], t0: float = -np.inf, t1: float = np.inf
                ) -> dict[str, dict[str, float]]:
    """Does a vehicle that moves north (SIH's truth: its latitude grows) move north in
    PX4's own frame (its LOCAL_POSITION_NED x, which the ground station's world north is,
    less a fixed origin)? Per capture UAV over [t0, t1]: the least-squares slope of the
    estimate's northward steps on the truth's, their correlation, the metres moved north
    and south in all, and `turn_deg`, the rotation about up that best maps the truth's
    horizontal steps onto the estimate's (a frame turned by the mocap's axes or yaw shows
    as a slope far from 1 and a turn far from 0; timing jitter under load lowers the
    correlation but leaves the turn near 0)."""
    wall, truth = truth_positions(lines, t0, t1)
    rw = rec.wall * 1e-9
    out = {}
    for i, name in enumerate(rec.captures):
        est = rec.position[:, i, :2]
        ok = np.isfinite(est).all(axis=1)
        inside = (wall >= rw[ok][0]) & (wall <= rw[ok][-1]) if ok.sum() > 1 else wall < 0
        if inside.sum() < 4:
            continue
        de = np.diff(np.stack([np.interp(wall[inside], rw[ok], est[ok, a]) for a in (0, 1)],
                              axis=1), axis=0)
        dt = np.diff(truth[inside, i, :2], axis=0)
        denom = float(dt[:, 1] @ dt[:, 1])
        if denom < 1e-6:
            continue
        turn = np.arctan2(float(np.sum(dt[:, 0] * de[:, 1] - dt[:, 1] * de[:, 0])),
                          float(np.sum(dt * de)))
        out[name] = {"slope": round(float(de[:, 1] @ dt[:, 1]) / denom, 3),
                     "correlation": round(float(np.corrcoef(de[:, 1], dt[:, 1])[0, 1]), 4),
                     "turn_deg": round(float(np.degrees(turn)), 1),
                     "moved_m": round(float(np.abs(dt[:, 1]).sum()), 2)}
    return out
