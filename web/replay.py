"""`swarmcap replay FILE.mcap`: a recorded flight in the live view's own scene and panel.

`Replay` presents a recording (gcs.recording) as the flight `web.view.LiveView` draws:
links whose telemetry is the recorded one at the cursor, a `FlightState` with the tick's
decisions, the ring's radii of that moment. LiveView sees `timeline` and builds a
timeline (play, pause, speed, scrub) where the live view has its operator controls; the
same code draws both.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
import time
from types import SimpleNamespace

import numpy as np

from gcs.flight import Event, FlightState
from gcs.recording import Recording, RecordingError, read_recording
from mission.step import StepOutput

SPEEDS = ("0.25", "0.5", "1", "2", "4", "8")


class ReplayLink:
    """A vehicle as recorded, at the replay's cursor (what LiveView reads of a link)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.position = np.full(3, np.nan)
        self.velocity = np.zeros(3)
        self.attitude = np.array([1.0, 0.0, 0.0, 0.0])
        self.flight_mode = "UNKNOWN"
        self.armed = False
        self.battery = float("nan")
        self._age = float("inf")
        self._connected = False

    def age(self, now: float | None = None) -> float:
        return self._age

    def connected(self) -> bool:
        return self._connected


class Replay:
    """A recording with a cursor; `seek(t)` moves it, `advance(wall_dt)` plays."""

    timeline = True

    def __init__(self, rec: Recording, speed: float = 1.0) -> None:
        if not len(rec):
            raise RecordingError(f"{rec.path}: no control ticks to replay")
        self.rec = rec
        self.captures = [ReplayLink(n) for n in rec.captures]
        self.target = ReplayLink(rec.target)
        safety = rec.config.get("safety", {})
        self.cfg = SimpleNamespace(
            safety=SimpleNamespace(geofence_lo=tuple(safety.get("geofence_lo", (-10, -10, 0))),
                                   geofence_hi=tuple(safety.get("geofence_hi", (10, 10, 6)))),
            mission=SimpleNamespace(dt=rec.dt))
        pipe = dict(rec.config.get("mission", {}).get("pipeline", {}))
        self.mission = SimpleNamespace(params=SimpleNamespace(pipeline=SimpleNamespace(**pipe)))
        self.state = FlightState()
        self.mode = "replay"
        self.playing = True
        self.speed = speed
        self.t0, self.t1 = float(rec.t[0]), float(rec.t[-1])
        self.cursor = self.t0
        self.index = -1
        self._ev_t = rec.event_times()
        self.seek(self.t0)

    @property
    def duration(self) -> float:
        return self.t1 - self.t0

    def seek(self, t: float) -> None:
        """Put the cursor at mission time t (clamped to the recording)."""
        r = self.rec
        self.cursor = float(min(max(t, self.t0), self.t1))
        i = int(np.clip(np.searchsorted(r.t, self.cursor, side="right") - 1, 0, len(r) - 1))
        if i == self.index:
            return
        self.index = i
        links = self.captures + [self.target]
        for j, v in enumerate(links):
            v.position = r.position[i, j]
            v.velocity = r.velocity[i, j]
            v.attitude = r.attitude[i, j]
            v.flight_mode = r.flight_mode[i][j]
            v.armed = bool(r.armed[i, j])
            v.battery = float(r.battery[i, j])
            v._age = float(r.link_age[i, j])
            v._connected = bool(r.connected[i, j])
        p = self.mission.params.pipeline
        p.r_l, p.r_x = float(r.r_l[i]), float(r.r_x[i])
        n = r.n
        out = StepOutput(
            commands=np.nan_to_num(r.command[i, :n]), phase=r.phase[i], assigned=r.assigned[i],
            centre=r.centre[i], predicted=r.predicted[i], converged=r.converged[i],
            iterations=r.iterations[i], sub=np.zeros((4, n, 3)),
            ring_angle=float(r.ring_angle[i]), captured=bool(r.captured[i]),
            capture_time=r.capture_time if r.captured[i] else float("nan"),
            filtered=int(r.filtered[i]), fenced=int(r.fenced[i]), reassigned=False)
        s = self.state
        s.t, s.positions, s.velocities = float(r.t[i]), r.position[i, :n], r.velocity[i, :n]
        s.target, s.target_velocity = r.position[i, n], r.velocity[i, n]
        s.out, s.active = out, r.active[i]
        s.captured = bool(r.captured[i])
        s.capture_time = r.capture_time if s.captured else float("nan")
        s.events = [Event(float(te), kind, text) for te, (_, kind, text)
                    in zip(self._ev_t, r.events, strict=True) if te <= s.t]
        self.mode = f"replay of {r.mode[i]}"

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

    def plot_window(self, seconds: float) -> tuple[np.ndarray, np.ndarray]:
        """(t, distance to the target per capture UAV) over `seconds` before the cursor."""
        r = self.rec
        i0 = int(np.searchsorted(r.t, r.t[self.index] - seconds))
        sl = slice(i0, self.index + 1)
        step = max(1, (self.index + 1 - i0) // 240)
        d = np.linalg.norm(r.position[sl, :r.n] - r.position[sl, r.n:r.n + 1], axis=2)
        return r.t[sl][::step], d[::step]


async def serve(rec: Recording, host: str, port: int, speed: float = 1.0, start: float = 0.0,
                duration: float | None = None, log=print):
    """Serve the replay until cancelled (or for `duration` s of wall time)."""
    from web.view import LiveView

    replay = Replay(rec, speed)
    replay.seek(replay.t0 + start)
    view = LiveView(replay, host=host, port=port)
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


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="a recording (swarmcap sim / fly --record)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080,
                   help="web view port (default 8080; the next free one if taken)")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed (default 1)")
    p.add_argument("--start", type=float, default=0.0,
                   help="start this many seconds into the recording")
    p.add_argument("--duration", type=float, default=None,
                   help="stop serving after this many seconds (default: until Ctrl-C)")


def main(args: argparse.Namespace) -> int:
    try:
        rec = read_recording(args.file)
        if not len(rec):
            raise RecordingError(f"{args.file}: no control ticks to replay")
    except RecordingError as e:
        print(f"swarmcap replay: {e}", file=sys.stderr)
        return 2
    if rec.truncated:
        print(f"swarmcap replay: warning: {rec.describe()}", file=sys.stderr)
    else:
        print(rec.describe())
    if not 0 < args.speed <= 64:
        print(f"swarmcap replay: --speed {args.speed}: must be in (0, 64]", file=sys.stderr)
        return 2

    async def run() -> None:
        task = asyncio.current_task()
        loop = asyncio.get_running_loop()
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(signal.SIGINT, task.cancel)
        print("Ctrl-C to stop", flush=True)
        with contextlib.suppress(asyncio.CancelledError):
            await serve(rec, args.host, args.port, args.speed, args.start, args.duration,
                        log=lambda s: print(s, flush=True))

    asyncio.run(run())
    return 0
