"""Fitting the vehicle model (mission.vehicle) to recorded flights: `swarmcap fit`.

Every tick of a recording (gcs.log.writer) holds each vehicle's velocity command as sent
and the telemetry the tick used, with its age. The flight is cut into short windows per
vehicle (default 3 s every 1.5 s, where the vehicle flew offboard under our commands);
each window is replayed open loop through the model from the recorded state: by default
after a warm-up of `warm` s in which the model's velocity is held to the telemetry, so
its unmeasured states (PX4's integrator, the attitude, the delay line) are the flight's,
and the model's velocities are compared with the telemetry over the window. The
horizontal constants (axes east, north) and the vertical ones (up) are fitted by least
squares (mission.vehicle_fit.fit); the report gives, per axis, the RMS error of the base
model and of the fitted one, and the parameters before and after.

Timing: the command of tick k is taken as sent at the tick's mission time; the telemetry
it used is the vehicle's state `link_age` + LATENCY earlier (LATENCY: PX4's publication
to the ground station's receive, ~5 ms on PX4 SITL). Where the recording has the link's
measured round trip (`link_rtt`, TIMESYNC), each way takes half its median: the command
reaches the vehicle that much after the tick, the telemetry left it that much (at least
LATENCY) before it arrived. So the model fitted is the vehicle's, not the vehicle and its
link: the ground station adds the round trip it measures in flight on top of the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from gcs.analysis.fit_ulog import ulog_windows
from gcs.log.reader import Recording, read_recording
from gcs.log.ulog import is_ulog, read_ulog
from mission.vehicle import VehicleParams
from mission.vehicle_fit import (
    FIT_HORIZONTAL,
    FIT_VERTICAL,
    GroupFit,
    Window,
    fit,
    window_errors,
)

__all__ = ["AXES", "FitReport", "LATENCY", "fit_recordings", "format_report",
           "recording_windows", "vehicle_toml"]

LATENCY = 0.005  # s, PX4 publication -> ground-station receive
AXES = ("east", "north", "up")
OFFBOARD = "OFFBOARD"


def _half_round_trip(rec: Recording, j: int) -> float:
    """s each way: half the median round trip vehicle j's link measured (0: none). One
    figure per vehicle, so the command times keep their order."""
    if rec.link_rtt is None:
        return 0.0
    rtt = rec.link_rtt[:, j]
    ok = rtt[np.isfinite(rtt) & (rtt > 0)]
    return 0.5 * float(np.median(ok)) if len(ok) else 0.0


def _vehicle_series(rec: Recording, j: int, latency: float):
    """(t_cmd, cmd, t_meas, vel, flying) of vehicle j: the ticks with a command, the
    distinct telemetry samples at their own time, and per tick whether it flew our
    commands (offboard, armed)."""
    c = rec.command[:, j]
    has = np.all(np.isfinite(c), axis=1)
    mode = np.array([fm[j] == OFFBOARD if j < len(fm) else True for fm in rec.flight_mode],
                    dtype=bool)
    flying = has & mode & rec.armed[:, j].astype(bool)
    half = _half_round_trip(rec, j)
    tm = rec.t - rec.link_age[:, j] - max(latency, half)
    v = rec.velocity[:, j]
    ok = np.all(np.isfinite(v), axis=1) & np.isfinite(tm)
    tm, v = tm[ok], v[ok]
    keep = np.concatenate([[True], np.any(np.diff(v, axis=0) != 0, axis=1)]) if len(v) else ok[:0]
    tm, v = tm[keep], v[keep]
    order = np.argsort(tm, kind="stable")
    return (rec.t + half)[has], c[has], tm[order], v[order], rec.t[flying]


def recording_windows(rec: Recording, window: float = 3.0, hop: float = 1.5,
                      warm: float = 3.0, latency: float = LATENCY,
                      vehicles: list[str] | None = None) -> list[Window]:
    """Open-loop replay windows of every vehicle of `rec` (or those named) that flew our
    commands: `window` s scored every `hop` s, each after `warm` s of warm-up, where every
    tick from 1 s before the warm-up to the end flew offboard under a command."""
    names = rec.names
    pick = range(len(names)) if vehicles is None else [names.index(v) for v in vehicles]
    dt = rec.dt if rec.dt > 0 else 0.03
    out: list[Window] = []
    for j in pick:
        t_cmd, cmd, tm, vel, t_fly = _vehicle_series(rec, j, latency)
        if len(t_fly) < 2 or len(tm) < 2:
            continue
        # Stretches of consecutive flying ticks.
        gaps = np.flatnonzero(np.diff(t_fly) > 1.5 * dt)
        starts = np.concatenate([[0], gaps + 1])
        ends = np.concatenate([gaps, [len(t_fly) - 1]])
        for a, b in zip(starts, ends, strict=True):
            lo, hi = t_fly[a] + 1.0 + warm, t_fly[b]
            s = lo
            while s + window <= hi:
                sel = (tm >= s - warm) & (tm <= s + window)
                n_warm = int(np.sum((tm >= s - warm) & (tm < s)))
                if sel.sum() - n_warm > 0.5 * window / dt:
                    ts, vs = tm[sel], vel[sel]
                    use = (t_cmd >= ts[0] - 1.0) & (t_cmd < ts[-1])
                    out.append(Window(t_cmd[use], cmd[use], ts, vs, (0, 1, 2),
                                      f"{names[j]}@{s:.1f}", n_warm))
                s += hop
    return out


def _axis_rms(params: VehicleParams, windows) -> np.ndarray:
    e = window_errors(params, windows)
    return np.sqrt(np.nanmean(e * e, axis=0)) if len(e) else np.full(3, math.nan)


@dataclass
class FitReport:
    """What `fit_recordings` found."""

    files: list[str]
    base: VehicleParams
    fitted: VehicleParams
    groups: list[GroupFit]
    windows: int
    vehicles: list[str]
    rms_before: np.ndarray  # (3,) per axis, m/s
    rms_after: np.ndarray  # (3,)
    warm: float
    window: float


def fit_recordings(paths, base: VehicleParams | None = None, window: float = 3.0,
                   hop: float = 1.5, warm: float = 3.0, vehicles: list[str] | None = None,
                   horizontal=FIT_HORIZONTAL, vertical=FIT_VERTICAL,
                   stride: int = 1) -> FitReport:
    """Fit the model to the recordings or PX4 ULogs at `paths` (RecordingError or
    UlogError if one is neither; ValueError if they hold no window to fit)."""
    base = base if base is not None else VehicleParams()
    wins: list[Window] = []
    used: list[str] = []
    for p in paths:
        if is_ulog(p):  # a vehicle's own log: its setpoints and velocities, no link
            w = ulog_windows(read_ulog(p), window, hop, warm)
            wins += w
            used += [Path(p).stem] if w else []
            continue
        rec = read_recording(p)
        names = vehicles if vehicles is not None else None
        if names is not None:
            unknown = [v for v in names if v not in rec.names]
            if unknown:
                raise ValueError(f"{p}: no vehicle {', '.join(unknown)} (has "
                                 f"{', '.join(rec.names)})")
        w = recording_windows(rec, window, hop, warm, vehicles=names)
        wins += w
        used += sorted({x.label.split("@")[0] for x in w} - set(used))
    if not wins:
        raise ValueError("no stretch of offboard flight under recorded commands long enough "
                         f"to fit ({warm + window + 1:g} s of one vehicle)")
    fitted, groups = fit(wins, base, horizontal, vertical, stride)
    return FitReport([str(p) for p in paths], base, fitted, groups, len(wins), used,
                     _axis_rms(base, wins), _axis_rms(fitted, wins), warm, window)


def _unit(name: str) -> str:
    f = next(f for f in fields(VehicleParams) if f.name == name)
    return f.metadata["spec"].unit


def format_report(r: FitReport) -> str:
    """The fit per axis, as the terminal shows it."""
    lines = [f"fit of the vehicle model to {len(r.files)} flight(s): {r.windows} windows "
             f"of {r.window:g} s (after {r.warm:g} s warm-up) from {', '.join(r.vehicles)}"]
    lines.append("")
    lines.append("velocity RMS error, open loop over each window (m/s)")
    lines.append(f"  {'axis':6s} {'before':>8s} {'after':>8s}")
    for k, a in enumerate(AXES):
        lines.append(f"  {a:6s} {r.rms_before[k]:8.4f} {r.rms_after[k]:8.4f}")
    for g in r.groups:
        which = "horizontal (east, north)" if g.axes == (0, 1) else "vertical (up)"
        lines.append("")
        lines.append(f"{which}: RMS {g.rms_before:.4f} -> {g.rms_after:.4f} m/s "
                     f"({g.samples} residuals)")
        for f in g.free:
            b, a = getattr(r.base, f), getattr(g.params, f)
            note = "  (not identified by these flights: kept)" if f in g.unidentified else ""
            lines.append(f"  {f:9s} {b:10.4g} -> {a:10.4g} {_unit(f)}{note}")
    p = r.fitted
    lines.append("")
    lines.append(f"effective horizontal dead time (delay_h + 1/att_p): "
                 f"{r.base.dead_time:.3f} -> {p.dead_time:.3f} s")
    return "\n".join(lines)


def vehicle_toml(params: VehicleParams, comment: str = "") -> str:
    """A TOML file with one [vehicle] table of every VehicleParams field (what
    gcs.config.load_vehicle reads; `swarmcap sim / sitl --vehicle FILE`)."""
    out = []
    for line in comment.splitlines():
        out.append(f"# {line}".rstrip())
    out.append("[vehicle]")
    for f in fields(VehicleParams):
        spec = f.metadata["spec"]
        v = float(getattr(params, f.name))
        unit = f"  # {spec.unit}" if spec.unit else ""
        out.append(f"{f.name} = {v!r}{unit}")
    return "\n".join(out) + "\n"


def write_vehicle_toml(path: str | Path, params: VehicleParams, comment: str = "") -> None:
    Path(path).write_text(vehicle_toml(params, comment))
