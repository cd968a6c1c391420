"""The PX4 section of a flight report: each vehicle's ULog matched, aligned and reviewed
(gcs.log.px4_review), its figures (gcs.log.px4_figures), a section of report.md and
px4.json. A ULog that cannot be used (not a ULog, cut short, another flight's or vehicle's,
no position topics) costs one line and the rest of the report is still made."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from gcs.log.markdown import cell, jsonable
from gcs.log.px4_review import VehicleReview, align, match_vehicle, review
from gcs.log.reader import Recording
from gcs.log.ulog import POSITION_TOPICS, UlogError, read_ulog, ulog_files

__all__ = ["own_estimates", "px4_section"]


def _t(x) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.2f} s"


def _m(d: dict, key: str) -> str:
    return f"{d[key]:.2f}" if key in d and math.isfinite(d[key]) else "-"


def own_estimates(rec: Recording, sources, warn, hz: float = 20.0
                  ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each vehicle's own estimate from its ULog in `sources`, on the recording's mission
    time and in its world frame, thinned to `hz`: {name: (t (T,), positions (T, 3))}."""
    out = {}
    for v in _load(rec, sources, warn):
        t = v.log.est_t
        if len(t) < 2:
            continue
        step = max(1, int(round(1.0 / (hz * float(np.median(np.diff(t)))))))
        out[v.name] = (v.mission(t[::step]), v.world(v.log.est_pos[::step]))
    return out


def _load(rec: Recording, sources, warn) -> list[VehicleReview]:
    files = ulog_files(sources)
    if not files:
        warn(f"no ULog (.ulg) in {' '.join(map(str, sources))}")
    chosen: dict[str, VehicleReview] = {}
    for f in files:
        try:
            log = read_ulog(f)
        except UlogError as e:
            warn(str(e))
            continue
        if log.truncated:
            warn(f"{f}: truncated ({log.truncated}): reviewed up to PX4 time {log.end:.1f} s")
        if missing := [t for t in POSITION_TOPICS if t in log.missing]:
            warn(f"{f}: no {' or '.join(missing)}: its estimate (and truth) left out")
        name = match_vehicle(rec, log)
        if name is None:
            ids = ", ".join(f"{v.get('name')}={v.get('system_id')}"
                            for v in rec.config.get("vehicles", []))
            warn(f"{f}: MAV_SYS_ID {log.sysid}: no vehicle of this flight has it ({ids})")
            continue
        al, why = align(rec, rec.names.index(name), log)
        if al is None:
            warn(f"{f}: MAV_SYS_ID {log.sysid} is {name}'s, but {why}")
            continue
        if al.method != "echo":
            other = [n for j, n in enumerate(rec.names)
                     if n != name and (a := align(rec, j, log)[0]) and a.method == "echo"]
            if other:
                warn(f"{f}: MAV_SYS_ID {log.sysid} is {name}'s, but its setpoints are the "
                     f"commands sent to {other[0]}: another vehicle's log? left out")
                continue
            warn(f"{f}: {name}: no command of ours in its trajectory_setpoint; aligned by "
                 "PX4's boot clock only (+-0.5 s)")
        v = review(rec, name, log, al)
        old = chosen.get(name)
        if old is not None:
            keep = max((old, v), key=lambda r: r.alignment.matched)
            drop = v if keep is old else old
            warn(f"{drop.log.path}: also {name}'s, fewer of our commands in it "
                 f"({drop.alignment.matched} vs {keep.alignment.matched}): left out")
            v = keep
        chosen[name] = v
    return [chosen[n] for n in rec.names if n in chosen]


def _summary(v: VehicleReview) -> dict:
    return {
        "vehicle": v.name, "ulog": str(v.log.path), "sysid": v.log.sysid,
        "truncated": v.log.truncated or None, "missing_topics": v.log.missing,
        "clock": {"method": v.alignment.method, "offset_s": v.alignment.offset,
                  "rate": v.alignment.rate, "matched": v.alignment.matched,
                  "logged": v.alignment.logged, "residual_ms": v.alignment.jitter_ms,
                  "one_way_delay_ms": v.alignment.one_way_ms,
                  "px4_boot_clock_off_s": v.alignment.boot_clock_off_s},
        "setpoints_logged": int(len(v.ours)), "setpoints_ours": int(v.ours.sum()),
        "commands_sent": v.commands_sent, "commands_logged": v.commands_logged,
        "setpoint_logging_hz": v.logging_hz,
        "last_setpoint_s": v.last_ours,
        "longest_without_setpoint_s": list(v.gap) if v.gap else None,
        "left_offboard_s": v.left_offboard, "disarmed_s": v.disarmed,
        "landed_s": [t for t, x in v.landed if x], "modes": [[t, m] for t, m in v.modes],
        "failsafes": [[t, f, on] for t, f, on in v.failsafes],
        "failsafes_at_log_start": v.log.failsafes_at_start,
        "estimate_vs_truth_m": v.est_error, "gcs_view_vs_estimate_m": v.gcs_lag,
        "tilt_deg": v.tilt, "thrust": v.thrust, "notes": v.notes}


