"""The report of a flight: `write_report` writes its figures, metrics.json and report.md
(the Markdown summary: what was flown, the metrics, per UAV, events, figures)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from gcs.log.metrics import flight_metrics, timeline
from gcs.log.reader import Recording
from mission.capture import PHASE_NAMES

MAX_EVENTS = 200  # rows of the Markdown event table


def jsonable(x):
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def fmt(x, unit: str = "", nd: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    text = f"{x:.{nd}f}"
    if float(text) == 0:
        text = text.lstrip("-")  # no "-0.00"
    return text + (f" {unit}" if unit else "")


def cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _wobble(m: dict) -> str:
    """The ring wobble cell: the worst UAV's, then each UAV's."""
    if not m["ring_wobble_worst_uav"]:
        return "-"
    each = ", ".join(f"{c} {fmt(v)}" for c, v in m["ring_wobble_rms_per_uav_m"].items())
    return f"{fmt(m['ring_wobble_rms_m'], 'm')} ({m['ring_wobble_worst_uav']}; {each})"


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
         f"{m['path_length_total_m']:.1f} m / {fmt(m['path_length_mean_m'], 'm')}"),
        ("minimum separation (capture UAVs and target)", closest),
        (f"collisions (closer than {m['min_separation_limit_m']:g} m)", coll),
        (f"ring wobble RMS, last {m['ring_wobble_window_s']:g} s: worst UAV (each)",
         _wobble(m)),
        ("first pipeline entry", fmt(m["first_pipeline_s"], "s")),
        ("ring gap error at capture", fmt(m["gap_error_at_capture"], "", 3)),
        ("safety-filter corrections (ticks)",
         f"{m['safety_filter_corrections']} ({m['safety_filter_ticks']})"),
        ("geofence limits", str(m["geofence_limits"])),
        ("game converged (mean iterations)", f"{fmt(100 * m['game_converged_share'], '%', 1)}"
         f" ({fmt(m['game_iterations_mean'], '', 1)})"),
        ("loop lateness p50 / p99 / max", " / ".join(fmt(lo["lateness_ms"][q])
                                                     for q in ("p50", "p99", "max")) + " ms"),
        ("compute p50 / p99 / max", " / ".join(fmt(lo["compute_ms"][q])
                                               for q in ("p50", "p99", "max")) + " ms"),
        ("period jitter p99 / max", f"{fmt(lo['jitter_ms']['p99'])} / "
         f"{fmt(lo['jitter_ms']['max'])} ms"),
        ("telemetry age p50 / p99", f"{fmt(lo['telemetry_age_ms']['p50'], '', 1)} / "
         f"{fmt(lo['telemetry_age_ms']['p99'], '', 1)} ms"),
        ("link round trip p50 / max", f"{fmt(lo['link_rtt_ms']['p50'], '', 1)} / "
         f"{fmt(lo['link_rtt_ms']['max'], '', 1)} ms"),
        ("overruns", str(lo["overruns"])),
        ("ticks, duration", f"{m['ticks']}, {m['duration_s']:.1f} s "
         f"(t = {fmt(m['t_start_s'])} ... {fmt(m['t_end_s'])} s; period {lo['period_ms']:g} ms)"),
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
        out += [f"**Truncated file** ({cell(rec.problem)}): this report covers what could be "
                f"read, up to t = {fmt(m['t_end_s'])} s.", ""]
    out += ["## Metrics", "", "| metric | value |", "|---|---|"]
    out += [f"| {a} | {cell(b)} |" for a, b in rows]
    phases = [p for p in PHASE_NAMES if any(m["phase_time_s"][c][p] > 0 for c in rec.captures)]
    out += ["", "## Per capture UAV", "",
            "| UAV | path m | max speed m/s | distance to target at "
            + ("capture" if m["success"] else "end") + " m | "
            + " | ".join(f"{p} s" for p in phases) + " |",
            "|---" * (4 + len(phases)) + "|"]
    for c in rec.captures:
        out.append(f"| {c} | {m['path_length_m'][c]:.2f} | {fmt(m['max_speed_mps'][c])} | "
                   f"{fmt(m['distance_to_target_m'][c])} | "
                   + " | ".join(f"{m['phase_time_s'][c][p]:.1f}" for p in phases) + " |")
    tname = rec.target if rec.target == "target" else f"{rec.target} (target)"
    cells = [tname, f"{m['target_path_length_m']:.2f}", fmt(m["max_speed_mps"][rec.target])]
    out.append("| " + " | ".join(cells + [""] * (1 + len(phases))) + " |")
    out += ["", "## Events (mission time)", ""]
    if m["event_list"]:
        out += ["| t (s) | kind | event |", "|---:|---|---|"]
        shown = m["event_list"][:MAX_EVENTS]
        out += [f"| {fmt(e['t_s'])} | {e['kind']} | {cell(e['text'])} |" for e in shown]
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
    from gcs import plotting as plots
    from gcs.log.figures import FIGURES  # matplotlib: only when figures are drawn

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
    mj.write_text(json.dumps(jsonable(m), indent=2) + "\n")
    md = out / "report.md"
    md.write_text(markdown(rec, m, images))
    return paths + [mj, md]
