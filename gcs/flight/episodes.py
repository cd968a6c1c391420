"""Evaluation episodes flown by the ground station on a live swarm (PX4 SITL).

Each episode is the embedded evaluation's (mission.sim): the same seed gives the same
start positions (`mission.sim.scenario`), the same method and target strategy, the same
success rule (the mission's own capture), timeout and hold, and it is scored as the
simulator scores (`EpisodeScore`). Between episodes the swarm stays in the air:

    park (zero velocity) -> fly to the episode's start -> settled -> the mission from
        t = 0 -> success + hold, collision, a capture UAV outside the arena, or timeout
        -> park

Flying to the start: every vehicle we fly (the target too) gets a velocity toward its
start point (PI control, at most REPOSITION_SPEED) through the separation filter and the
geofence (the filter, steering one clear of another, may send it down), so the swarm
crosses the arena without a close pass; it is settled when every vehicle is within
SETTLE_DISTANCE of its point and has moved less than SETTLE_SPEED x SETTLE_TIME over
the last SETTLE_TIME. Scored on the
vehicles' true state where the swarm has one (`truth()`: SIH's), else on the telemetry.

Long because the score must be read beside the flying it scores: each of its rules is
mission.sim's kernel's, restated tick by tick for a swarm that is not simulated.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gcs.flight.control import Control
from gcs.flight.modes import Mode
from gcs.flight.timing import LoopStats, Schedule
from mission.capture import PIPELINE, gap_error
from mission.geofence import fence_clamp
from mission.params import MissionParams
from mission.safety import filter_commands
from mission.sim import FAIL_COLLISION, FAIL_GEOFENCE, FAIL_NAMES, FAIL_NONE, FAIL_TIMEOUT, scenario

__all__ = ["Episode", "EpisodeScore", "PositioningError", "SwarmLost", "fly_episode", "park",
           "reposition"]

REPOSITION_SPEED = 4.0  # m/s, horizontal; half of it vertical
REPOSITION_GAIN = 1.5  # 1/s
REPOSITION_KI = 1.0  # 1/s^2, within INTEGRATE_WITHIN of the start
INTEGRATE_WITHIN = 1.0  # m
INTEGRAL_MAX = 0.8  # m/s
REPOSITION_SEPARATION = 0.5  # m kept between any two vehicles (starts are >= 1 m apart)
REPOSITION_TIMEOUT = 40.0  # s
SETTLE_DISTANCE = 0.35  # m
SETTLE_SPEED = 0.4  # m/s: the positions' spread over SETTLE_TIME below SETTLE_SPEED x it
SETTLE_TIME = 0.5  # s
MODE_GRACE = 3.0  # s a vehicle may show another mode than Offboard (PX4's heartbeat lags)


class PositioningError(RuntimeError):
    """The swarm did not reach an episode's start in time."""


class SwarmLost(RuntimeError):
    """The swarm cannot fly on (a vehicle's autopilot died, the flight was held or
    faulted): the episode is the worker's failure, not the method's."""


@dataclass(frozen=True)
class Episode:
    """One evaluation episode: `method`'s parameters, the scenario of `seed`."""

    method: str
    seed: int
    params: MissionParams  # sized for the swarm's capture UAVs
    timeout: float  # s
    hold: float = 0.0  # s flown on after the capture
    wobble_window: float = 30.0  # s
    min_spacing: float = 1.0  # m, between start positions (the scenario's)
    record: str | None = None  # MCAP path of the episode's recording


