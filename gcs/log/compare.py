"""Several recorded flights side by side (`swarmcap report A.mcap B.mcap ...`).

The comparison is the table issue 15 put PX4 SIH beside our simulated vehicles in (what
flew, method, target, capture, path per UAV, ring wobble, separation-filter corrections,
geofence limits, closest pair, the target's speed) and one figure: every flight's
distances to the target, one panel per flight on shared axes, the capture band and the
wobble window marked.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from gcs.log.markdown import cell, fmt, jsonable
from gcs.log.metrics import timeline, valid_mask
from gcs.log.reader import Recording

COLUMNS = ("flight", "flown by", "method", "target", "captured at",
           "path per UAV to capture", "ring wobble RMS", "separation-filter corrections",
           "geofence limits", "closest pair", "target speed mean / max")


def flown_by(m: dict) -> str:
    """What flew: the recorded command's subcommand (`swarmcap sim` / `fly` / ...)."""
    words = str(m.get("command", "")).split()
    for a, b in zip(words, words[1:], strict=False):
        if a.endswith("swarmcap") or a.endswith("gcs.cli"):
            return f"swarmcap {b}"
    return words[0] if words else "-"


def target_strategy(rec: Recording) -> str:
    """The target's strategy as configured ("observed" when we only watched it)."""
    for v in rec.config.get("vehicles") or []:
        if isinstance(v, dict) and v.get("role") == "target" and \
                v.get("target_mode") == "observe":
            return "observed"
    return str(((rec.config.get("mission") or {}).get("target") or {}).get("strategy", "game"))


def target_speeds(rec: Recording) -> tuple[float, float]:
    """(mean, max) m/s of the target's reported speed over the flight."""
    if not len(rec):
        return math.nan, math.nan
    ok = valid_mask(rec)[:, rec.n]
    v = np.linalg.norm(rec.velocity[:, rec.n], axis=1)[ok]
    v = v[np.isfinite(v)]
    return (float(v.mean()), float(v.max())) if len(v) else (math.nan, math.nan)


def flight_labels(recs: list[Recording]) -> list[str]:
    """Each flight's name in the comparison: its file name, or where two share one, its
    path from the files' common folder."""
    names = [r.path.name for r in recs]
    if len(set(names)) == len(names):
        return names
    paths = [r.path.resolve() for r in recs]
    root = Path(os.path.commonpath([p.parent for p in paths]))
    return [str(p.relative_to(root)) for p in paths]


def comparison_row(rec: Recording, m: dict, label: str | None = None) -> dict:
    """One flight's figures for the comparison (JSON-ready; NaN where none exists)."""
    mean, top = target_speeds(rec)
    return {
        "flight": label or rec.path.name, "file": str(rec.path), "flown_by": flown_by(m),
        "vehicles": f"{m['n']} + 1", "method": m["method"] or "-", "ticks": m["ticks"],
        "target": target_strategy(rec), "success": m["success"],
        "capture_time_s": m["capture_time_s"], "duration_s": m["duration_s"],
        "path_length_mean_m": m["path_length_mean_m"], "path_until": m["path_until"],
        "ring_wobble_rms_m": m["ring_wobble_rms_m"],
        "ring_wobble_window_s": m["ring_wobble_window_s"],
        "safety_filter_corrections": m["safety_filter_corrections"],
        "geofence_limits": m["geofence_limits"], "min_separation_m": m["min_separation_m"],
        "collisions": m["collisions"], "target_speed_mean_mps": mean,
        "target_speed_max_mps": top,
    }


