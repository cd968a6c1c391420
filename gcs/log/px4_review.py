"""A recorded flight beside each vehicle's own PX4 log: `swarmcap report --ulog`.

Matching: a ULog is a vehicle's by its MAV_SYS_ID (the configuration's `system_id`).

Clocks: PX4 stamps in its own time since boot; the recording in the ground station's
wall clock. The commands' echo aligns them: every velocity command the ground station
sends reaches PX4's `trajectory_setpoint` bit for bit (float32), so each logged setpoint
is matched to the tick that sent that value, and its lag (PX4 time minus the tick's wall
time) is the clocks' offset plus the link's one-way delay. A line through (PX4 time, the
sending tick's wall time) gives the offset and PX4's clock rate (SITL's lockstep runs
0.8-1.5 % slow), a median every 2 s its wander about the line (tens of ms as the load
changes), half the link's measured round trip (`link_rtt`, TIMESYNC; 0 where not
recorded) the one-way delay; the residual is the rest's spread (p5-p95).
A ULog without our commands (another flight, a vehicle we did not fly) falls back to PX4's
own boot clock (`boot_time_utc_us`: tenths of a second off on SITL, 0.01-0.24 s here),
and is refused if even that puts it outside the recording.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from gcs.log.reader import Recording
from gcs.log.ulog import Px4Log, state_at
from mission.frames import GeoRef, enu_to_ned, ned_to_enu

__all__ = ["Alignment", "VehicleReview", "align", "match_vehicle", "mission_time", "review",
           "truth_in_estimate_frame"]

EXACT = 1e-3  # m/s: a float32 echo of a float64 command
SEARCH = 600.0  # s: how far apart the clocks may be for the echo (PX4 boots before flying)
WANDER_BIN = 2.0  # s of PX4 time per correction of the fitted clock line
FRESH = 0.1  # s: the ground station's view of a vehicle that fresh fits the world offset


@dataclass
class Alignment:
    """wall (epoch s) = offset + rate * PX4 time."""

    offset: float
    method: str  # "echo" (the commands in trajectory_setpoint) or "boot clock"
    rate: float = 1.0  # PX4's clock against the wall's (SITL's lockstep runs slow under load)
    matched: int = 0  # logged setpoints matched to a sent command
    logged: int = 0  # setpoints logged while the ground station commanded
    jitter_ms: float = math.nan  # p5-p95 of the matched lags about the fit
    one_way_ms: float = math.nan  # the link's one-way delay taken (half its round trip)
    boot_clock_off_s: float = math.nan  # PX4's boot_time_utc against the fit, at log start

    knots: np.ndarray = field(default_factory=lambda: np.zeros(0))  # PX4 s
    wander: np.ndarray = field(default_factory=lambda: np.zeros(0))  # s, off the line there

    def to_wall(self, t):
        t = np.asarray(t, dtype=np.float64)
        line = self.offset + self.rate * t
        return line + np.interp(t, self.knots, self.wander) if len(self.knots) else line

    @property
    def wander_ms(self) -> float:
        return float(np.abs(self.wander).max()) * 1e3 if len(self.wander) else 0.0

    def describe(self) -> str:
        if self.method == "echo":
            boot = ("" if math.isnan(self.boot_clock_off_s) else
                    f"; PX4's own boot clock is {self.boot_clock_off_s:+.3f} s off")
            return (f"commands' echo in trajectory_setpoint: {self.matched} of "
                    f"{self.logged} logged setpoints matched, PX4's clock "
                    f"{abs(self.rate - 1) * 100:.2f} % {'slow' if self.rate > 1 else 'fast'} "
                    f"against the wall's, wandering {self.wander_ms:.0f} ms about that, "
                    f"residual (p5-p95) {self.jitter_ms:.0f} ms, one-way delay "
                    f"{self.one_way_ms:.1f} ms{boot}")
        return "PX4's boot clock (boot_time_utc_us), no commands' echo: +-0.5 s"


@dataclass
class VehicleReview:
    """One vehicle's PX4 log against the recording; times are mission s (rec.t's)."""

    name: str
    log: Px4Log
    alignment: Alignment
    ours: np.ndarray  # (S,) bool: each logged setpoint is a command we sent
    sent_t: np.ndarray  # mission s of each command sent (ticks with one)
    sent_vel: np.ndarray  # (K, 3) ENU
    gap: tuple[float, float] | None  # the longest stretch without a setpoint of ours
    last_ours: float  # mission s of the last logged setpoint of ours
    modes: list[tuple[float, str]]
    left_offboard: float | None  # the first change out of Offboard after it flew ours
    landed: list[tuple[float, bool]]
    disarmed: float | None
    failsafes: list[tuple[float, str, bool]]
    messages: list[tuple[float, str]]
    est_error: dict[str, float] = field(default_factory=dict)  # against SIH's truth, m
    gcs_lag: dict[str, float] = field(default_factory=dict)  # the ground station's view
    tilt: dict[str, float] = field(default_factory=dict)  # deg: p99, max, limit
    thrust: dict[str, float] = field(default_factory=dict)  # normalised: p99, max, limit
    notes: list[str] = field(default_factory=list)

    commands_sent: int = 0  # commands the ground station sent while PX4 logged
    commands_logged: int = 0  # of those, the ones in PX4's trajectory_setpoint
    logging_hz: float = math.nan  # trajectory_setpoint's logging rate (5 Hz by default)
    world_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rec: Recording | None = field(default=None, repr=False)

    def world(self, ned: np.ndarray) -> np.ndarray:
        """PX4 local NED -> the recording's world ENU (the offset fitted on the flight)."""
        return ned_to_enu(ned) + self.world_offset

    def mission(self, t_px4) -> np.ndarray:
        """PX4 s -> the recording's mission s."""
        return mission_time(self.rec, self.alignment.to_wall(t_px4))


