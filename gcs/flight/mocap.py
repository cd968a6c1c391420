"""Motion capture: each vehicle's pose to its PX4, the mocap's health, the target's track.

A background thread waits for mocap frames (`waitForNextFrame` blocks, releasing the GIL),
converts every mapped rigid body to the world ENU frame (mission.frames: the mocap's axes,
"zup" or OptiTrack's "yup"), rejects jumps faster than `max_speed`, and forwards each
vehicle's pose, in its local NED with a body-FRD attitude, through MAVSDK's synchronous
mocap plugin (VISION_POSITION_ESTIMATE or ODOMETRY, with covariance and the capture time),
at up to `rate` Hz per vehicle. The control loop never waits on it: it reads the latest
state under a short lock; the health checks (stale after `stale` s unseen, lost after
`lost` s) are gcs.flight.mocap_health's, the sources and sinks gcs.flight.mocap_io's.
The target's rigid body feeds a constant-velocity Kalman filter (mission.tracking) whose
estimate, predicted to the tick, is the mission's target.

Timestamps: a frame's capture time is its arrival (time.monotonic) less the configured
mocap latency, passed as time_usec in microseconds of that clock. Whether it reaches PX4
in the autopilot's time depends on a converged TIMESYNC (MAVSDK 4 does none, and PX4 then
stamps a vision sample with its arrival: on PX4 SITL vehicle_visual_odometry's
timestamp_sample is its timestamp), so EKF2_EV_DELAY must carry the mocap + link latency:
gcs.flight.ekf checks it at pre-flight.

Long because the fusion thread and the state it shares with the loop (under one lock)
must be read together to see that they are consistent.
"""

from __future__ import annotations

import asyncio
import collections
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.config import GcsConfig, MocapConfig
from gcs.flight.mocap_io import MocapError
from mission.frames import enu_to_ned, mocap_to_enu, quat_enu_flu_to_ned_frd, quat_mocap_to_enu
from mission.tracking import TargetFilter

MIN_FORWARD_HZ = 50.0  # PX4's vision fusion wants >= 50 Hz per vehicle (the issue's bound)
RATE_JITTER = 0.1  # a 50 Hz mocap measures 49.8 Hz over its last frames (PX4 SITL's)
JUMP_SLACK = 0.05  # m: allowed beyond max_speed * dt (noise, frame-time jitter)
OUTLIER_EVENT_EVERY = 1.0  # s: at most one outlier event per body this often
SEND_FAIL_EVENT = 1.0  # s of failing sends in a row before an event
FUSED_WITHIN = 0.15  # m: PX4's estimate this close to the mocap's pose on the ground: fused


@dataclass
class BodyTrack:
    """One rigid body: its last accepted pose (world ENU, body FLU) and its health."""

    name: str
    vehicle: str | None
    t: float = -math.inf  # monotonic arrival of the last accepted pose
    pos: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    frames: int = 0  # accepted
    outliers: int = 0
    reset_counter: int = 0  # +1 at each re-acquisition after lost (PX4 resets its offset)
    state: str = "unseen"  # as last reported by tick()
    max_gap: float = 0.0  # s, longest interval between accepted poses
    # forwarding
    sink: Any = None
    origin: Callable[[], np.ndarray] | None = None
    next_send: float = -math.inf
    sent: int = 0
    send_errors: int = 0
    fail_since: float | None = None  # first of the current run of failed sends
    fail_reported: bool = False
    last_outlier_event: float = -math.inf
    outliers_unreported: int = 0