def _gap(v: VehicleReview) -> str:
    if not v.gap:
        return "no setpoint of ours"
    text = f"longest without our setpoint {v.gap[1] - v.gap[0]:.2f} s from {v.gap[0]:.2f} s"
    t = v.mission(v.log.setpoint_t[v.ours])
    every = float(np.median(np.diff(t))) if len(t) > 2 else 0.0
    if v.gap[1] - v.gap[0] > 2.5 * every:  # more than PX4's logging interval: lost
        lost = int(((v.sent_t > v.gap[0] + 0.05) & (v.sent_t < v.gap[1])).sum())
        text += f": {lost} commands sent in it never reached PX4"
    else:
        text += f" (PX4 logs one every {every:.2f} s)"
    return text


def _line(v: VehicleReview) -> str:
    gap = _gap(v)
    landed = [t for t, x in v.landed if x and (v.left_offboard is None or t > v.left_offboard
                                                or t > v.last_ours)]
    return (f"{v.name}: {v.log.name}: PX4 logged {v.commands_logged} of the "
            f"{v.commands_sent} commands sent meanwhile (trajectory_setpoint logged at "
            f"{v.logging_hz:g} Hz), {gap}; "
            f"left Offboard {_t(v.left_offboard)}, landed {_t(landed[-1] if landed else None)}"
            f", disarmed {_t(v.disarmed)}; estimate vs truth median "
            f"{_m(v.est_error, 'median')} m; tilt max {_m(v.tilt, 'max')} deg")


def _markdown(rec: Recording, reviews: list[VehicleReview], figures: list[Path]) -> str:
    lines = ["", "## PX4's own logs", "",
             "Each vehicle's ULog beside the recording, on its mission time (s). "
             "Clocks aligned by the commands' echo: each velocity command the ground "
             "station sent is in PX4's `trajectory_setpoint` bit for bit; the fit of PX4 "
             "time to wall time over the matched setpoints gives the offset and the rate, "
             "its p5-p95 residual how well (see each row's clock).", "",
             "| vehicle | ULog | commands sent / logged by PX4 (its logging rate) | last "
             "setpoint from us | longest "
             "without one | left Offboard | disarmed | estimate vs truth median / p95 (m) | ground "
             "station's view vs PX4's p95 (m) | tilt p99 / max (limit, deg) | thrust p99 / "
             "max (limit) |", "|" + "---|" * 11]
    for v in reviews:
        lines.append(
            f"| {v.name} | {cell(v.log.name)} | {v.commands_sent} / {v.commands_logged} "
            f"({v.logging_hz:g} Hz) | "
            f"{_t(v.last_ours)} | "
            f"{_gap(v).removeprefix('longest without our setpoint ')} | "
            f"{_t(v.left_offboard)} | {_t(v.disarmed)} | {_m(v.est_error, 'median')} / "
            f"{_m(v.est_error, 'p95')} | {_m(v.gcs_lag, 'p95')} | {_m(v.tilt, 'p99')} / "
            f"{_m(v.tilt, 'max')} ({v.tilt.get('limit', '-')}) | {_m(v.thrust, 'p99')} / "
            f"{_m(v.thrust, 'max')} ({v.thrust.get('limit', '-')}) |")
    lines += ["", "![PX4's modes](px4_timeline.png)", ""]
    for v, fig in zip(reviews, figures, strict=True):
        modes = " -> ".join(f"{m} ({t:.1f} s)" for t, m in v.modes)
        raised = ", ".join(f"{f} at {t:.2f} s" for t, f, on in v.failsafes if on) or "none"
        if v.log.failsafes_at_start:
            raised += f" (on when logging began: {', '.join(v.log.failsafes_at_start)})"
        said = [f"{t:.2f} s {m}" for t, m in v.messages if not m.startswith("[tone_alarm]")
                and "[logger]" not in m]
        lines += [f"### {v.name}", "", f"- clock: {v.alignment.describe()}",
                  f"- PX4's modes: {modes}", f"- failsafe flags raised: {raised}",
                  *([f"- PX4 said: {'; '.join(cell(s) for s in said)}"] if said else []),
                  *[f"- {n}" for n in v.notes], "", f"![{v.name}]({fig.name})", ""]
    return "\n".join(lines) + "\n"


def px4_section(rec: Recording, out: Path, sources, warn) -> tuple[list[Path], list[str]]:
    """Review the ULogs in `sources` (files or folders) against `rec`; write the figures,
    px4.json and a section of out/report.md. (paths written, one line per vehicle)."""
    from gcs.log.px4_figures import write_timeline, write_vehicle_figure

    reviews = _load(rec, sources, warn)
    if not reviews:
        warn("no ULog of this flight's vehicles to review")
        return [], []
    out.mkdir(parents=True, exist_ok=True)
    figures = [write_vehicle_figure(rec, v, out / f"px4_{v.name}.png") for v in reviews]
    paths = [write_timeline(rec, reviews, out / "px4_timeline.png"), *figures]
    data = out / "px4.json"
    data.write_text(json.dumps(jsonable([_summary(v) for v in reviews]), indent=2) + "\n")
    md = out / "report.md"
    md.write_text((md.read_text() if md.exists() else "") + _markdown(rec, reviews, figures))
    return [*paths, data], [_line(v) for v in reviews]
