"""The figures of `swarmcap report --ulog`: each vehicle's PX4 log against the recording
(`px4_<name>.png`) and the swarm's PX4 modes beside the ground station's events
(`px4_timeline.png`), on the recording's mission time."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from gcs import plotting as plots  # noqa: E402
from gcs.log.px4_review import VehicleReview, mission_time, truth_in_estimate_frame  # noqa: E402
from gcs.log.reader import Recording  # noqa: E402

__all__ = ["MODE_COLOURS", "write_timeline", "write_vehicle_figure"]

MODE_COLOURS = {"OFFBOARD": "#4c9be8", "HOLD": "#9ad0a0", "TAKEOFF": "#c7a0e0",
                "LAND": "#f0a050", "RETURN_TO_LAUNCH": "#e07070", "DESCEND": "#d04040",
                "TERMINATION": "#202020", "DISARMED": "#eeeeee"}
OTHER = "#cccccc"


def _events(rec: Recording, name: str | None = None) -> list[tuple[float, str, str]]:
    """(mission s, kind, text) of the ground station's events (about `name`, if given)."""
    out = []
    for (_, kind, text), ns in zip(rec.events, rec.event_wall, strict=False):
        if kind in ("phase", "outcome") or (name and not text.startswith(f"{name}") and
                                            f" {name} " not in f" {text} "):
            continue
        out.append((float(mission_time(rec, ns * 1e-9)), kind, text))
    return out


def _mode_bands(ax, v: VehicleReview, y: float, h: float, t_end: float) -> set[str]:
    """PX4's modes while armed and after, to the end of its log."""
    end = float(v.mission(v.log.end))
    modes = [(t, m) for t, m in v.modes if v.disarmed is None or t < v.disarmed]
    if v.disarmed is not None:
        modes.append((v.disarmed, "DISARMED"))
    used = set()
    for (t, m), nxt in zip(modes, [*modes[1:], (min(end, t_end), "")], strict=True):
        ax.broken_barh([(t, max(nxt[0] - t, 0.0))], (y, h), lw=0,
                       facecolors=MODE_COLOURS.get(m, OTHER))
        used.add(m)
    on = [(t, f) for t, f, up in v.failsafes if up]
    if on:
        ax.plot([t for t, _ in on], [y + h / 2] * len(on), "x", color="#b00000", ms=6)
    if np.isfinite(v.last_ours):
        ax.plot([v.last_ours], [y + h / 2], "|", color="black", ms=14, mew=2)
    return used


def _span(rec: Recording, reviews: list[VehicleReview]) -> tuple[float, float]:
    lo = [rec.t[0] if len(rec.t) else 0.0] + [v.modes[0][0] for v in reviews if v.modes]
    hi = [rec.t[-1] if len(rec.t) else 0.0] + [v.disarmed for v in reviews if v.disarmed]
    return min(lo) - 1.0, max(hi) + 1.0


def write_timeline(rec: Recording, reviews: list[VehicleReview], path: Path) -> Path:
    """Every vehicle's PX4 mode as coloured bands, PX4's failsafes (x), the last setpoint
    of ours PX4 got (|), and the ground station's events (vertical lines)."""
    lo, hi = _span(rec, reviews)
    fig, ax = plt.subplots(figsize=(11, 1.2 + 0.55 * len(reviews)))
    used: set[str] = set()
    for i, v in enumerate(reviews):
        used |= _mode_bands(ax, v, len(reviews) - 1 - i, 0.8, hi)
    for t, kind, _ in _events(rec):
        ax.axvline(t, color="#555555" if kind != "link" else "#b00000", lw=0.6,
                   alpha=0.5, ls="--" if kind == "mode" else "-")
    ax.set_yticks(len(reviews) - 1 - np.arange(len(reviews)) + 0.4, [v.name for v in reviews])
    ax.set_xlim(lo, hi)
    ax.set_xlabel("mission time (s)")
    ax.set_title(f"PX4's modes, failsafes (x) and last setpoint from us (|): {rec.path.name}; "
                 "lines: the ground station's events (red: link)", fontsize=9)
    ax.legend(handles=[Patch(color=MODE_COLOURS.get(m, OTHER), label=m) for m in sorted(used)],
              fontsize=7, ncol=len(used), loc="upper left", bbox_to_anchor=(0, -0.25 - 0.6 /
                                                                             len(reviews)),
              frameon=False)
    return plots.save(fig, path, crop=True)


