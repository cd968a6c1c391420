"""Flight recording to MCAP: every tick's state, decisions and timing, and the events.

The control tick only takes a snapshot (references to the tick's fresh arrays and a few
telemetry values, ~20 us) and queues it; a writer thread encodes JSON and writes the
MCAP file, so recording costs the loop almost nothing. The writer closes its chunk and
flushes the file every `flush_every` seconds: a process killed with SIGKILL leaves a file
that reads (with `gcs.recording.read_recording`) up to that moment.

Topics (JSON encoding, JSON Schema; times are the tick's wall-clock log time):
- `/mission` (swarmcap.Mission): mission time, mode, ring centre, ring angle, radii,
  capture, safety filter/geofence counts, the target's state, per-tick minimum separation.
- `/vehicle/<name>/state` (swarmcap.VehicleState): world position, velocity, attitude, the
  command sent, phase, assignment, the game's predicted target point, convergence and
  iterations, and the raw telemetry (local NED, armed, mode, battery, link age ...).
- `/vehicle/<name>/pose` (foxglove.PoseInFrame), `/tf` (foxglove.FrameTransforms),
  `/scene` (foxglove.SceneUpdate, at `scene_rate`): what Foxglove's 3D panel draws.
- `/loop` (swarmcap.Loop): lateness, compute time, telemetry age, overruns.
- `/events` (foxglove.Log, `name` = the event's kind): operator commands, phase changes,
  faults, link changes, safety interventions.
- `/mocap` (swarmcap.MocapFrame): raw mocap frames, where mocap is used.
The configuration is embedded as metadata ("swarmcap": names, roles, versions; "config":
the configuration as JSON, and the TOML text when the flight was read from a file).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import queue
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from gcs import foxglove as fx
from mission.capture import PHASE_NAMES
from web import scene

SCHEMA_VERSION = "1"
PROFILE = "swarmcap"
MISSION, LOOP, EVENTS, TF, SCENE, MOCAP = "/mission", "/loop", "/events", "/tf", "/scene", "/mocap"
LIFETIME = 0.5  # s: a vehicle no longer drawn (lost position) leaves Foxglove's scene
ROUND = 4  # decimals kept: 0.1 mm, 0.1 mm/s; compresses far better than full doubles


_NAN3 = np.full(3, np.nan)


def state_topic(name: str) -> str:
    return f"/vehicle/{name}/state"


def pose_topic(name: str) -> str:
    return f"/vehicle/{name}/pose"


def default_path(directory: str | Path = "recordings", kind: str = "flight") -> Path:
    """recordings/<kind>-YYYYmmdd-HHMMSS.mcap (a suffix added if it exists)."""
    d = Path(directory)
    base = f"{kind}-{datetime.now():%Y%m%d-%H%M%S}"
    p = d / f"{base}.mcap"
    i = 1
    while p.exists():
        p = d / f"{base}-{i}.mcap"
        i += 1
    return p


def _v(a) -> list:
    """A vector as a rounded list, non-finite entries as null."""
    a = np.round(np.asarray(a, float), ROUND)
    if np.isfinite(a).all():
        return a.tolist()
    return [float(x) if math.isfinite(x) else None for x in a.tolist()]


def _xyz(a) -> dict:
    x, y, z = _v(a)
    return {"x": x, "y": y, "z": z}


def _f(x: float, nd: int = ROUND):
    x = float(x)
    return round(x, nd) if math.isfinite(x) else None


def _num(**k):
    return {"type": "object", "properties": k}


_N = {"type": ["number", "null"]}
_XYZ = _num(x=_N, y=_N, z=_N)
_WXYZ = _num(w=_N, x=_N, y=_N, z=_N)
_B = {"type": "boolean"}
_I = {"type": "integer"}
_S = {"type": "string"}
SCHEMAS = {
    "swarmcap.Mission": _num(
        k=_I, t=_N, mode=_S, centre=_XYZ, ring_angle=_N, r_l=_N, r_x=_N, captured=_B,
        capture_time=_N, filtered=_I, fenced=_I, reassigned=_B, active=_I,
        min_separation=_N, target=_num(position=_XYZ, velocity=_XYZ)),
    "swarmcap.VehicleState": _num(
        k=_I, t=_N, role=_S, position=_XYZ, velocity=_XYZ, attitude_ned=_WXYZ,
        commanded=_B, command=_XYZ, phase={"type": ["string", "null"]}, phase_code=_I,
        assigned=_I, active=_B, predicted=_XYZ, game_converged=_B, game_iterations=_I,
        raw=_num(position_ned=_XYZ, velocity_ned=_XYZ, origin=_XYZ, armed=_B, flight_mode=_S,
                 battery=_N, connected=_B, link_age=_N, local_position_ok=_B, in_air=_B)),
    "swarmcap.Loop": _num(k=_I, t=_N, lateness_ms=_N, compute_ms=_N, telemetry_age_ms=_N,
                          overruns=_I),
    "swarmcap.MocapFrame": _num(
        frame_time=_N,
        raw={"type": "array", "items": _num(name=_S, position=_XYZ, orientation=_WXYZ)},
        bodies={"type": "array", "items": _num(name=_S, position=_XYZ, orientation=_WXYZ,
                                               rejected=_B)}),
}


def config_json(cfg) -> str:
    """The configuration (a GcsConfig dataclass) as JSON."""
    def conv(o):
        if dataclasses.is_dataclass(o):
            return {f.name: conv(getattr(o, f.name)) for f in dataclasses.fields(o)}
        if isinstance(o, tuple | list):
            return [conv(x) for x in o]
        if isinstance(o, dict):
            return {str(k): conv(v) for k, v in o.items()}
        if isinstance(o, float) and not math.isfinite(o):
            return None
        return o

    return json.dumps(conv(cfg))


class Recorder:
    """Records one flight to `path`; `tick`, `event` and `mocap` may be called from the
    loop (they only queue), `close()` finishes the file."""

    def __init__(self, path: str | Path, flight, config_text: str | None = None,
                 command: str = "", flush_every: float = 1.0, scene_rate: float = 10.0,
                 chunk_size: int = 512 * 1024) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fp = open(self.path, "wb")  # noqa: SIM115 (closed by close())
        self._w = Writer(self._fp, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library="swarmcap")
        self.flight = flight
        self.names = [v.name for v in flight.cfg.captures] + [flight.cfg.target.name]
        self.n = len(self.names) - 1
        self._mono0 = time.monotonic()
        self._wall0 = time.time_ns()
        self._flush_every = flush_every
        self._scene_every = 1.0 / scene_rate
        self._last_scene = -math.inf
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.messages = 0
        self.tick_seconds: list[float] = []  # time each tick() took in the control loop
        self.dropped = 0
        self.error: str | None = None
        self._k = 0
        self._ids: dict[str, int] = {}
        self._register()
        cfg = flight.cfg
        meta = {"schema_version": SCHEMA_VERSION, "captures": ",".join(self.names[:-1]),
                "target": self.names[-1], "dt": repr(cfg.mission.dt), "command": command,
                "started": datetime.now().astimezone().isoformat(timespec="seconds"),
                "host": platform.node(), "pid": str(os.getpid())}
        self._w.add_metadata("swarmcap", meta)
        conf = {"json": config_json(cfg)}
        if config_text is not None:
            conf["toml"] = config_text
        self._w.add_metadata("config", conf)
        self._w.flush()
        self._thread = threading.Thread(target=self._run, name="swarmcap-recorder",
                                        daemon=True)
        self._thread.start()

    def _register(self) -> None:
        schema_ids = {}
        for name, s in {**SCHEMAS, **fx.SCHEMAS}.items():
            schema_ids[name] = self._w.register_schema(name, "jsonschema", json.dumps(s).encode())

        def chan(topic: str, schema: str) -> None:
            self._ids[topic] = self._w.register_channel(topic, "json", schema_ids[schema])

        chan(MISSION, "swarmcap.Mission")
        chan(LOOP, "swarmcap.Loop")
        chan(EVENTS, "foxglove.Log")
        chan(TF, "foxglove.FrameTransforms")
        chan(SCENE, "foxglove.SceneUpdate")
        chan(MOCAP, "swarmcap.MocapFrame")
        for name in self.names:
            chan(state_topic(name), "swarmcap.VehicleState")
            chan(pose_topic(name), "foxglove.PoseInFrame")

    # -- the loop's side: snapshots --------------------------------------------------------

    def log_time(self, mono: float) -> int:
        return self._wall0 + int((mono - self._mono0) * 1e9)

    def tick(self, now: float) -> None:
        """Snapshot the flight's last tick (call right after it)."""
        t0 = time.perf_counter()
        f = self.flight
        s = f.state
        links = list(f.captures) + [f.target]
        raw = [(getattr(v, "pos_ned", _NAN3), getattr(v, "vel_ned", _NAN3), v.origin,
                v.attitude, v.armed, v.flight_mode, v.battery, v.connected(), v.age(now),
                v.local_ok, v.in_air) for v in links]  # a mocap-only target has no NED
        st = f.stats
        timing = (st.lateness[-1] if st.lateness else math.nan,
                  st.compute[-1] if st.compute else math.nan,
                  st.telemetry_age[-1] if st.telemetry_age else math.nan, st.overruns)
        p = f.mission.params.pipeline
        sent = f.mode == "flying"
        tcmd = f._tcmd.copy() if (sent and f.fly_target) else None
        self._q.put(("tick", now, s.t, f.mode, s.positions, s.velocities, s.target,
                     s.target_velocity, s.out, s.active, s.min_sep_tick, s.captured,
                     s.capture_time, raw, timing, (float(p.r_l), float(p.r_x)), sent, tcmd))
        self.tick_seconds.append(time.perf_counter() - t0)

    def event(self, e) -> None:
        self._q.put(("event", time.monotonic(), e.t, e.kind, e.text))

    def mocap(self, frame_time: float, bodies: dict, raw: dict | None = None,
              rejected=()) -> None:
        """A mocap frame: `raw` {name: (position, quaternion wxyz)} as the source gave every
        body (its axes), `bodies` the same for the mapped ones in the world ENU frame,
        `rejected` the names rejected as outliers."""
        self._q.put(("mocap", frame_time, bodies, raw or {}, tuple(rejected)))

    def close(self) -> dict:
        """Write what is queued, finish the file (summary, footer); returns the stats."""
        self._q.put(None)
        self._thread.join(timeout=30)
        cost = np.array(self.tick_seconds or [math.nan]) * 1e3
        return {"path": str(self.path), "messages": self.messages,
                "tick_cost_p50_ms": float(np.median(cost)),
                "tick_cost_p99_ms": float(np.percentile(cost, 99)),
                "bytes": self.path.stat().st_size if self.path.exists() else 0,
                "error": self.error}

    # -- the writer thread -----------------------------------------------------------------

    def _run(self) -> None:
        last_flush = time.monotonic()
        try:
            while True:
                try:
                    item = self._q.get(timeout=self._flush_every / 2)
                except queue.Empty:
                    item = ()
                if item is None:
                    break
                if item:
                    getattr(self, "_write_" + item[0])(*item[1:])
                if time.monotonic() - last_flush >= self._flush_every:
                    self._w.flush()
                    last_flush = time.monotonic()
        except Exception as e:  # noqa: BLE001 (recording must never stop the flight)
            self.error = f"recording stopped: {e}"
            if self.flight.log:
                self.flight.log(f"recorder: {self.error}")
            while self._q.get() is not None:
                self.dropped += 1
        finally:
            try:
                self._w.finish()
            finally:
                self._fp.close()

    def _put(self, topic: str, ns: int, msg: dict) -> None:
        self._w.add_message(self._ids[topic], log_time=ns, publish_time=ns,
                            data=json.dumps(msg, separators=(",", ":")).encode())
        self.messages += 1

    def _write_event(self, mono: float, t: float, kind: str, text: str) -> None:
        ns = self.log_time(mono)
        level = fx.WARNING if kind in ("safety", "fault") else fx.INFO
        self._put(EVENTS, ns, {"timestamp": fx.stamp(ns), "level": level, "message": text,
                               "name": kind, "file": "", "line": 0, "t": round(t, 3)})

    def _write_mocap(self, frame_time: float, bodies: dict, raw: dict, rejected) -> None:
        ns = self.log_time(frame_time)

        def pose(k, p, q, **extra):
            return {"name": k, "position": _xyz(p),
                    "orientation": dict(zip("wxyz", _v(q), strict=True)), **extra}

        self._put(MOCAP, ns, {
            "frame_time": round(frame_time - self._mono0, 6),
            "raw": [pose(k, p, q) for k, (p, q) in raw.items()],
            "bodies": [pose(k, p, q, rejected=k in rejected) for k, (p, q) in bodies.items()]})

    def _write_tick(self, now, t, mode, pos, vel, tpos, tvel, out, active, min_sep, captured,
                    capture_time, raw, timing, radii, sent, tcmd) -> None:
        ns = self.log_time(now)
        k = self._k
        self._k += 1
        t = round(float(t), 4)
        n = self.n
        self._put(MISSION, ns, {
            "k": k, "t": t, "mode": mode, "centre": _xyz(out.centre),
            "ring_angle": _f(out.ring_angle), "r_l": radii[0], "r_x": radii[1],
            "captured": bool(captured), "capture_time": _f(capture_time),
            "filtered": int(out.filtered), "fenced": int(out.fenced),
            "reassigned": bool(out.reassigned), "active": int(active.sum()),
            "min_separation": _f(min_sep),
            "target": {"position": _xyz(tpos), "velocity": _xyz(tvel)}})
        lat, comp, age, over = timing
        self._put(LOOP, ns, {"k": k, "t": t, "lateness_ms": _f(lat * 1e3, 3),
                             "compute_ms": _f(comp * 1e3, 3),
                             "telemetry_age_ms": _f(age * 1e3, 2), "overruns": int(over)})
        transforms, world_att = [], []
        for i, name in enumerate(self.names):
            pned, vned, origin, att, armed, fmode, batt, conn, lage, lok, air = raw[i]
            is_target = i == n
            p = tpos if is_target else pos[i]
            v = tvel if is_target else vel[i]
            if is_target:
                cmd = tcmd
                extra = {"role": "target", "phase": None, "phase_code": -1, "assigned": -1,
                         "active": True, "game_converged": True, "game_iterations": 0}
            else:
                cmd = out.commands[i] if (sent and active[i]) else None
                ph = int(out.phase[i])
                extra = {"role": "capture", "phase": PHASE_NAMES[ph], "phase_code": ph,
                         "assigned": int(out.assigned[i]), "active": bool(active[i]),
                         "predicted": _xyz(out.predicted[i]),
                         "game_converged": bool(out.converged[i]),
                         "game_iterations": int(out.iterations[i])}
            try:
                mode_name = fmode.name
            except AttributeError:
                mode_name = str(fmode)
            qw = scene.attitude_enu(att)
            world_att.append(qw)
            self._put(state_topic(name), ns, {
                "k": k, "t": t, "position": _xyz(p), "velocity": _xyz(v),
                "attitude_ned": dict(zip("wxyz", _v(att), strict=True)),
                "commanded": cmd is not None,
                **({"command": _xyz(cmd)} if cmd is not None else {}), **extra,
                "raw": {"position_ned": _xyz(pned), "velocity_ned": _xyz(vned),
                        "origin": _xyz(origin), "armed": bool(armed), "flight_mode": mode_name,
                        "battery": _f(batt, 3), "connected": bool(conn),
                        "link_age": _f(lage, 3), "local_position_ok": bool(lok),
                        "in_air": bool(air)}})
            if np.isfinite(p).all():
                ps = fx.pose(np.round(p, ROUND), qw)
                self._put(pose_topic(name), ns, {"timestamp": fx.stamp(ns), "frame_id": "world",
                                                 "pose": ps})
                transforms.append({"timestamp": fx.stamp(ns), "parent_frame_id": "world",
                                   "child_frame_id": name,
                                   "translation": ps["position"], "rotation": ps["orientation"]})
        self._put(TF, ns, {"transforms": transforms})
        if now - self._last_scene >= self._scene_every or k % 60 == 0:
            self._last_scene = now
            self._put(SCENE, ns, self._scene(ns, pos, tpos, out, active, radii, world_att))

    def _scene(self, ns, pos, tpos, out, active, radii, att) -> dict:
        ents = []
        for i, name in enumerate(self.names):
            p = tpos if i == self.n else pos[i]
            if not np.isfinite(p).all():
                continue
            rgb = (scene.TARGET_COLOUR if i == self.n else
                   scene.PHASE_COLOURS[int(out.phase[i])])
            label = name if i == self.n else f"{name} {PHASE_NAMES[int(out.phase[i])]}"
            ents.append(fx.entity(ns, f"vehicle/{name}", lifetime=LIFETIME, cubes=[{
                "pose": fx.pose(p, att[i]), "size": fx.vec((0.3, 0.3, 0.08)),
                "color": fx.color(rgb)}], texts=[fx.text(np.asarray(p) + (0, 0, 0.3), label)]))
        r_l, r_x = radii
        k = int(active.sum())
        ring = np.asarray(out.centre) + scene.circle(r_l, 48)[:, 0]
        pts = scene.capture_points(out.centre, r_l, k, out.ring_angle)
        inner = np.asarray(out.centre) + scene.circle(r_l - r_x, 32)[:, 0]
        outer = np.asarray(out.centre) + scene.circle(r_l + r_x, 32)[:, 0]
        pred = out.predicted[active & np.isfinite(out.predicted).all(1)]
        ents.append(fx.entity(ns, "pipeline", lifetime=LIFETIME, lines=[
            fx.line(ring, (20, 90, 200), kind=1),
            fx.line(inner, (60, 160, 255), kind=1, thickness=1.0, a=0.6),
            fx.line(outer, (60, 160, 255), kind=1, thickness=1.0, a=0.6)],
            spheres=[fx.sphere(q, 0.1, (20, 20, 200)) for q in pts]
            + [fx.sphere(q, 0.12, (255, 0, 200), 0.8) for q in pred]))
        if self._k % 60 == 1:  # the fence does not move: every ~2 s is enough to seek to
            lo = np.asarray(self.flight.cfg.safety.geofence_lo, float)
            hi = np.asarray(self.flight.cfg.safety.geofence_hi, float)
            ents.append(fx.entity(ns, "geofence", lines=[fx.line(
                scene.box_edges(lo, hi).reshape(-1, 3), (200, 60, 60), kind=2,
                thickness=1.5)]))
        return {"deletions": [], "entities": ents}
