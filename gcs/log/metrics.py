"""The capture metrics of a recorded flight, measured as `swarmcap eval` measures an episode.

`flight_metrics` (pure, from a gcs.log.reader.Recording): success (the target captured),
capture time, path length per capture UAV until capture (or the end), minimum pairwise
separation over the capture UAVs still in the mission and the target, collisions (pairs
closer than the flight's minimum separation), the ring's wobble (`ring_wobble`: each UAV's
RMS distance-to-target variation over the last WOBBLE_WINDOW s); and what only a real
flight has: time per phase and mode, loop timing, telemetry age, safety-filter
corrections, events.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections import Counter

import numpy as np

from gcs.log.reader import Recording
from mission.capture import PHASE_NAMES, PIPELINE, gap_error

MAX_COLLISIONS_LISTED = 20
WOBBLE_WINDOW = 30.0  # s at the end of a flight over which the ring wobble is measured


def timeline(rec: Recording) -> np.ndarray:
    """(K,) time of each tick, s: the mission time, or, where it restarts (several control
    runs in one recording), the first tick's plus the log-time offset."""
    t = np.asarray(rec.t, float)
    if len(t) < 2 or np.all(np.diff(t) > 0):
        return t
    return t[0] + (rec.wall - rec.wall[0]) / 1e9


def _durations(tp: np.ndarray, dt: float) -> np.ndarray:
    """(K,) time each tick stands for: up to the next one (dt for the last, or a step back)."""
    d = np.append(np.diff(tp), dt)
    return np.where(d > 0, d, dt)


def valid_mask(rec: Recording) -> np.ndarray:
    """(K, V): the vehicle counts at that tick (a capture UAV still in the mission, a
    finite position; the target whenever its position is known)."""
    ok = np.isfinite(rec.position).all(2)
    ok[:, : rec.n] &= rec.active
    return ok


def pair_distances(rec: Recording) -> tuple[list[tuple[int, int]], np.ndarray]:
    """Every vehicle pair (i < j, the target last) and (K, P) distances, NaN where one of
    the two does not count."""
    v = len(rec.names)
    pairs = list(itertools.combinations(range(v), 2))
    ok = valid_mask(rec)
    d = np.full((len(rec), len(pairs)), np.nan)
    for q, (i, j) in enumerate(pairs):
        m = ok[:, i] & ok[:, j]
        d[m, q] = np.linalg.norm(rec.position[m, i] - rec.position[m, j], axis=1)
    return pairs, d


def capture_tick(rec: Recording) -> int | None:
    """Index of the first tick that reports the capture, None if none does."""
    k = np.flatnonzero(rec.captured)
    return int(k[0]) if len(k) else None


def ring_wobble(rec: Recording, window: float = WOBBLE_WINDOW,
                tp: np.ndarray | None = None) -> np.ndarray:
    """(N,) each capture UAV's ring wobble, m: over the last `window` s of the recording,
    the RMS of (its distance to the target minus its mean distance), over the ticks where
    it counts (in the mission, both positions known); NaN for a UAV with none."""
    n = rec.n
    if not len(rec):
        return np.full(n, np.nan)
    tp = timeline(rec) if tp is None else tp
    ok = valid_mask(rec)
    last = tp >= tp[-1] - window
    d = np.linalg.norm(rec.position[last, :n] - rec.position[last, n:], axis=2)
    use = ok[last, :n] & ok[last, n:]
    out = np.full(n, np.nan)
    for i in range(n):
        x = d[use[:, i], i]
        if len(x):
            out[i] = float(np.sqrt(np.mean((x - x.mean()) ** 2)))
    return out


def nanmin_rows(d: np.ndarray) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmin(d, axis=1) if d.shape[1] else np.full(len(d), np.nan)


def _pct(x: np.ndarray, q: float) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.percentile(x, q)) if len(x) else math.nan


def _finite(x: np.ndarray | None) -> np.ndarray:
    return np.zeros(0) if x is None else x[np.isfinite(x)]


def _stats(x: np.ndarray) -> dict[str, float]:
    return {"p50": _pct(x, 50), "p99": _pct(x, 99), "max": _pct(x, 100)}


