"""The figures of a flight report (PNG): top view, 3D, distance to target, speeds,
separation, loop timing; each `draw(rec, metrics, t, stride, colours, path)`."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Annulus, Circle, Patch, Rectangle  # noqa: E402
from matplotlib.ticker import FixedLocator, FuncFormatter  # noqa: E402

from gcs import plotting as plots  # noqa: E402
from gcs.log.metrics import capture_tick, nanmin_rows, pair_distances, valid_mask  # noqa: E402
from gcs.log.reader import Recording  # noqa: E402
from mission import scene  # noqa: E402
from mission.capture import PHASE_NAMES  # noqa: E402


def _fence(rec: Recording):
    """(lo, hi, margin) of the flight's geofence."""
    lo, hi = rec.geofence
    margin = ((rec.config.get("mission") or {}).get("safety") or {}).get("fence_margin")
    if margin is None:
        margin = (rec.config.get("safety") or {}).get("fence_margin", 0.0)
    return lo, hi, float(margin or 0.0)


def _title(rec: Recording, what: str, m: dict) -> str:
    cap = (f"captured at {m['capture_time_s']:.1f} s" if m["success"] else "not captured")
    return f"{what}: {rec.path.name} ({rec.n} capture UAVs, {cap})"


def _ring_at(rec: Recording, k: int):
    """(centre, r_l, r_x, capture points (M, 3)) of the ring at tick k."""

    c = rec.centre[k]
    pts = scene.capture_points(c, float(rec.r_l[k]), int(rec.active[k].sum()),
                               float(rec.ring_angle[k]))
    return c, float(rec.r_l[k]), float(rec.r_x[k]), pts


def _top_view(rec, m, tp, s, cols, path):
    """Left: the whole flight in the geofence; right: a zoom on the ring at capture (or at
    the end)."""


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


    pairs, d = pair_distances(rec)
    names = rec.names
    dd = plots.bin_min(d, s)  # thinned by bin minimum: close approaches stay visible
    tt = tp[::s][: len(dd)]
    per_tick = nanmin_rows(dd)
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