def match_vehicle(rec: Recording, log: Px4Log) -> str | None:
    """The recorded vehicle whose system id the ULog's MAV_SYS_ID is, or None."""
    for v in rec.config.get("vehicles", []):
        if log.sysid is not None and v.get("system_id") == log.sysid:
            return v.get("name")
    return None


def _half_rtt_s(rec: Recording, j: int) -> float:
    if rec.link_rtt is None:
        return 0.0
    ok = rec.link_rtt[:, j][np.isfinite(rec.link_rtt[:, j]) & (rec.link_rtt[:, j] > 0)]
    return 0.5 * float(np.median(ok)) if len(ok) else 0.0


def _matches(sp: np.ndarray, cmd: np.ndarray) -> list[np.ndarray]:
    """For each setpoint, the indices of the commands of the same value."""
    out = []
    for v in sp:
        out.append(np.flatnonzero(np.max(np.abs(cmd - v), axis=1) < EXACT)
                   if np.isfinite(v).all() else np.zeros(0, int))
    return out


def _unique_lags(log: Px4Log, cand, cw, predict, near: float):
    """(PX4 t, wall of the one command whose value it is within `near` of `predict`), the
    first time PX4 logged each command: MAVSDK sends the last setpoint again at 20 Hz, and
    a repeat's lag is the repeat's, not the link's."""
    first: dict[int, float] = {}
    for i, k in enumerate(cand):
        if len(k):
            lag = cw[k] - predict(log.setpoint_t[i])
            k = k[np.abs(lag) < near]
            if len(k) == 1 and int(k[0]) not in first:
                first[int(k[0])] = log.setpoint_t[i]
    return np.array(list(first.values())), np.array([cw[k] for k in first])


def _wander(t: np.ndarray, res: np.ndarray, every: float = WANDER_BIN
            ) -> tuple[np.ndarray, np.ndarray]:
    """The residuals' median in each `every` s of PX4 time (at least 5 in it): where the
    clock was off the fitted line (SITL's lockstep rate follows the machine's load)."""
    if np.ptp(t) < 2 * every:
        return np.zeros(0), np.zeros(0)
    edges = np.arange(t.min(), t.max() + every, every)
    k, c = [], []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        sel = (t >= a) & (t < b)
        if sel.sum() >= 5:
            k.append(float(np.median(t[sel])))
            c.append(float(np.median(res[sel])))
    return np.array(k), np.array(c)