class MocapFusion:
    """The mocap path: frames in (a thread), poses out to PX4, health and target to the loop.

    bodies: rigid-body name -> vehicle name, every body of interest; target_body: the body
    whose fixes feed the target filter. `attach` a sink to forward a body's pose to its
    vehicle. `on_frame(t, poses, raw, rejected)` sees every frame (the recorder): the mapped
    bodies in ENU, every body as the source gave it, and the outliers' names.
    """

    def __init__(self, cfg: MocapConfig, source, bodies: Mapping[str, str],
                 target_body: str | None = None, clock: Callable[[], float] = time.monotonic
                 ) -> None:
        self.cfg = cfg
        self.source = source
        self.clock = clock
        self.tracks = {b: BodyTrack(b, v) for b, v in bodies.items()}
        self.by_vehicle = {v: b for b, v in bodies.items()}
        self._last_error = -math.inf
        self.target_body = target_body
        self.filter = TargetFilter(q=cfg.target_q, r=max(cfg.noise, 1e-4))
        self.on_frame: Callable[[float, dict, dict, list], None] | None = None
        self.param_problems: list[tuple[str, str]] = []
        self.set_params = False
        self._lock = threading.Lock()
        self._events: collections.deque[tuple[str, str]] = collections.deque(maxlen=1000)
        self._frame_times: collections.deque[float] = collections.deque(maxlen=400)
        self._latency: collections.deque[float] = collections.deque(maxlen=20000)
        self._forward: collections.deque[float] = collections.deque(maxlen=20000)
        self._process: collections.deque[float] = collections.deque(maxlen=20000)
        self.frames = 0
        self.errors = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @classmethod
    def from_config(cls, cfg: GcsConfig, source, **kw) -> MocapFusion:
        """Every vehicle's rigid body (config `body`, default its name); the target's feeds
        the filter."""
        if cfg.mocap is None:
            raise MocapError("no [mocap] table in the configuration")
        bodies = {v.rigid_body: v.name for v in cfg.vehicles}
        return cls(cfg.mocap, source, bodies, cfg.target.rigid_body, **kw)

    # -- wiring ---------------------------------------------------------------------------

    def attach_links(self, cfg: GcsConfig, links: dict) -> MocapFusion:
        """Forward each vehicle we fly (of `links`) its pose, through its own MAVSDK
        mocap plugin (gcs.flight.mocap_io.MavsdkSink, where the link's MAVSDK runs)."""
        for v in cfg.vehicles:
            link = links.get(v.name)
            if link is None or (v.role == "target" and v.target_mode != "fly"):
                continue
            self.attach(v.name, link.mocap_sink(self.cfg),
                        lambda link=link: link.origin)
        return self

    def attach(self, vehicle: str, sink, origin: Callable[[], np.ndarray]) -> None:
        """Forward `vehicle`'s body through `sink` (send(time_usec, pos_ned, q_ned_frd,
        reset_counter)), in its local NED about origin() (world ENU)."""
        tr = self.tracks[self.by_vehicle[vehicle]]
        tr.sink, tr.origin = sink, origin

    def start(self) -> MocapFusion:
        if self._thread is not None and self._thread.is_alive():
            return self
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="swarmcap-mocap", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """End the thread (a source that never returns a frame is left behind, daemon),
        then close the sinks."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                self._events.append(("fault", "mocap: source blocked at stop"))
            else:
                self._thread = None
                close = getattr(self.source, "close", None)  # a socket of ours (UdpMocap)
                if close is not None:
                    close()
        for tr in self.tracks.values():
            if tr.sink is not None and hasattr(tr.sink, "close"):
                tr.sink.close()
            tr.sink = None

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.source.waitForNextFrame()
                t = self.clock()
                bodies = self.source.rigidBodies
            except Exception as e:  # noqa: BLE001 (a source's own error types)
                self.errors += 1
                self._events.append(("fault", f"mocap: source error: {e}"))
                self._stop.wait(0.1)
                continue
            if self._stop.is_set():
                break
            try:
                self.process(t, bodies)
            except Exception as e:  # noqa: BLE001 (a bad frame must not end the feed)
                self.errors += 1
                if time.monotonic() - self._last_error >= 1.0:
                    self._last_error = time.monotonic()
                    self._events.append(("fault", f"mocap: frame dropped: {e!r}"))

    # -- one frame (the mocap thread; tests call it directly) -------------------------------

    def process(self, t: float, bodies: Mapping[str, Any]) -> None:
        """One frame received at monotonic time t: {name: RigidBody (.position (3,) in mocap
        axes, .rotation .w .x .y .z)}. The frame's bodies are converted together (the
        conversions broadcast), which keeps a frame of 5 bodies near 0.2 ms."""
        t_in = time.perf_counter()
        c = self.cfg
        t_capture = t - c.latency
        self.frames += 1
        self._frame_times.append(t)
        names, pm, qm = [], [], []
        raw, rejected = {}, []  # every body as the source gave it (mocap axes), outliers
        for name, rb in bodies.items():
            q = rb.rotation
            p = rb.position
            qq = (q.w, q.x, q.y, q.z)
            raw[name] = (p, qq)
            if name not in self.tracks:
                continue
            if not (all(math.isfinite(x) for x in p) and all(math.isfinite(x) for x in qq)) \
                    or abs(qq[0]) + abs(qq[1]) + abs(qq[2]) + abs(qq[3]) < 1e-9:
                continue  # occluded: some SDKs report NaN or a zero quaternion
            names.append(name)
            pm.append(p)
            qm.append(qq)
        poses = {}
        if names:
            P = mocap_to_enu(np.asarray(pm, dtype=np.float64), c.axes)
            Q = quat_mocap_to_enu(np.asarray(qm, dtype=np.float64), c.axes)
            out = []
            for i, name in enumerate(names):
                tr = self.tracks[name]
                p, qe = P[i], Q[i]
                poses[name] = (p, qe)
                gap = t - tr.t
                if gap < c.lost:
                    jump = math.dist(p, tr.pos)
                    if jump > c.max_speed * gap + JUMP_SLACK:
                        self._outlier(tr, t, jump, gap)
                        rejected.append(name)
                        continue
                elif tr.frames:
                    tr.reset_counter += 1  # re-acquired after lost: a new track
                if tr.frames:
                    tr.max_gap = max(tr.max_gap, gap)
                with self._lock:
                    tr.pos, tr.quat, tr.t = p, qe, t
                    tr.frames += 1
                    if name == self.target_body:
                        if gap >= c.lost:
                            self.filter.reset()
                        self.filter.update(t_capture, p)
                if tr.sink is not None and t >= tr.next_send - 0.5 / c.rate:
                    origin = tr.origin()
                    if np.isfinite(origin).all():  # origin from home: not known yet
                        out.append((tr, p - origin, qe))
            if out:
                ned = enu_to_ned(np.array([o[1] for o in out]))
                frd = quat_enu_flu_to_ned_frd(np.array([o[2] for o in out]))
                for k, (tr, _, _) in enumerate(out):
                    self._send(tr, t, t_capture, ned[k], frd[k])
        if self.on_frame is not None:
            try:
                self.on_frame(t, poses, raw, rejected)
            except Exception as e:  # noqa: BLE001 (the recorder must not stop the feed)
                self._events.append(("fault", f"mocap: frame recorder failed: {e}"))
                self.on_frame = None
        self._process.append(time.perf_counter() - t_in)

    def _outlier(self, tr: BodyTrack, t: float, jump: float, gap: float) -> None:
        tr.outliers += 1
        tr.outliers_unreported += 1
        if t - tr.last_outlier_event >= OUTLIER_EVENT_EVERY:
            n = tr.outliers_unreported
            self._events.append((
                "fault", f"mocap: {tr.name}: {n} outlier{'s' if n > 1 else ''} rejected (jump "
                f"{jump:.2f} m in {gap * 1000:.0f} ms, beyond {self.cfg.max_speed:g} m/s)"))
            tr.last_outlier_event = t
            tr.outliers_unreported = 0

    def _send(self, tr: BodyTrack, t: float, t_capture: float, ned: np.ndarray,
              q_frd: np.ndarray) -> None:
        try:
            tr.sink.send(int(t_capture * 1e6), ned, q_frd, tr.reset_counter % 256)
        except Exception as e:  # noqa: BLE001 (MAVSDK's MocapError: no system, ...)
            # MAVSDK refuses (NO_SYSTEM) until its time sync with the vehicle is up: an
            # event only once sends have failed for SEND_FAIL_EVENT s in a row.
            tr.send_errors += 1
            if tr.fail_since is None:
                tr.fail_since = t
            elif t - tr.fail_since > SEND_FAIL_EVENT and not tr.fail_reported:
                tr.fail_reported = True
                self._events.append(("fault", f"mocap: {tr.vehicle}: sends failing for "
                                     f"{t - tr.fail_since:.1f} s: {e}"))
            return
        if tr.fail_since is not None:
            if tr.fail_reported:
                self._events.append(("fault", f"mocap: {tr.vehicle}: sends resumed"))
            tr.fail_since, tr.fail_reported = None, False
        done = self.clock()
        tr.sent += 1
        tr.next_send = max(tr.next_send + 1.0 / self.cfg.rate, t - 1.0 / self.cfg.rate)
        self._latency.append(done - t_capture)
        self._forward.append(done - t)

    # -- the loop's side -------------------------------------------------------------------

    def age(self, body: str, now: float | None = None) -> float:
        """Seconds since `body`'s last accepted pose (inf: never)."""
        return (self.clock() if now is None else now) - self.tracks[body].t

    def state_of(self, body: str, now: float | None = None) -> str:
        tr = self.tracks[body]
        if tr.frames == 0:
            return "unseen"
        age = self.age(body, now)
        return "ok" if age <= self.cfg.stale else "stale" if age <= self.cfg.lost else "lost"

    def pose(self, body: str) -> tuple[float, np.ndarray, np.ndarray] | None:
        """(arrival time, world ENU position, body-FLU quaternion) of the last accepted
        pose, or None."""
        tr = self.tracks[body]
        with self._lock:
            return None if tr.frames == 0 else (tr.t, tr.pos.copy(), tr.quat.copy())

    def target_estimate(self, now: float | None = None):
        """(position (3,), velocity (3,), covariance (6, 6)) of the target predicted to
        `now`, or None before its first fix. Once lost, the estimate stops where the track
        was at `lost` and the velocity is zero (the ring waits there)."""
        if self.target_body is None:
            return None
        now = self.clock() if now is None else now
        with self._lock:
            if not self.filter.started:
                return None
            tr = self.tracks[self.target_body]
            if now - tr.t > self.cfg.lost:
                p, _, cov = self.filter.estimate(tr.t + self.cfg.lost - self.cfg.latency)
                return p, np.zeros(3), cov
            return self.filter.estimate(now)

    def events(self) -> list[tuple[str, str]]:
        """Events of the mocap thread since the last call."""
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out

    def transitions(self, now: float) -> list[tuple[str, str, str]]:
        """(body, old state, new state) of every body whose state changed since the last
        call; "unseen" bodies stay quiet."""
        out = []
        for name, tr in self.tracks.items():
            st = self.state_of(name, now)
            if st != tr.state:
                out.append((name, tr.state, st))
                tr.state = st
        return out

    # -- pre-flight ------------------------------------------------------------------------

    def preflight(self, names, now: float | None = None) -> list[tuple[str, str]]:
        """(vehicle, problem) for each of `names` (vehicle names) whose body is not seen
        now, the mocap's frame rate below MIN_FORWARD_HZ, and param_problems."""
        now = self.clock() if now is None else now
        problems = []
        for v in names:
            b = self.by_vehicle.get(v)
            if b is None:
                continue
            st = self.state_of(b, now)
            if st != "ok":
                age = self.age(b, now)
                problems.append((v, f"mocap body {b!r} " + ("never seen" if st == "unseen"
                                                            else f"unseen {age:.1f} s")))
        hz = self.frame_rate(now)
        source_rate = getattr(self.source, "frame_rate", None)  # UdpMocap: what it sends
        if callable(source_rate):
            hz = max(hz, source_rate())
        if self.frames and hz < MIN_FORWARD_HZ * (1.0 - RATE_JITTER):
            problems.append(("mocap", f"frame rate {hz:.0f} Hz below {MIN_FORWARD_HZ:g} Hz"))
        return problems + self.param_problems

    async def check_params(self, links, names, write: bool = False, settle: float = 1.0,
                           emit: Callable[[str, str], object] | None = None
                           ) -> list[tuple[str, str]]:
        """EKF2's vision settings on the vehicles `names` of `links`, compared with
        gcs.flight.ekf.mocap_rules (after up to `settle` s of frames to measure the latency);
        with write, mismatches are written. Sets and returns param_problems."""
        from gcs.flight.ekf import mocap_rules
        from gcs.flight.px4params import check_vehicles

        deadline = time.monotonic() + settle
        while len(self._forward) < 50 and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        rules = mocap_rules(self.cfg, self._median(self._forward))
        wrote: list[tuple[str, str, float, float]] = []
        found = await check_vehicles(links, rules, write=write, names=set(names), wrote=wrote)
        for vehicle, name, old, new in wrote:
            (emit or (lambda *_: None))(
                "operator", f"--set-params: {vehicle} {name} {old:g} -> {new:g}"
                        + (" (PX4 applies it after a reboot)" if name == "EKF2_EV_DELAY"
                           else ""))
        self.param_problems = [(m.vehicle, m.text()) for m in found]
        return self.param_problems

    async def check_fused(self, links, names, wait: float = 5.0) -> list[tuple[str, str]]:
        """(vehicle, problem) for each of `names` (of `links`) whose PX4 does not fuse its
        poses: no local position, or its estimate (world ENU) farther than FUSED_WITHIN from
        its body's pose after up to `wait` s; naming PX4's own complaint when it made one."""
        deadline = time.monotonic() + wait
        while True:
            problems = []
            for v in names:
                link, b = links.get(v), self.by_vehicle.get(v)
                pose = None if b is None else self.pose(b)
                if link is None or pose is None or self.tracks[b].sent == 0:
                    continue  # unseen bodies are preflight()'s
                if not link.local_ok:
                    gap = "no local position"
                else:
                    d = float(np.linalg.norm(link.position - pose[1]))
                    if d <= FUSED_WITHIN:
                        continue
                    gap = f"its position {d:.2f} m from its mocap pose"
                said = "; ".join(link.reasons(least="WARNING")[-2:])
                problems.append((v, f"EKF2 does not fuse the mocap's poses ({gap}; check "
                                 "EKF2_EV_CTRL, EKF2_HGT_REF, mocap.axes and the body's "
                                 "frame)" + (f": PX4 says {said!r}" if said else "")))
            if not problems or time.monotonic() >= deadline:
                return problems
            await asyncio.sleep(0.2)

    # -- results ---------------------------------------------------------------------------

    def frame_rate(self, now: float | None = None) -> float:
        """Hz over the last frames (0 when none in the last second)."""
        ft = list(self._frame_times)
        now = self.clock() if now is None else now
        if len(ft) < 2 or now - ft[-1] > 1.0:
            return 0.0
        return (len(ft) - 1) / (ft[-1] - ft[0])

    @staticmethod
    def _median(d) -> float:
        return float(np.median(d)) if d else 0.0

    @staticmethod
    def _p99(d) -> float | None:
        return float(np.percentile(np.fromiter(d, float), 99)) * 1000 if d else None

    def summary(self, now: float | None = None) -> dict[str, Any]:
        """The flight summary's mocap keys."""
        now = self.clock() if now is None else now
        lat = np.fromiter(self._latency, float) * 1000
        sent = [tr for tr in self.tracks.values() if tr.sink is not None or tr.sent]
        span = (self._frame_times[-1] - self._frame_times[0]) if len(self._frame_times) > 1 \
            else 0.0
        return {
            "mocap_frames": self.frames,
            "mocap_frame_rate_hz": round(self.frame_rate(now), 1),
            "mocap_latency_p50_ms": round(float(np.median(lat)), 3) if len(lat) else None,
            "mocap_latency_p99_ms": round(float(np.percentile(lat, 99)), 3) if len(lat)
            else None,
            "mocap_forward_p99_ms": _round(self._p99(self._forward)),
            "mocap_process_p99_ms": _round(self._p99(self._process)),
            "mocap_sent_per_vehicle": {tr.vehicle: tr.sent for tr in sent},
            "mocap_window_s": round(span, 2),
            "mocap_outliers": {tr.name: tr.outliers for tr in self.tracks.values()},
            "mocap_max_gap_ms": {tr.name: round(tr.max_gap * 1000, 1)
                                 for tr in self.tracks.values()},
            "mocap_age_ms": {tr.name: (round(max(0.0, self.age(tr.name, now)) * 1000, 1)
                                       if tr.frames
                                       else None) for tr in self.tracks.values()},
            "mocap_state": {tr.name: self.state_of(tr.name, now) for tr in self.tracks.values()},
            "mocap_send_errors": sum(tr.send_errors for tr in self.tracks.values()),
        }


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 3)


