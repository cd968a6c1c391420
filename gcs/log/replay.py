"""Replay a recorded flight in the live view: the recording at a cursor, as tick records.

`Replay(rec)` holds a recording (gcs.log.reader) and a cursor; `seek(t)` moves it and
hands the view (or any observer) the tick record of that moment, rebuilt from the
recording, so the view draws a replay with the same code that draws a live flight; the
view sees the replay as its `timeline` and shows play / pause, speed and a time slider
instead of the operator's controls. `serve` runs it for `swarmcap replay`. With the
vehicles' ULogs (`px4`, from gcs.log.px4_report.own_estimates) the view also draws each
vehicle's own estimate, as PX4 had it, beside what the ground station saw.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np

from gcs.flight.tick import Event, TickRecord, VehicleSample, frozen
from gcs.log.reader import Recording, RecordingError
from mission.step import StepOutput

__all__ = ["Replay", "serve"]


class Replay:
    """A recording with a cursor; `seek(t)` moves it, `advance(wall_dt)` plays."""

    def __init__(self, rec: Recording, speed: float = 1.0, observer=None,
                 px4: dict[str, tuple[np.ndarray, np.ndarray]] | None = None) -> None:
        if not len(rec):
            raise RecordingError(f"{rec.path}: no control ticks to replay")
        self.rec = rec
        # each vehicle's own estimate from its ULog: {name: (mission s (T,), world (T, 3))}
        self.px4 = px4 or {}
        self.observer = observer  # gets on_tick(record) at every move of the cursor
        self.playing = True
        self.speed = speed
        self.dt = rec.dt
        self.t0, self.t1 = float(rec.t[0]), float(rec.t[-1])
        self.cursor = self.t0
        self.index = -1
        self.record: TickRecord | None = None
        self._ev_t = rec.event_times()
        self.seek(self.t0)

    @property
    def duration(self) -> float:
        return self.t1 - self.t0

    def view_setup(self):
        """The web view's fixed description of this recording (web.messages.ViewSetup)."""
        from web.messages import ViewSetup

        r = self.rec
        lo, hi = r.geofence
        return ViewSetup(tuple(r.captures), r.target, tuple(lo), tuple(hi), float(r.r_l[0]),
                         float(r.r_x[0]), r.dt)

    def seek(self, t: float) -> None:
        """Put the cursor at mission time t (clamped to the recording)."""
        r = self.rec
        self.cursor = float(min(max(t, self.t0), self.t1))
        i = int(np.clip(np.searchsorted(r.t, self.cursor, side="right") - 1, 0, len(r) - 1))
        if i == self.index:
            return
        self.index = i
        self.record = self._record(i)
        if self.observer is not None:
            self.observer.on_tick(self.record)

    def _record(self, i: int) -> TickRecord:
        r, n = self.rec, self.rec.n
        samples = tuple(VehicleSample(
            name=name, position=r.position[i, j], velocity=r.velocity[i, j],
            attitude=r.attitude[i, j], position_ned=np.full(3, np.nan),
            velocity_ned=np.full(3, np.nan), origin=np.zeros(3), armed=bool(r.armed[i, j]),
            mode=r.flight_mode[i][j], battery=float(r.battery[i, j]),
            connected=bool(r.connected[i, j]), age=float(r.link_age[i, j]), local_ok=True,
            in_air=False, link_delay=float(np.nan_to_num(r.link_rtt[i, j]))
            if r.link_rtt is not None else 0.0) for j, name in enumerate(r.names))
        out = StepOutput(
            commands=np.nan_to_num(r.command[i, :n]), phase=r.phase[i], assigned=r.assigned[i],
            centre=r.centre[i], predicted=r.predicted[i], converged=r.converged[i],
            iterations=r.iterations[i], sub=np.zeros((4, n, 3)),
            ring_angle=float(r.ring_angle[i]), captured=bool(r.captured[i]),
            capture_time=r.capture_time if r.captured[i] else float("nan"),
            filtered=int(r.filtered[i]), fenced=int(r.fenced[i]), reassigned=False)
        active = np.array(r.active[i], bool)
        active.flags.writeable = False
        return TickRecord(
            k=i, t=float(r.t[i]), mono=0.0, mode=f"replay of {r.mode[i]}",
            captures=tuple(r.captures), target=r.target, vehicles=samples,
            positions=frozen(r.position[i, :n]), velocities=frozen(r.velocity[i, :n]),
            active=active, target_position=frozen(r.position[i, n]),
            target_velocity=frozen(r.velocity[i, n]), target_known=True, out=out,
            commands=frozen(r.command[i, :n]), target_command=frozen(r.command[i, n]),
            r_l=float(r.r_l[i]), r_x=float(r.r_x[i]), min_separation=float("nan"),
            lateness=float(r.lateness_ms[i]) / 1e3, compute=float(r.compute_ms[i]) / 1e3,
            telemetry_age=float(r.telemetry_age_ms[i]) / 1e3, overruns=int(r.overruns),
            events=())

    def events_until(self) -> list[Event]:
        """The recorded events up to the cursor."""
        t = self.rec.t[self.index]
        return [Event(float(te), kind, text) for te, (_, kind, text)
                in zip(self._ev_t, self.rec.events, strict=True) if te <= t]

    def advance(self, wall_dt: float) -> None:
        """Play on by wall_dt seconds at the current speed (stops at the end)."""
        if not self.playing:
            return
        t = self.cursor + wall_dt * self.speed
        if t >= self.t1:
            t, self.playing = self.t1, False
        self.seek(t)

    def trail(self, j: int, seconds: float) -> np.ndarray:
        """Vehicle j's recorded positions over the `seconds` before the cursor."""
        r = self.rec
        i0 = int(np.searchsorted(r.t, r.t[self.index] - seconds))
        pts = r.position[i0:self.index + 1, j]
        step = max(1, len(pts) // 50)
        return pts[::-1][::step][::-1]

    def own_estimate(self) -> np.ndarray:
        """(V, 3) each vehicle's own estimate (its ULog) at the cursor; NaN without one."""
        t = self.rec.t[self.index]
        out = np.full((len(self.rec.names), 3), np.nan)
        for j, name in enumerate(self.rec.names):
            if name in self.px4:
                tt, p = self.px4[name]
                if len(tt) and tt[0] <= t <= tt[-1]:
                    i = min(int(np.searchsorted(tt, t)), len(tt) - 1)
                    out[j] = p[i]
        return out

    def own_trail(self, j: int, seconds: float) -> np.ndarray:
        """Vehicle j's own estimate over the `seconds` before the cursor."""
        name = self.rec.names[j]
        if name not in self.px4:
            return np.zeros((0, 3))
        tt, p = self.px4[name]
        t = self.rec.t[self.index]
        sel = p[(tt >= t - seconds) & (tt <= t)]
        return sel[::max(1, len(sel) // 50)]

    def plot_window(self, seconds: float) -> tuple[np.ndarray, np.ndarray]:
        """(t, distance to the target per capture UAV) over `seconds` before the cursor."""
        r = self.rec
        i0 = int(np.searchsorted(r.t, r.t[self.index] - seconds))
        sl = slice(i0, self.index + 1)
        step = max(1, (self.index + 1 - i0) // 240)
        d = np.linalg.norm(r.position[sl, :r.n] - r.position[sl, r.n:r.n + 1], axis=2)
        return r.t[sl][::step], d[::step]


async def serve(rec: Recording, host: str, port: int, speed: float = 1.0, start: float = 0.0,
                duration: float | None = None, log=print, token: str | None = None,
                px4: dict | None = None):
    """Serve the replay until cancelled (or for `duration` s of wall time)."""
    from web.view import LiveView

    replay = Replay(rec, speed, px4=px4)
    view = LiveView(replay.view_setup(), timeline=replay, host=host, port=port, token=token)
    replay.observer = view
    view.on_tick(replay.record)
    replay.seek(replay.t0 + start)
    url = view.start()
    log(f"replay: open {url}")
    t_end = None if duration is None else time.monotonic() + duration
    last = time.monotonic()
    try:
        while t_end is None or time.monotonic() < t_end:
            await asyncio.sleep(0.05)
            now = time.monotonic()
            replay.advance(now - last)
            last = now
    finally:
        view.stop()
    return replay