def align(rec: Recording, j: int, log: Px4Log) -> tuple[Alignment | None, str]:
    """The clocks of vehicle j's ULog and the recording: (Alignment, "") or (None, why)."""
    wall = rec.wall * 1e-9
    sent = np.isfinite(rec.command[:, j]).all(axis=1)
    cmd, cw = enu_to_ned(rec.command[sent, j]), wall[sent]
    boot = log.boot_utc if math.isfinite(log.boot_utc) else math.nan
    if len(cmd) and len(log.setpoint_t):
        cand = _matches(log.setpoint_vel, cmd)
        lags = np.concatenate([cw[k] - log.setpoint_t[i] for i, k in enumerate(cand)
                               if len(k)] or [np.zeros(0)])
        if math.isfinite(boot):  # PX4's own clock, if it has one, is roughly right
            lags = lags[np.abs(lags - boot) < SEARCH]
        if len(lags):
            hist, edges = np.histogram(lags, max(1, int(np.ptp(lags) / 0.05)))
            coarse = float(edges[int(np.argmax(hist))] + 0.025)
            fit, near = (coarse, 1.0), 0.5
            for near in (0.5, 0.15, 0.06):  # re-match about the fitted line, tighter each time
                t, w = _unique_lags(log, cand, cw, lambda x, f=fit: f[0] + f[1] * x, near)
                if len(t) < 5:
                    break
                rate = float(np.polyfit(t - t[0], w, 1)[0]) if np.ptp(t) > 5.0 else 1.0
                fit = (float(np.median(w - rate * t)), rate)
            if len(t) >= 5:
                half = _half_rtt_s(rec, j)
                knots, wander = _wander(t, w - (fit[0] + fit[1] * t))
                # PX4 had a command its one-way delay after the tick sent it
                al = Alignment(fit[0] + half, "echo", fit[1], len(t), knots=knots,
                               wander=wander)
                res = w + half - al.to_wall(t)
                inside = (al.to_wall(log.setpoint_t) >= cw[0] - 0.5) & (
                    al.to_wall(log.setpoint_t) <= cw[-1] + 0.5)
                al.logged = int(inside.sum())
                al.jitter_ms = float(np.percentile(res, 95) - np.percentile(res, 5)) * 1e3
                al.one_way_ms = half * 1e3
                if math.isfinite(boot):
                    al.boot_clock_off_s = boot + log.start - float(al.to_wall(log.start))
                return al, ""
    if not math.isfinite(boot):
        return None, ("none of its setpoints is a command sent to this vehicle, and PX4 "
                      "had no clock to place it: from another flight?")
    lo, hi = log.start + boot, log.end + boot
    if not len(wall) or hi < wall[0] - 5.0 or lo > wall[-1] + 5.0:
        when = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(lo))
        rec_when = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(wall[0])) if len(wall) else "?"
        return None, (f"not this flight: PX4's clock puts its {hi - lo:.0f} s at {when} UTC, "
                      f"the recording's {np.ptp(wall) if len(wall) else 0:.0f} s at "
                      f"{rec_when} UTC")
    return Alignment(boot, "boot clock"), ""


def _stats(x: np.ndarray) -> dict[str, float]:
    x = x[np.isfinite(x)]
    if not len(x):
        return {}
    return {"median": round(float(np.median(x)), 3), "p95": round(float(np.percentile(x, 95)), 3),
            "max": round(float(x.max()), 3)}


def truth_in_estimate_frame(log: Px4Log) -> np.ndarray:
    """SIH's truth (NED about its own reference) in the estimate's frame (EKF2's origin)."""
    if not len(log.truth_t):
        return log.truth_pos
    geo = GeoRef(*log.est_ref) if all(map(math.isfinite, log.est_ref)) else None
    if geo is None or not all(map(math.isfinite, log.truth_ref)):
        return log.truth_pos
    e, n, u = geo.to_enu(*log.truth_ref)
    return log.truth_pos + np.array([n, e, -u])


def mission_time(rec: Recording, wall) -> np.ndarray:
    """Wall (epoch s) -> the recording's mission s: the ticks' own mapping, one to one
    outside them."""
    w, x = rec.wall * 1e-9, np.asarray(wall, dtype=np.float64)
    if not len(w):
        return x * math.nan
    out = np.interp(x, w, rec.t)
    return np.where(x < w[0], rec.t[0] + x - w[0], np.where(x > w[-1], rec.t[-1] + x - w[-1],
                                                            out))