def comparison_table(rows: list[dict]) -> str:
    """The comparison as a Markdown table, one row per flight."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in rows:
        cap = (f"{r['capture_time_s']:.2f} s" if r["success"]
               else f"not in {r['duration_s']:.0f} s")
        path = fmt(r["path_length_mean_m"], "m", 1) if r["ticks"] else "-"
        if r["ticks"] and r["path_until"] != "capture":
            path += " (whole flight)"
        closest = fmt(r["min_separation_m"], "m")
        if r["collisions"]:
            closest += f" ({r['collisions']} collisions)"
        cells = [r["flight"], f"{r['flown_by']}, {r['vehicles']}", r["method"], r["target"],
                 cap, path, f"{fmt(r['ring_wobble_rms_m'], 'm')} (last "
                 f"{r['ring_wobble_window_s']:g} s)", str(r["safety_filter_corrections"]),
                 str(r["geofence_limits"]), closest,
                 f"{fmt(r['target_speed_mean_mps'])} / {fmt(r['target_speed_max_mps'])} m/s"]
        lines.append("| " + " | ".join(cell(c) for c in cells) + " |")
    return "\n".join(lines)


def comparison_markdown(rows: list[dict], image: str | None = None) -> str:
    """The comparison table (and the figure) as Markdown."""
    lines = ["# Flights compared", "", comparison_table(rows)]
    lines += ["", "Ring wobble: each capture UAV's RMS over time of its distance to the target "
              "minus its mean, the worst UAV; path per UAV until the capture (or the whole "
              "flight)."]
    if image:
        lines += ["", f"![Distance to target, every flight]({image})"]
    return "\n".join(lines) + "\n"


def comparison_figure(recs: list[Recording], ms: list[dict], path: Path,
                      labels: list[str] | None = None) -> Path:
    """Each flight's distances to the target, one panel per flight, on shared axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gcs import plotting as plots

    fig, axes = plt.subplots(len(recs), 1, figsize=(8, 2.4 * len(recs) + 0.6), sharex=True,
                             sharey=True, squeeze=False)
    band = [float(np.nanmax(r.r_l + r.r_x)) for r in recs if len(r)]
    labels = labels or flight_labels(recs)
    for ax, rec, m, name in zip(axes[:, 0], recs, ms, labels, strict=True):
        n = rec.n
        if not len(rec):
            ax.set_title(f"{name}: no control tick", fontsize=9)
            continue
        tp = timeline(rec)
        s = plots.stride(len(rec))
        d = np.linalg.norm(rec.position[:, :n] - rec.position[:, n:], axis=2)
        d[~valid_mask(rec)[:, :n]] = np.nan
        plots.draw_distance(ax, tp[::s], d[::s], rec.r_l[::s], rec.r_x[::s],
                            m["capture_time_s"], list(rec.captures),
                            plots.vehicle_colours(n))
        w = m["ring_wobble_window_s"]
        if math.isfinite(m["ring_wobble_rms_m"]) and tp[-1] - tp[0] > w:
            ax.axvspan(tp[-1] - w, tp[-1], color="0.5", alpha=0.08, lw=0)
        ax.set_xlabel("")
        ax.set_title(f"{name} ({flown_by(m)}, {m['method'] or '-'}, target "
                     f"{target_strategy(rec)}): wobble {fmt(m['ring_wobble_rms_m'], 'm')}",
                     fontsize=9)
        ax.legend(fontsize=6, ncol=4, loc="upper right")
    if band:  # the ring's neighbourhood: the approach runs off the top
        axes[0, 0].set_ylim(0, 2 * max(band))
    axes[-1, 0].set_xlabel("time (s); grey: the wobble window")
    return plots.save(fig, path)


def write_comparison(recs: list[Recording], ms: list[dict], out_dir: Path
                     ) -> tuple[list[Path], list[dict]]:
    """comparison.png, comparison.json and comparison.md of the flights into out_dir;
    returns the paths and the rows."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    labels = flight_labels(recs)
    rows = [comparison_row(r, m, lab) for r, m, lab in zip(recs, ms, labels, strict=True)]
    png = comparison_figure(recs, ms, out / "comparison.png", labels)
    js = out / "comparison.json"
    js.write_text(json.dumps(jsonable(rows), indent=2) + "\n")
    md = out / "comparison.md"
    md.write_text(comparison_markdown(rows, png.name))
    return [png, js, md], rows
