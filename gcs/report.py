"""`swarmcap report FILE.mcap`: the capture metrics, figures and a summary of a recorded flight.

`flight_metrics` measures a flight the way `swarmcap eval` measures a simulated episode
(mission/sim.py): success (the target captured), capture time, path length per capture UAV
until capture (or the end), minimum pairwise separation over the capture UAVs still in the
mission and the target, collisions (pairs closer than the configured min separation); and
what only a real flight has: time per phase, loop timing, telemetry age, safety-filter
corrections, events. `write_report` adds PNG figures, `metrics.json` and `report.md`.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import warnings
from collections import Counter
from pathlib import Path

import numpy as np

from gcs.recording import Recording, RecordingError, read_recording
from mission.capture import PHASE_NAMES, PIPELINE

MAX_COLLISIONS_LISTED = 20


# -- metrics ---------------------------------------------------------------------------------


MAX_EVENTS = 200  # rows of the Markdown event table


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


def min_separation_limit(rec: Recording) -> float:
    """The configured minimum separation, m (safety.min_separation, else 2 r_s)."""
    safety = rec.config.get("safety") or {}
    if safety.get("min_separation") is not None:
        return float(safety["min_separation"])
    r_s = ((rec.config.get("mission") or {}).get("pipeline") or {}).get("r_s")
    return 2 * float(r_s) if r_s is not None else 0.3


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


def _nanmin_rows(d: np.ndarray) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmin(d, axis=1) if d.shape[1] else np.full(len(d), np.nan)


def _pct(x: np.ndarray, q: float) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.percentile(x, q)) if len(x) else math.nan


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
    limit = min_separation_limit(rec)
    pairs, d = pair_distances(rec)
    per_tick = _nanmin_rows(d)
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
        from mission.capture import gap_error

        gap = float(gap_error(np.ascontiguousarray(rec.position[kc, :n]),
                              np.ascontiguousarray(act[kc]),
                              np.ascontiguousarray(rec.position[kc, n])))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        max_speed = np.nanmax(speed, axis=0) if k else np.full(len(names), np.nan)
        last_dist = dist[kc if success else k - 1] if k else np.full(n, np.nan)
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
        "collisions": len(collisions), "collision_ticks": int(below.sum()),
        "collision_list": collisions[:MAX_COLLISIONS_LISTED],
        "phase_time_s": phase_time, "mode_time_s": mode_time,
        "loop": {
            "period_ms": rec.dt * 1e3,
            "lateness_ms": _stats(rec.lateness_ms), "compute_ms": _stats(rec.compute_ms),
            "jitter_ms": _stats(jitter), "telemetry_age_ms": _stats(rec.telemetry_age_ms),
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


# -- figures ---------------------------------------------------------------------------------


def _fence(rec: Recording):
    s = rec.config.get("safety") or {}
    lo, hi = s.get("geofence_lo"), s.get("geofence_hi")
    if lo is None or hi is None:
        return None
    return np.asarray(lo, float), np.asarray(hi, float), float(s.get("fence_margin") or 0.0)


def _title(rec: Recording, what: str, m: dict) -> str:
    cap = (f"captured at {m['capture_time_s']:.1f} s" if m["success"] else "not captured")
    return f"{what}: {rec.path.name} ({rec.n} capture UAVs, {cap})"


def _ring_at(rec: Recording, k: int):
    """(centre, r_l, r_x, capture points (M, 3)) of the ring at tick k."""
    from web import scene

    c = rec.centre[k]
    pts = scene.capture_points(c, float(rec.r_l[k]), int(rec.active[k].sum()),
                               float(rec.ring_angle[k]))
    return c, float(rec.r_l[k]), float(rec.r_x[k]), pts


def _top_view(rec, m, tp, s, cols, path):
    """Left: the whole flight in the geofence; right: a zoom on the ring at capture (or at
    the end)."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Annulus, Circle, Rectangle

    from gcs import plots

    n = rec.n
    ok = valid_mask(rec)
    pos = rec.position.copy()
    pos[~ok] = np.nan
    fence = _fence(rec)
    kc = capture_tick(rec)
    k = kc if kc is not None else len(rec) - 1
    when = "at capture" if kc is not None else "at the end"
    c, r_l, r_x, pts = _ring_at(rec, k)
    ring = np.isfinite(c).all() and np.isfinite([r_l, r_x]).all()
    fig, axes = plt.subplots(1, 2, figsize=(13, 6.8))

    def draw(ax, legend: bool) -> None:
        def lab(text):
            return text if legend else None

        if fence is not None:
            lo, hi, margin = fence
            ax.add_patch(Rectangle(lo[:2], *(hi - lo)[:2], fill=False, ec="tab:red", lw=1.6,
                                   label=lab("geofence")))
            if margin > 0:
                ax.add_patch(Rectangle(lo[:2] + margin, *(hi - lo - 2 * margin)[:2],
                                       fill=False, ec="tab:red", lw=0.8, ls="--", alpha=0.6,
                                       label=lab(f"fence margin {margin:g} m")))
        if ring:
            ax.add_patch(Annulus(c[:2], r_l + r_x, 2 * r_x, color="tab:green", alpha=0.15,
                                 lw=0, label=lab(f"capture band r_l ± r_x {when}")))
            ax.add_patch(Circle(c[:2], r_l, fill=False, ec="tab:green", lw=1.0))
            ax.plot(*c[:2], "+", color="tab:green", ms=10, mew=1.5,
                    label=lab(f"ring centre (predicted point) {when}"))
            if len(pts):
                ax.plot(pts[:, 0], pts[:, 1], "D", ms=7, mfc="none", mec="darkgreen", mew=1.3,
                        label=lab(f"capture points {when}"))
        for i in range(n + 1):
            is_t = i == n
            colour = plots.TARGET_COLOUR if is_t else cols[i]
            p = pos[::s, i]
            ax.plot(p[:, 0], p[:, 1], "--" if is_t else "-", color=colour,
                    lw=1.5 if is_t else 1.2, label=lab(rec.names[i]) if (is_t or n <= 10)
                    else None)
            have = np.flatnonzero(ok[:, i])
            if len(have):
                a0, z = rec.position[have[0], i], rec.position[have[-1], i]
                ax.plot(*a0[:2], "o", color=colour, ms=6, mfc="white", mew=1.5)
                ax.plot(*z[:2], "*" if is_t else "s", color=colour, ms=11 if is_t else 6)
            if len(rec) and ok[k, i]:
                ax.plot(*rec.position[k, i, :2], "o", ms=7, mec="k", mew=0.8, color=colour)
        ax.set_aspect("equal")
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.grid(alpha=0.3)

    full, zoom = axes
    draw(full, True)
    full.autoscale_view()
    full.set_title("whole flight", fontsize=9)
    draw(zoom, False)
    if ring:
        h = r_l + r_x + 1.5
        zoom.set_xlim(c[0] - h, c[0] + h)
        zoom.set_ylim(c[1] - h, c[1] + h)
    zoom.set_title(f"around the ring {when} (t = {tp[k]:.1f} s)" if len(rec) else "",
                   fontsize=9)
    extra = [Line2D([], [], marker="o", ls="", color="grey", mfc="white", label="start"),
             Line2D([], [], marker="s", ls="", color="grey", label="end (target: star)"),
             Line2D([], [], marker="o", ls="", color="grey", mec="k",
                    label=f"vehicles {when} (target black)")]
    handles, labels = full.get_legend_handles_labels()
    fig.legend(handles + extra, labels + [h.get_label() for h in extra], fontsize=8,
               loc="lower center", ncol=5, bbox_to_anchor=(0.5, 0.0), frameon=False)
    fig.suptitle(_title(rec, "Top view", m), fontsize=11)
    fig.tight_layout(rect=(0, 0.1 + 0.02 * ((len(handles) + 3) // 5), 1, 0.97))
    fig.savefig(path, dpi=plots.DPI)
    plt.close(fig)
    return Path(path)


def _three_d(rec, m, tp, s, cols, path):
    """The paths in 3D, their shadows on the floor of the box they span, the ring at
    capture; the axes fit the flight (the top view shows the geofence)."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgba

    from gcs import plots

    n = rec.n
    ok = valid_mask(rec)
    pos = rec.position.copy()
    pos[~ok] = np.nan
    fig = plt.figure(figsize=(8.5, 7))
    ax = fig.add_subplot(projection="3d")
    labels = list(rec.captures) if n <= 10 else None
    sub = pos[::s]
    plots.draw_trajectories_3d(ax, sub[:, :n], sub[:, n], labels, cols, rec.target)
    kc = capture_tick(rec)
    if kc is not None:
        c, r_l, _, pts = _ring_at(rec, kc)
        a = np.linspace(0, 2 * np.pi, 97)
        ax.plot(c[0] + r_l * np.cos(a), c[1] + r_l * np.sin(a), np.full(97, c[2]),
                color="tab:green", lw=1.2, label=f"ring at capture ({tp[kc]:.1f} s)")
        if len(pts):
            ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], marker="D", s=20, facecolors="none",
                       edgecolors="darkgreen", label="capture points")
        here = ok[kc]
        rgba = [to_rgba(c) for c in cols + [plots.TARGET_COLOUR]]
        ax.scatter(*rec.position[kc, here].T, s=25, c=[rgba[i] for i in np.flatnonzero(here)],
                   edgecolors="k", linewidths=0.6, depthshade=False)
        ax.scatter([], [], [], s=25, c="grey", edgecolors="k", linewidths=0.6,
                   label="vehicles at capture")
    if np.isfinite(sub).any():
        lo, hi = np.nanmin(sub, axis=(0, 1)), np.nanmax(sub, axis=(0, 1))
        lo, hi = lo - 0.5, hi + 0.5
        floor = min(lo[2], 0.0)
        for i in range(n + 1):
            colour = plots.TARGET_COLOUR if i == n else cols[i]
            ax.plot(sub[:, i, 0], sub[:, i, 1], np.full(len(sub), floor), color=colour,
                    lw=0.7, alpha=0.25)
        span = hi - lo
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(floor, hi[2])
        ax.set_box_aspect((span[0], span[1], max(hi[2] - floor, 0.4 * max(span[:2]))))
    ax.plot([], [], color="grey", lw=0.7, alpha=0.4, label="shadow on the ground")
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(_title(rec, "Trajectories", m), fontsize=10)
    return plots.save(fig, path)


def _phase_strip(ax, rec, tp):
    """Each capture UAV's phase as a coloured band against time."""
    from matplotlib.patches import Patch

    from web import scene

    colours = [tuple(c / 255 for c in rgb) for rgb in scene.PHASE_COLOURS]
    n = rec.n
    t_end = np.append(tp[1:], tp[-1] + rec.dt)
    for i in range(n):
        ph = rec.phase[:, i]
        starts = np.concatenate([[0], np.flatnonzero(np.diff(ph)) + 1])
        stops = np.append(starts[1:], len(ph)) - 1
        for code in np.unique(ph[starts]):
            sel = ph[starts] == code
            spans = list(zip(tp[starts[sel]], t_end[stops[sel]] - tp[starts[sel]],
                             strict=True))
            ax.broken_barh(spans, (n - 1 - i, 0.9), lw=0,
                           facecolors=[colours[int(code) % len(colours)]])
    ax.set_yticks(n - 1 - np.arange(n) + 0.45, rec.captures if n <= 16 else [""] * n,
                  fontsize=7)
    ax.set_ylim(-0.05, n)
    used = sorted(set(np.unique(rec.phase).tolist()) & set(range(len(PHASE_NAMES))))
    ax.legend(handles=[Patch(color=colours[p], label=PHASE_NAMES[p]) for p in used],
              fontsize=7, ncol=len(used), loc="upper left", bbox_to_anchor=(0, -0.45),
              frameon=False)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("phase", fontsize=8)


def _distance(rec, m, tp, s, cols, path):
    import matplotlib.pyplot as plt

    from gcs import plots

    n = rec.n
    ok = valid_mask(rec)
    d = np.linalg.norm(rec.position[:, :n] - rec.position[:, n:], axis=2)
    d[~ok[:, :n]] = np.nan
    fig, (ax, strip) = plt.subplots(2, 1, figsize=(8, 5.6), sharex=True,
                                    gridspec_kw={"height_ratios": [4, 1]})
    plots.draw_distance(ax, tp[::s], d[::s], rec.r_l[::s], rec.r_x[::s], m["capture_time_s"],
                        list(rec.captures), cols)
    ax.set_xlabel("")
    ax.set_title(_title(rec, "Distance to target", m), fontsize=10)
    _phase_strip(strip, rec, tp)
    if m["success"]:
        strip.axvline(m["capture_time_s"], color="k", ls=":")
    return plots.save(fig, path, crop=True)


def _speeds(rec, m, tp, s, cols, path):
    import matplotlib.pyplot as plt

    from gcs import plots

    n = rec.n
    ok = valid_mask(rec)
    sp = np.linalg.norm(rec.velocity, axis=2)
    sp[~ok] = np.nan
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for i in range(n + 1):
        is_t = i == n
        ax.plot(tp[::s], sp[::s, i], "--" if is_t else "-", lw=1.4 if is_t else 1.0,
                color=plots.TARGET_COLOUR if is_t else cols[i],
                label=rec.names[i] if (is_t or n <= 10) else None)
    mission = rec.config.get("mission") or {}
    for v, what in (((mission.get("pipeline") or {}).get("v_max"), "capture UAVs' v_max"),
                    ((mission.get("target") or {}).get("v_max"), "target's v_max")):
        if v is not None:
            ax.axhline(float(v), color="grey", lw=0.8, ls="-." if "target" in what else ":",
                       label=f"{what} {float(v):g} m/s")
    if m["success"]:
        ax.axvline(m["capture_time_s"], color="k", ls=":",
                   label=f"captured {m['capture_time_s']:.1f} s")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("speed (m/s)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    ax.set_title(_title(rec, "Speed (world frame)", m), fontsize=10)
    return plots.save(fig, path)


def _separation(rec, m, tp, s, cols, path):
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, FuncFormatter

    from gcs import plots

    pairs, d = pair_distances(rec)
    names = rec.names
    dd = plots.bin_min(d, s)  # thinned by bin minimum: close approaches stay visible
    tt = tp[::s][: len(dd)]
    per_tick = _nanmin_rows(dd)
    fig, ax = plt.subplots(figsize=(8, 4.6))
    few = len(pairs) <= 10
    cmap = plt.get_cmap("tab10")
    for q, (i, j) in enumerate(pairs):
        ax.plot(tt, dd[:, q], lw=0.8, alpha=0.75 if few else 0.35,
                color=cmap(q % 10) if few else "grey",
                label=f"{names[i]}-{names[j]}" if few else ("each pair" if q == 0 else None))
    ax.plot(tt, per_tick, color="k", lw=1.8, label="closest pair (per tick)")
    lim = m["min_separation_limit_m"]
    ax.axhline(lim, color="tab:red", ls="--", lw=1.2, label=f"min separation {lim:g} m")
    if math.isfinite(m["min_separation_m"]):
        ax.plot(m["closest_time_s"], m["min_separation_m"], "v", color="tab:red", ms=8)
        ax.annotate(f"{m['min_separation_m']:.2f} m, {'-'.join(m['closest_pair'])}"
                    f" at {m['closest_time_s']:.1f} s",
                    (m["closest_time_s"], m["min_separation_m"]), xytext=(6, -14),
                    textcoords="offset points", fontsize=8, color="tab:red")
    if m["success"]:
        ax.axvline(m["capture_time_s"], color="k", ls=":",
                   label=f"captured {m['capture_time_s']:.1f} s")
    ax.set_yscale("log")
    ax.yaxis.set_major_locator(FixedLocator([0.05, 0.1, 0.2, 0.3, 0.5, 1, 2, 3, 5, 10, 20, 50,
                                             100]))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y:g}"))
    ax.yaxis.set_minor_formatter(FuncFormatter(lambda y, _: ""))
    finite = dd[np.isfinite(dd)]
    if len(finite):
        ax.set_ylim(min(lim, float(finite.min())) * 0.7, float(finite.max()) * 1.3)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("separation (m, log scale)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2 if few else 1, loc="upper left",
              bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax.set_title(_title(rec, "Pairwise separation", m), fontsize=10)
    return plots.save(fig, path, crop=True)


def _timing(rec, m, tp, s, cols, path):
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    from gcs import plots

    def peaks(x, step=s):  # thinned by bin maximum: the spikes are what matters
        return -plots.bin_min(-np.asarray(x, float), step)

    tt = tp[::s]
    lo = m["loop"]
    period = rec.dt * 1e3
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.4), sharex=True)
    late, comp = peaks(rec.lateness_ms)[: len(tt)], peaks(rec.compute_ms)[: len(tt)]
    a1.plot(tt, comp, lw=0.9, color="tab:orange",
            label=f"compute (p99 {lo['compute_ms']['p99']:.2f} ms)")
    a1.plot(tt, late, lw=0.9, color="tab:blue",
            label=f"lateness (p99 {lo['lateness_ms']['p99']:.2f} ms)")
    a1.axhline(period, color="tab:red", ls="--", lw=1,
               label=f"period {period:g} ms (late by more: an overrun)")
    a1.set_yscale("symlog", linthresh=1.0, linscale=0.7)
    a1.set_yticks([0, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000])
    a1.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y:g}"))
    top = max(period, float(np.nanmax(np.concatenate([late, comp, [0.0]]))))
    a1.set_ylim(0, top * 5)  # room for the legend above the period line
    a1.set_ylabel("ms (log above 1)")
    a1.set_title(f"Control loop ({rec.path.name}): {lo['overruns']} overruns, period jitter "
                 f"p99 {lo['jitter_ms']['p99']:.2f} ms", fontsize=10)
    a1.legend(fontsize=7, loc="upper left", ncol=3)
    a1.grid(alpha=0.3)
    age = np.asarray(rec.telemetry_age_ms, float)
    a2.plot(tt, peaks(age)[: len(tt)], lw=0.6, color="tab:purple", alpha=0.35,
            label="per tick (oldest vehicle's)")
    sec = max(1, round(1.0 / rec.dt))
    a2.step(tp[::sec][: -(-len(age) // sec)], peaks(age, sec), where="post", lw=1.5,
            color="tab:purple", label="max per second")
    p99 = lo["telemetry_age_ms"]["p99"]
    if math.isfinite(p99):
        a2.axhline(p99, color="k", ls=":", lw=1, label=f"p99 {p99:.1f} ms")
    a2.set_ylabel("telemetry age (ms)")
    a2.set_xlabel("time (s)")
    amax = float(np.nanmax(age)) if np.isfinite(age).any() else 1.0
    a2.set_ylim(0, amax * 1.35)
    a2.legend(fontsize=7, loc="upper left", ncol=3)
    a2.grid(alpha=0.3)
    return plots.save(fig, path)


FIGURES = (
    ("trajectories_top.png", "Top view", _top_view),
    ("trajectories_3d.png", "Trajectories in 3D", _three_d),
    ("distance_to_target.png", "Distance to target, phases", _distance),
    ("speeds.png", "Speeds", _speeds),
    ("separation.png", "Pairwise separation", _separation),
    ("loop_timing.png", "Control loop timing", _timing),
)


# -- the summary -----------------------------------------------------------------------------


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _f(x, unit: str = "", nd: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    text = f"{x:.{nd}f}"
    if float(text) == 0:
        text = text.lstrip("-")  # no "-0.00"
    return text + (f" {unit}" if unit else "")


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown(rec: Recording, m: dict, images: list[tuple[str, str]]) -> str:
    """The report's Markdown: what was flown, the metrics, per UAV, events, figures."""
    lo = m["loop"]
    cap = f"yes, at {m['capture_time_s']:.2f} s" if m["success"] else "no"
    until = "until capture" if m["success"] else "whole flight (no capture)"
    closest = (f"{m['min_separation_m']:.3f} m ({'-'.join(m['closest_pair'])} at "
               f"{m['closest_time_s']:.2f} s)" if m["closest_pair"] else "-")
    coll = str(m["collisions"])
    if m["collisions"]:
        coll += " (" + "; ".join(f"{'-'.join(c['pair'])} {c['distance_m']:.2f} m at "
                                 f"{c['t_s']:.1f} s" for c in m["collision_list"][:5]) + ")"
    rows = [
        ("captured", cap),
        (f"path length {until}: total / mean per UAV",
         f"{m['path_length_total_m']:.1f} m / {_f(m['path_length_mean_m'], 'm')}"),
        ("minimum separation (capture UAVs and target)", closest),
        (f"collisions (closer than {m['min_separation_limit_m']:g} m)", coll),
        ("first pipeline entry", _f(m["first_pipeline_s"], "s")),
        ("ring gap error at capture", _f(m["gap_error_at_capture"], "", 3)),
        ("safety-filter corrections (ticks)",
         f"{m['safety_filter_corrections']} ({m['safety_filter_ticks']})"),
        ("geofence limits", str(m["geofence_limits"])),
        ("game converged (mean iterations)", f"{_f(100 * m['game_converged_share'], '%', 1)}"
         f" ({_f(m['game_iterations_mean'], '', 1)})"),
        ("loop lateness p50 / p99 / max", " / ".join(_f(lo["lateness_ms"][q])
                                                     for q in ("p50", "p99", "max")) + " ms"),
        ("compute p50 / p99 / max", " / ".join(_f(lo["compute_ms"][q])
                                               for q in ("p50", "p99", "max")) + " ms"),
        ("period jitter p99 / max", f"{_f(lo['jitter_ms']['p99'])} / "
         f"{_f(lo['jitter_ms']['max'])} ms"),
        ("telemetry age p50 / p99", f"{_f(lo['telemetry_age_ms']['p50'], '', 1)} / "
         f"{_f(lo['telemetry_age_ms']['p99'], '', 1)} ms"),
        ("overruns", str(lo["overruns"])),
        ("ticks, duration", f"{m['ticks']}, {m['duration_s']:.1f} s "
         f"(t = {_f(m['t_start_s'])} ... {_f(m['t_end_s'])} s; period {lo['period_ms']:g} ms)"),
        ("time per ground-station mode",
         ", ".join(f"{k} {v:.1f} s" for k, v in m["mode_time_s"].items()) or "-"),
        ("events", ", ".join(f"{k} {v}" for k, v in m["events"].items()) or "none"),
    ]
    out = [f"# Flight report: {rec.path.name}", ""]
    tname = "" if rec.target == "target" else f" ({rec.target})"
    intro = (f"{m['n']} capture UAVs ({', '.join(rec.captures)}) and the target{tname}; "
             f"method {m['method'] or '?'}.")
    if m["started"] or m["command"]:
        intro = (f"Recorded {m['started'] or '?'} on {rec.meta.get('host', '?')}"
                 + (f" by `{m['command']}`" if m["command"] else "") + f"; {intro}")
    out += [intro, ""]
    if rec.truncated:
        out += [f"**Truncated file** ({_cell(rec.problem)}): this report covers what could be "
                f"read, up to t = {_f(m['t_end_s'])} s.", ""]
    out += ["## Metrics", "", "| metric | value |", "|---|---|"]
    out += [f"| {a} | {_cell(b)} |" for a, b in rows]
    phases = [p for p in PHASE_NAMES if any(m["phase_time_s"][c][p] > 0 for c in rec.captures)]
    out += ["", "## Per capture UAV", "",
            "| UAV | path m | max speed m/s | distance to target at "
            + ("capture" if m["success"] else "end") + " m | "
            + " | ".join(f"{p} s" for p in phases) + " |",
            "|---" * (4 + len(phases)) + "|"]
    for c in rec.captures:
        out.append(f"| {c} | {m['path_length_m'][c]:.2f} | {_f(m['max_speed_mps'][c])} | "
                   f"{_f(m['distance_to_target_m'][c])} | "
                   + " | ".join(f"{m['phase_time_s'][c][p]:.1f}" for p in phases) + " |")
    tname = rec.target if rec.target == "target" else f"{rec.target} (target)"
    cells = [tname, f"{m['target_path_length_m']:.2f}", _f(m["max_speed_mps"][rec.target])]
    out.append("| " + " | ".join(cells + [""] * (1 + len(phases))) + " |")
    out += ["", "## Events (mission time)", ""]
    if m["event_list"]:
        out += ["| t (s) | kind | event |", "|---:|---|---|"]
        shown = m["event_list"][:MAX_EVENTS]
        out += [f"| {_f(e['t_s'])} | {e['kind']} | {_cell(e['text'])} |" for e in shown]
        if len(m["event_list"]) > len(shown):
            out += ["", f"... and {len(m['event_list']) - len(shown)} more (all of them are "
                    "in metrics.json)"]
    else:
        out.append("none recorded")
    out += ["", "## Figures", ""]
    for name, caption in images:
        out += [f"### {caption}", "", f"![{caption}]({name})", ""]
    return "\n".join(out).rstrip() + "\n"


def write_report(rec: Recording, out_dir: str | Path, metrics: dict | None = None
                 ) -> list[Path]:
    """Figures (PNG), metrics.json and report.md of the recording into out_dir."""
    import matplotlib

    matplotlib.use("Agg")
    from gcs import plots

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m = metrics if metrics is not None else flight_metrics(rec)
    paths: list[Path] = []
    images = []
    if len(rec):
        tp = timeline(rec)
        s = plots.stride(len(rec))
        cols = plots.vehicle_colours(rec.n)
        for name, caption, draw in FIGURES:
            paths.append(draw(rec, m, tp, s, cols, out / name))
            images.append((name, caption))
    mj = out / "metrics.json"
    mj.write_text(json.dumps(_jsonable(m), indent=2) + "\n")
    md = out / "report.md"
    md.write_text(markdown(rec, m, images))
    return paths + [mj, md]


# -- the command -----------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.mcap", help="a flight recording (swarmcap sim/fly "
                   "--record)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="where to write the report (default: <FILE stem>-report/ next to it)")


def _line(x) -> str:
    return " ".join(str(x).split())


def main(args: argparse.Namespace) -> int:
    src = Path(args.file)
    try:
        rec = read_recording(src)
    except RecordingError as e:
        print(f"swarmcap report: {_line(e)}", file=sys.stderr)
        return 2
    if not len(rec):
        why = f"truncated ({rec.problem}) " if rec.truncated else ""
        print(f"swarmcap report: {_line(f'{src}: {why}before its first complete control tick')}"
              ": nothing to report", file=sys.stderr)
        return 2
    if rec.truncated:
        print(f"swarmcap report: warning: {_line(rec.describe())}; reporting that part",
              file=sys.stderr)
    out = Path(args.out) if args.out else src.with_name(f"{src.stem}-report")
    m = flight_metrics(rec)
    try:
        paths = write_report(rec, out, m)
    except OSError as e:
        print(f"swarmcap report: cannot write {out}: {e.strerror or e}", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    lo = m["loop"]
    cap = f"captured at {m['capture_time_s']:.2f} s" if m["success"] else "not captured"
    sep = (f"min separation {m['min_separation_m']:.2f} m ({'-'.join(m['closest_pair'])} at "
           f"{m['closest_time_s']:.1f} s)" if m["closest_pair"] else "min separation -")
    print(f"{cap}; path {m['path_length_total_m']:.1f} m total, "
          f"{_f(m['path_length_mean_m'], 'm', 1)} per UAV; {sep}; "
          f"collisions {m['collisions']}")
    print(f"{m['ticks']} ticks, {m['duration_s']:.1f} s; loop lateness p99 "
          f"{_f(lo['lateness_ms']['p99'])} ms, compute p99 {_f(lo['compute_ms']['p99'])} ms, "
          f"overruns {lo['overruns']}; safety-filter corrections "
          f"{m['safety_filter_corrections']}")
    return 0