def review(rec: Recording, name: str, log: Px4Log, al: Alignment) -> VehicleReview:
    """What PX4's log says of vehicle `name`'s flight, on the recording's timeline."""
    j = rec.names.index(name)

    def tm(t):
        return mission_time(rec, al.to_wall(t))

    def at(changes):
        return [(float(tm(c[0])), *c[1:]) for c in changes]

    sent = np.isfinite(rec.command[:, j]).all(axis=1)
    cmd, cw = enu_to_ned(rec.command[sent, j]), rec.wall[sent] * 1e-9
    spw = al.to_wall(log.setpoint_t)
    ours = np.zeros(len(spw), bool)
    got = set()  # the commands (tick indices) PX4 logged
    for i, k in enumerate(_matches(log.setpoint_vel, cmd) if len(cmd) else []):
        lag = spw[i] - cw[k]  # ours: the same value sent just before PX4 had it
        hit = k[(lag > -0.05) & (lag < 1.5)]
        ours[i] = len(hit) > 0
        if len(hit):
            got.add(int(hit[-1]))
    during = (cw >= spw[0]) & (cw <= spw[-1]) if len(spw) else np.zeros(len(cw), bool)
    to = mission_time(rec, spw[ours])
    gap, last = None, (float(to[-1]) if len(to) else math.nan)
    if len(to) >= 2:  # the longest stretch without a setpoint of ours while we sent
        stops = np.append(to, max(float(mission_time(rec, cw[-1])), to[-1]))
        i = int(np.argmax(np.diff(stops)))
        gap = (float(stops[i]), float(stops[i + 1]))
    modes = at(log.modes)
    left, offboard = None, False  # the first change out of Offboard once it flew ours
    for t, m in modes:
        if m == "OFFBOARD":
            offboard = True
        elif offboard and len(to) and t > to[0]:
            left = t
            break
    disarmed = next((float(tm(t)) for t, a in log.armed if not a and t > log.start), None)
    out = VehicleReview(name, log, al, ours, rec.t[sent], rec.command[sent, j], gap, last,
                        modes, left, at(log.landed), disarmed, at(log.failsafes),
                        at(log.messages), rec=rec)
    out.commands_sent, out.commands_logged = int(during.sum()), len(got)
    if len(spw) > 2:
        out.logging_hz = round(1.0 / float(np.median(np.diff(log.setpoint_t))), 1)
    if len(log.est_t):
        est_mt = tm(log.est_t)
        pos = rec.position[:, j]
        ok = np.isfinite(pos).all(axis=1) & (rec.t >= est_mt[0]) & (rec.t <= est_mt[-1])
        fresh = ok & (rec.link_age[:, j] < FRESH)
        if fresh.any():  # the world offset where the view was fresh, then its lag anywhere
            def est_at(k):
                return np.stack([np.interp(rec.t[k], est_mt, log.est_pos[:, a])
                                 for a in range(3)], axis=1)

            out.world_offset = np.median(pos[fresh] - ned_to_enu(est_at(fresh)), axis=0)
            out.gcs_lag = _stats(np.linalg.norm(pos[ok] - out.world(est_at(ok)), axis=1))
        if len(log.truth_t):
            truth = truth_in_estimate_frame(log)
            flying = _flying_mask(log, log.truth_t)
            est = np.stack([np.interp(log.truth_t, log.est_t, log.est_pos[:, a])
                            for a in range(3)], axis=1)
            out.est_error = _stats(np.linalg.norm(est - truth, axis=1)[flying])
    else:
        out.notes.append("no vehicle_local_position: no estimate to compare")
    for key, t, x, limit, nd in (("tilt", log.tilt_t, log.tilt_deg, "MPC_TILTMAX_AIR", 1),
                                 ("thrust", log.thrust_t, log.thrust, "MPC_THR_MAX", 3)):
        fly = _flying_mask(log, t) if len(t) else np.zeros(0, bool)
        if fly.any():
            setattr(out, key, {"p99": round(float(np.percentile(x[fly], 99)), nd),
                               "max": round(float(x[fly].max()), nd),
                               "limit": log.params.get(limit, math.nan)})
    return out


def _flying_mask(log: Px4Log, t: np.ndarray) -> np.ndarray:
    """Samples while PX4 was armed and not landed."""
    return state_at(log.armed, t, False) & ~state_at(log.landed, t, True)