def flight_metrics(rec: Recording) -> dict:
    """The flight's figures (pure; NaN where a figure does not exist, e.g. no capture)."""
    k, n, names = len(rec), rec.n, rec.names
    tp = timeline(rec)
    dur = _durations(tp, rec.dt) if k else np.zeros(0)
    kc = capture_tick(rec)
    success = kc is not None
    capture_time = (rec.capture_time if math.isfinite(rec.capture_time) else float(tp[kc])
                    ) if success else math.nan
    ok = valid_mask(rec)

    # Path length until capture (the capture tick included) or the end, as mission/sim.py.
    end = kc if success else k - 1
    path = np.zeros(len(names))
    if end > 0:
        seg = np.linalg.norm(np.diff(rec.position[: end + 1], axis=0), axis=2)
        both = ok[:end] & ok[1: end + 1]
        path = np.where(both, seg, 0.0).sum(0)
    cap_path = path[:n]

    # Separation: every pair of capture UAVs in the mission and the target.
    limit = rec.min_separation
    pairs, d = pair_distances(rec)
    per_tick = nanmin_rows(d)
    if np.isfinite(d).any():
        kk, qq = np.unravel_index(np.nanargmin(d), d.shape)
        min_sep, closest = float(d[kk, qq]), [names[pairs[qq][0]], names[pairs[qq][1]]]
        closest_t = float(tp[kk])
    else:
        min_sep, closest, closest_t = math.nan, [], math.nan
    below = np.nan_to_num(d, nan=np.inf) < limit
    collisions = []
    for q in np.flatnonzero(below.any(0)):
        b = np.concatenate([[False], below[:, q], [False]]).astype(np.int8)
        starts, stops = np.flatnonzero(np.diff(b) == 1), np.flatnonzero(np.diff(b) == -1)
        for a, z in zip(starts, stops, strict=True):
            collisions.append({"pair": [names[pairs[q][0]], names[pairs[q][1]]],
                               "t_s": float(tp[a]), "distance_m": float(np.min(d[a:z, q])),
                               "duration_s": float(dur[a:z].sum())})
    collisions.sort(key=lambda c: c["t_s"])

    # Phases, modes, the game, the safety filter.
    phase_time = {c: {p: float(dur[rec.phase[:, i] == code].sum())
                      for code, p in enumerate(PHASE_NAMES)} for i, c in enumerate(rec.captures)}
    mode_time: dict[str, float] = {}
    for m, s in zip(rec.mode, dur, strict=True):
        mode_time[m] = mode_time.get(m, 0.0) + float(s)
    in_pipe = np.flatnonzero((rec.phase == PIPELINE).any(1)) if k else []
    act = rec.active
    speed = np.linalg.norm(rec.velocity, axis=2)
    speed[~ok] = np.nan
    dist = np.linalg.norm(rec.position[:, :n] - rec.position[:, n:], axis=2)
    dist[~ok[:, :n]] = np.nan
    gap = math.nan
    if success:
        gap = float(gap_error(np.ascontiguousarray(rec.position[kc, :n]),
                              np.ascontiguousarray(act[kc]),
                              np.ascontiguousarray(rec.position[kc, n])))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        max_speed = np.nanmax(speed, axis=0) if k else np.full(len(names), np.nan)
        last_dist = dist[kc if success else k - 1] if k else np.full(n, np.nan)
    wobble = ring_wobble(rec, tp=tp)
    worst = int(np.nanargmax(wobble)) if np.isfinite(wobble).any() else None
    wall = np.asarray(rec.wall, float) / 1e9
    jitter = np.abs(np.diff(wall) - rec.dt) * 1e3
    events = Counter(kind for _, kind, _ in rec.events)
    et = rec.event_times()

    return {
        "file": str(rec.path), "truncated": rec.truncated, "problem": rec.problem,
        "captures": list(rec.captures), "target": rec.target, "n": n,
        "method": (rec.config.get("mission") or {}).get("method", ""),
        "command": rec.meta.get("command", ""), "started": rec.meta.get("started", ""),
        "ticks": k, "t_start_s": float(tp[0]) if k else math.nan,
        "t_end_s": float(tp[-1]) if k else math.nan,
        "duration_s": float((rec.wall[-1] - rec.wall[0]) / 1e9) if k else 0.0,
        "success": success, "capture_time_s": float(capture_time),
        "first_pipeline_s": float(tp[in_pipe[0]]) if len(in_pipe) else math.nan,
        "gap_error_at_capture": gap,
        "path_until": "capture" if success else "end",
        "path_length_m": dict(zip(rec.captures, cap_path.tolist(), strict=True)),
        "path_length_total_m": float(cap_path.sum()),
        "path_length_mean_m": float(cap_path.mean()) if n else math.nan,
        "target_path_length_m": float(path[n]),
        "distance_to_target_m": dict(zip(rec.captures, np.asarray(last_dist).tolist(),
                                         strict=True)),
        "max_speed_mps": dict(zip(names, np.asarray(max_speed).tolist(), strict=True)),
        "min_separation_m": min_sep, "closest_pair": closest, "closest_time_s": closest_t,
        "min_separation_tick_median_m": _pct(per_tick, 50),
        "min_separation_limit_m": limit,
        "ring_wobble_rms_m": float(wobble[worst]) if worst is not None else math.nan,
        "ring_wobble_worst_uav": rec.captures[worst] if worst is not None else "",
        "ring_wobble_rms_per_uav_m": dict(zip(rec.captures, wobble.tolist(), strict=True)),
        "ring_wobble_window_s": WOBBLE_WINDOW,
        "collisions": len(collisions), "collision_ticks": int(below.sum()),
        "collision_list": collisions[:MAX_COLLISIONS_LISTED],
        "phase_time_s": phase_time, "mode_time_s": mode_time,
        "loop": {
            "period_ms": rec.dt * 1e3,
            "lateness_ms": _stats(rec.lateness_ms), "compute_ms": _stats(rec.compute_ms),
            "jitter_ms": _stats(jitter), "telemetry_age_ms": _stats(rec.telemetry_age_ms),
            "link_rtt_ms": _stats(_finite(rec.link_rtt) * 1e3),
            "overruns": int(rec.overruns),
        },
        "game_converged_share": float(rec.converged[act].mean()) if act.any() else math.nan,
        "game_iterations_mean": float(rec.iterations[act].mean()) if act.any() else math.nan,
        "safety_filter_corrections": int(rec.filtered.sum()),
        "safety_filter_ticks": int((rec.filtered > 0).sum()),
        "geofence_limits": int(rec.fenced.sum()),
        "events": dict(sorted(events.items())),
        "event_list": [{"t_s": float(t), "kind": kind, "text": text}
                       for t, (_, kind, text) in zip(et, rec.events, strict=True)],
    }