class EpisodeScore:
    """An episode's metrics from its ticks, as mission.sim's kernel computes them: call
    `tick(t, pos, tpos, tvel, out, active)` with the true state (capture UAVs (N, 3), the
    target) each tick; `ended` says when the episode is over; `row()` the evaluation's."""

    def __init__(self, params: MissionParams, n: int, timeout: float, hold: float,
                 window: float) -> None:
        self.kp = params.kernel()
        self.n = n
        self.dt = params.dt
        self.lo = np.asarray(params.arena.lo, float)
        self.hi = np.asarray(params.arena.hi, float)
        self.timeout, self.hold, self.window = timeout, hold, window
        self.path = np.zeros(n)
        self.min_sep = math.inf
        self.hold_sep = math.inf
        self.collisions = 0
        self.fail = FAIL_TIMEOUT
        self.capture_time = math.nan
        self.first_pipeline = math.nan
        self.gap_err = math.nan
        self.filtered = self.hold_filtered = 0
        self.iterations: list[float] = []
        self.speeds: list[float] = []
        self.dist: list[np.ndarray] = []
        self.dist_gcs: list[np.ndarray] = []  # the same on the ground station's state
        self.est_err: list[np.ndarray] = []  # truth - the ground station's view (N + 1, 3)
        self.captured_at: float | None = None
        self._k_capture = 0  # the capture's index in `dist`
        self.ended = False
        self.detail = ""  # what failed it: which vehicles, where
        self.t = 0.0
        self._prev: np.ndarray | None = None
        self._last: tuple | None = None

    def tick(self, t: float, pos: np.ndarray, tpos: np.ndarray, tvel: np.ndarray, out,
             active: np.ndarray, seen: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """`seen`: the ground station's (positions, target position), when pos / tpos
        are the truth: the ring's wobble is also measured on them."""
        if self.ended:
            return
        self.t = t
        if seen is not None:
            self.dist_gcs.append(np.linalg.norm(seen[0] - seen[1], axis=1))
            self.est_err.append(np.vstack([pos, tpos]) - np.vstack([seen[0], seen[1]]))
        holding = self.captured_at is not None
        allp = np.vstack([pos, tpos])
        d = np.linalg.norm(allp[:, None] - allp[None], axis=2)[np.triu_indices(self.n + 1, 1)]
        self.min_sep = min(self.min_sep, float(d.min()))
        if holding:
            self.hold_sep = min(self.hold_sep, float(d.min()))
        hits = int((d < 2 * self.kp.r_s).sum())
        self.collisions += hits
        self.dist.append(np.linalg.norm(pos - tpos, axis=1))
        self._last = (pos, active, tpos)
        if not holding:
            self.speeds.append(float(np.linalg.norm(tvel)))
            if self._prev is not None:
                self.path += np.linalg.norm(pos - self._prev, axis=1)
            self._prev = pos
        if hits:
            self.fail = FAIL_COLLISION if not holding else self.fail
            i, j = np.triu_indices(self.n + 1, 1)
            k = int(d.argmin())
            self.detail = (f"{_name(i[k], self.n)} and {_name(j[k], self.n)} {d[k]:.2f} m apart"
                           + (f" (seen {np.linalg.norm(_seen(seen, i[k]) - _seen(seen, j[k])):.2f}"
                              " m)" if seen is not None else ""))
            return self._end()
        outside = ((pos < self.lo) | (pos > self.hi)).any(axis=1)
        if outside.any():
            self.fail = FAIL_GEOFENCE if not holding else self.fail
            i = int(np.flatnonzero(outside)[0])
            self.detail = (f"{_name(i, self.n)} at {np.round(pos[i], 2).tolist()} outside the "
                           "arena" + (f" (seen at {np.round(seen[0][i], 2).tolist()})"
                                      if seen is not None else ""))
            return self._end()
        if holding:
            self.hold_filtered += out.filtered
            if t >= self.captured_at + self.hold - 1e-9:
                return self._end()
        else:
            self.iterations.append(float(np.mean(out.iterations)))
            if math.isnan(self.first_pipeline) and (np.asarray(out.phase) == PIPELINE).any():
                self.first_pipeline = t
            if out.captured:
                self.fail = FAIL_NONE
                self.capture_time = t
                self.gap_err = gap_error(pos, active, tpos)
                self.captured_at = t
                self._k_capture = len(self.dist) - 1
                if self.hold <= 0:
                    return self._end()
            elif t >= self.timeout - 1e-9:
                return self._end()
        self.filtered += out.filtered

    def _end(self) -> None:
        self.ended = True
        if self.captured_at is None and self._last is not None:
            self.gap_err = gap_error(*self._last)

    def wobble(self, dist: list[np.ndarray] | None = None) -> float:
        """The worst UAV's RMS of its distance to the target about its mean, over the last
        `window` s (after the capture when held); nan without a hold."""
        dist = self.dist if dist is None else dist
        if self.hold <= 0 or len(dist) < 2:
            return math.nan
        k0 = max(0, len(dist) - int(round(self.window / self.dt)) - 1)
        if self.captured_at is not None:
            k0 = max(k0, self._k_capture)
        d = np.array(dist[k0:])
        return float(d.std(axis=0).max()) if len(d) >= 2 else math.nan

    def row(self, seed: int) -> dict:
        """The evaluation's row (gcs.analysis.evaluate.run_chunk's keys)."""
        ok = self.fail == FAIL_NONE
        return {
            "seed": seed, "success": ok, "capture_time": self.capture_time,
            "path_mean": float(self.path.mean()), "path_total": float(self.path.sum()),
            "min_sep": self.min_sep, "collisions": self.collisions,
            "first_pipeline": self.first_pipeline, "gap_error": self.gap_err,
            "fail": FAIL_NAMES[self.fail], "fail_detail": self.detail,
            "iterations": float(np.mean(self.iterations)) if self.iterations else 0.0,
            "ring_wobble": self.wobble(), "hold_filtered": self.hold_filtered,
            "ring_wobble_gcs": self.wobble(self.dist_gcs) if self.dist_gcs else math.nan,
            # where the truth is known: how far the ground station's view was from it, RMS
            # over vehicles and ticks and worst, per axis (east, north, up)
            "view_error_rms_m": np.sqrt(np.mean(np.square(self.est_err), axis=(0, 1))).tolist()
            if self.est_err else None,
            "view_error_max_m": np.abs(self.est_err).max(axis=(0, 1)).tolist()
            if self.est_err else None,
            "target_speed_mean": float(np.mean(self.speeds)) if self.speeds else math.nan,
            "target_speed_max": float(np.max(self.speeds)) if self.speeds else math.nan,
        }


# -- on a flight ------------------------------------------------------------------------------


@contextlib.contextmanager
def _in_control(flight):
    """The loop in hand beats the watchdog (the flight's heartbeat does not)."""
    flight._in_control = True
    try:
        yield
    finally:
        flight._in_control = False


def _close_recorder(prepared) -> None:
    if not prepared.cancelled() and prepared.exception() is None:
        recorder = prepared.result()[1]
        if recorder is not None:
            recorder.close()


def _name(i: int, n: int) -> str:
    return f"c{i + 1}" if i < n else "the target"


def _seen(seen, i: int) -> np.ndarray:
    return seen[0][i] if i < len(seen[0]) else seen[1]


def _flown(flight) -> list:
    return [*flight.captures, *([flight.target] if flight.fly_target else [])]


def _check(flight, alive: Callable[[], str | None]) -> None:
    why = alive()
    if why:
        raise SwarmLost(why)
    if flight.mode != Mode.FLYING:
        raise SwarmLost(f"the flight is {flight.mode}, not flying")
    if flight.control.faulted:
        raise SwarmLost("; ".join(f"{k}: {v}" for k, v in flight.control.faulted.items()))
    # PX4 took one (a failsafe; landed on the floor and disarmed): not ours any more, once
    # PX4's heartbeat (1 Hz) has said so for MODE_GRACE s
    since = flight.__dict__.setdefault("_episodes_not_ours", {})
    now = time.monotonic()
    for v in _flown(flight):
        mode = v.flight_mode_name()
        if v.armed and mode == "OFFBOARD":
            since.pop(v.name, None)
        elif now - since.setdefault(v.name, now) > MODE_GRACE:
            raise SwarmLost(f"{v.name} is {mode}" + ("" if v.armed else ", disarmed"))


async def park(flight, until: Callable[[], bool], alive: Callable[[], str | None]) -> None:
    """Zero velocity to every vehicle we fly, beating the watchdog, until `until()`."""
    schedule = Schedule(flight.cfg.mission.dt)  # its own stats: nothing grows between episodes
    with _in_control(flight):
        async for _ in schedule:
            flight.watchdog.beat()
            _check(flight, alive)
            for v in _flown(flight):
                v.send_velocity(np.zeros(3))
            if until():
                return


async def reposition(flight, goals: np.ndarray, alive: Callable[[], str | None],
                     timeout: float = REPOSITION_TIMEOUT) -> float:
    """Fly every vehicle we fly to its row of `goals` (world ENU; the target's last) and
    settle there; returns the seconds it took (PositioningError after `timeout`).

    PI control on the position: PX4 regulates its velocity estimate, whose error (SIH's
    EKF2: up to ~0.5 m/s for seconds) a P loop alone leaves as a position offset; for the
    same reason "at rest" is judged on the positions (their spread over SETTLE_TIME), not
    on the velocity estimate."""
    flown = _flown(flight)
    dt = flight.cfg.mission.dt
    schedule = Schedule(dt)
    t0 = time.monotonic()
    integral = np.zeros((len(flown), 3))
    arena = flight.cfg.mission.arena
    lo, hi = np.asarray(arena.lo, float), np.asarray(arena.hi, float)
    margin = flight.cfg.mission.safety.fence_margin
    window = max(2, int(round(SETTLE_TIME / dt)))
    history: list[np.ndarray] = []
    async for _ in schedule:
        flight.watchdog.beat()
        _check(flight, alive)
        now = time.monotonic()
        pos = np.array([v.position for v in flown], float)
        vel = np.nan_to_num(np.array([v.velocity for v in flown], float))
        if not np.isfinite(pos).all():
            raise SwarmLost("a vehicle has no position")
        err = goals - pos
        near = np.linalg.norm(err, axis=1, keepdims=True) < INTEGRATE_WITHIN
        integral = np.where(near, np.clip(integral + REPOSITION_KI * err * dt,
                                          -INTEGRAL_MAX, INTEGRAL_MAX), 0.0)
        want = REPOSITION_GAIN * err + integral
        horiz = np.linalg.norm(want[:, :2], axis=1, keepdims=True)
        want[:, :2] *= np.minimum(1.0, REPOSITION_SPEED / np.maximum(horiz, 1e-9))
        want[:, 2] = np.clip(want[:, 2], -REPOSITION_SPEED / 2, REPOSITION_SPEED / 2)
        cmd, _ = filter_commands(pos, vel, want, r_min=REPOSITION_SEPARATION, a_max=3.0,
                                 v_max=REPOSITION_SPEED, tau=0.3, dt=dt)
        for x, c in zip(pos, cmd, strict=True):  # the filter may steer one to the floor
            fence_clamp(x, c, lo, hi, margin, 3.0, 0.3)
        for v, c in zip(flown, cmd, strict=True):
            v.send_velocity(c)
        history = (history + [pos])[-window:]
        spread = np.ptp(np.array(history), axis=0).max() if len(history) == window else np.inf
        if (np.linalg.norm(err, axis=1).max() < SETTLE_DISTANCE
                and spread < SETTLE_SPEED * SETTLE_TIME):
            return now - t0
        if now - t0 > timeout:
            far = np.linalg.norm(err, axis=1)
            off = ", ".join(f"{v.name} {e:.2f} m off" for v, e in zip(flown, far, strict=True)
                            if e >= SETTLE_DISTANCE)
            raise PositioningError(f"not at the episode's start after {timeout:g} s: "
                                   + (off or f"still moving ({spread:.2f} m in "
                                              f"{SETTLE_TIME:g} s)"))
    return math.nan  # pragma: no cover (the schedule never ends)


async def fly_episode(flight, ep: Episode, alive: Callable[[], str | None],
                      truth: Callable[[], np.ndarray | None] | None = None,
                      recorder: Callable | None = None) -> dict:
    """One episode on the flight's swarm (in Offboard, flying): to the start, the mission,
    scored; returns the evaluation's row with `reposition_s`, `wall_s` and `recording`.
    `alive()` names why the swarm cannot fly on (None: it can); truth() the true
    positions of the captures and the target (N + 1, 3), or None; recorder(cfg, ep) the
    episode's recorder (an observer with close()) when ep.record names a file."""
    n = len(flight.captures)
    pos0, tpos0 = scenario(ep.seed, n, ep.params, ep.min_spacing)
    goals = np.vstack([pos0, tpos0[None]]) if flight.fly_target else pos0
    t_start = time.monotonic()
    cfg = dataclasses.replace(flight.cfg, mission=ep.params)

    def prepare():  # off the loop: loading a method's compiled step takes ~0.3 s
        control = Control(cfg, flight.captures, flight.target, flight.target_source,
                          flight.fly_target, flight.event, flight._lost)
        return control, recorder(cfg, ep) if recorder and ep.record else None

    prepared = asyncio.ensure_future(asyncio.to_thread(prepare))
    try:
        with _in_control(flight):
            moved = await reposition(flight, goals, alive)
        control, rec_obs = await prepared
    except BaseException:
        prepared.add_done_callback(_close_recorder)
        raise
    flight.control = control
    score = EpisodeScore(ep.params, n, ep.timeout, ep.hold, ep.wobble_window)
    if rec_obs is not None:
        flight.observe(rec_obs)
    flight.event("operator", f"episode {ep.method} seed {ep.seed}: from its start", quiet=True)
    period = ep.params.dt
    stats = LoopStats(period)
    schedule = Schedule(period, stats)
    flight._in_control = True  # this loop beats the watchdog, not the heartbeat
    try:
        async for k in schedule:
            now = time.monotonic()
            flight.watchdog.beat()
            _check(flight, alive)
            rec = flight.control.tick(k, k * period, now, flight.mode, True,
                                      (stats.lateness[-1], stats.overruns))
            flight._notify("on_tick", rec)
            true = truth() if truth is not None else None
            seen = np.asarray(rec.positions), np.asarray(rec.target_position)
            if true is not None and np.isfinite(true).all():
                score.tick(rec.t, true[:n], true[n], np.asarray(rec.target_velocity),
                           rec.out, np.asarray(rec.active), seen)
            else:
                score.tick(rec.t, *seen, np.asarray(rec.target_velocity), rec.out,
                           np.asarray(rec.active))
            if score.ended:
                break
    finally:
        flight._in_control = False
        for v in _flown(flight):
            v.send_velocity(np.zeros(3))
        if rec_obs is not None:
            flight.observers.remove(rec_obs)
            rec_stats = await asyncio.to_thread(rec_obs.close)  # the heartbeat beats
    row = score.row(ep.seed)
    row.update({"reposition_s": moved, "wall_s": time.monotonic() - t_start,
                "tick_gap_max_s": float(np.diff(stats.times).max()) if len(stats.times) > 1
                else 0.0, "overruns": stats.overruns,
                "recording": rec_stats["path"] if rec_obs is not None else None})
    return row