def write_vehicle_figure(rec: Recording, v: VehicleReview, path: Path) -> Path:
    """Command sent against the setpoint PX4 got and its velocity; PX4's estimate against
    the truth and against the ground station's view; tilt and thrust against PX4's limits;
    PX4's modes and the ground station's events about it."""
    log = v.log
    lo, hi = _span(rec, [v])
    fig, axes = plt.subplots(4, 1, figsize=(11, 9), sharex=True,
                             gridspec_kw={"height_ratios": [3, 2, 2, 1.6]})
    ax = axes[0]
    hs = np.linalg.norm(v.sent_vel[:, :2], axis=1)
    ax.plot(v.sent_t, hs, color="#1f77b4", lw=0.5, alpha=0.6, label="command sent")
    spt = v.mission(log.setpoint_t)
    sp = np.hypot(log.setpoint_vel[:, 0], log.setpoint_vel[:, 1])
    ax.plot(spt[v.ours], sp[v.ours], ".", color="black", ms=4,
            label="setpoint PX4 got (logged, ours)")
    if (~v.ours).any():
        ax.plot(spt[~v.ours], sp[~v.ours], ".", color="#e08020", ms=4,
                label="PX4's own setpoint")
    if len(log.est_t):
        ax.plot(v.mission(log.est_t), np.hypot(log.est_vel[:, 0], log.est_vel[:, 1]),
                color="#2ca02c", lw=0.6, alpha=0.8, label="PX4's velocity estimate")
    ax.set_ylabel("horizontal speed (m/s)")
    ax.legend(fontsize=7, loc="upper right", ncol=2)
    ax.set_title(f"{v.name}: PX4's log {log.name} against {rec.path.name}\nclock: "
                 f"{v.alignment.describe()}", fontsize=8)
    ax = axes[1]
    if len(log.est_t):
        est_mt = v.mission(log.est_t)
        j = rec.names.index(v.name)
        pos = rec.position[:, j]
        ok = np.isfinite(pos).all(axis=1) & (rec.t >= est_mt[0]) & (rec.t <= est_mt[-1])
        if ok.any():
            ned = np.stack([np.interp(rec.t[ok], est_mt, log.est_pos[:, a]) for a in range(3)],
                           axis=1)
            ax.plot(rec.t[ok], np.linalg.norm(pos[ok] - v.world(ned), axis=1), color="#9467bd",
                    lw=0.8, label="ground station's view - PX4's estimate")
        if len(log.truth_t):
            truth = truth_in_estimate_frame(log)
            est = np.stack([np.interp(log.truth_t, log.est_t, log.est_pos[:, a])
                            for a in range(3)], axis=1)
            ax.plot(v.mission(log.truth_t), np.linalg.norm(est - truth, axis=1),
                    color="#d62728", lw=0.8, label="PX4's estimate - truth (SIH)")
        ax.legend(fontsize=7, loc="upper right")
    ax.set_ylabel("position error (m)")
    ax = axes[2]
    if len(log.tilt_t):
        ax.plot(v.mission(log.tilt_t), log.tilt_deg, color="#555555", lw=0.5, label="tilt")
        if np.isfinite(lim := log.params.get("MPC_TILTMAX_AIR", np.nan)):
            ax.axhline(lim, color="#555555", ls="--", lw=0.8, label=f"MPC_TILTMAX_AIR {lim:g}")
    ax.set_ylabel("tilt (deg)")
    ax.legend(fontsize=7, loc="upper left")
    if len(log.thrust_t):
        tw = ax.twinx()
        tw.plot(v.mission(log.thrust_t), log.thrust, color="#ff7f0e", lw=0.5, label="thrust")
        if np.isfinite(lim := log.params.get("MPC_THR_MAX", np.nan)):
            tw.axhline(lim, color="#ff7f0e", ls="--", lw=0.8, label=f"MPC_THR_MAX {lim:g}")
        tw.set_ylim(0, 1.05)
        tw.set_ylabel("thrust (normalised)")
        tw.legend(fontsize=7, loc="upper right")
    ax = axes[3]
    used = _mode_bands(ax, v, 0.0, 0.8, hi)
    for t, kind, text in _events(rec, v.name):
        ax.axvline(t, color="#b00000" if kind == "link" else "#555555", lw=0.8)
        ax.text(t, 0.9, text[:60], rotation=90, fontsize=5, va="bottom", ha="right",
                clip_on=True)
    for t, name in ((v.left_offboard, "left Offboard"), (v.disarmed, "disarmed"),
                    *[(t, "landed") for t, x in v.landed if x and t > (v.sent_t[0] if len(
                        v.sent_t) else -np.inf)]):
        if t is not None:
            ax.annotate(name, (t, 0.4), xytext=(2, -12), textcoords="offset points",
                        fontsize=6)
    ax.set_yticks([])
    ax.set_ylim(0, 4.0)
    ax.set_xlim(lo, hi)
    ax.set_xlabel("mission time (s)")
    ax.legend(handles=[Patch(color=MODE_COLOURS.get(m, OTHER), label=m) for m in sorted(used)],
              fontsize=7, ncol=len(used), loc="upper left", bbox_to_anchor=(0, -0.6),
              frameon=False)
    fig.tight_layout()
    return plots.save(fig, path, crop=True)
