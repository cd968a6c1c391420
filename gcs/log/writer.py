"""Flight recordings in MCAP: every tick record, the events and the mocap frames, as JSON
(topics and schemas: gcs.log.topics), readable by Foxglove.

`McapWriter` encodes and writes; the recorder process runs it (gcs.log.recorder). The
writer closes its chunk and flushes the file when told (every second there): a file cut
short reads, with `gcs.log.reader.read_recording`, up to its last flush. Times are the
tick's wall-clock log time. The configuration is
embedded as metadata ("swarmcap": names, roles, versions; "config": the configuration as
JSON, and the TOML text when the flight was read from a file).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import time
from datetime import datetime
from pathlib import Path

import msgspec
import numpy as np
from mcap.writer import CompressionType, Writer

from gcs.flight.tick import Event, TickRecord
from gcs.log import foxglove as fx
from gcs.log.topics import (
    EVENTS,
    LOOP,
    MISSION,
    MOCAP,
    PROFILE,
    SCENE,
    SCHEMA_VERSION,
    SCHEMAS,
    TF,
    pose_topic,
    state_topic,
)
from mission import scene
from mission.capture import PHASE_NAMES

__all__ = ["McapWriter", "config_json", "default_path"]

LIFETIME = 0.5  # s: a vehicle no longer drawn (lost position) leaves Foxglove's scene
ROUND = 4  # decimals kept: 0.1 mm, 0.1 mm/s; compresses far better than full doubles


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
    """A vector as a rounded list, non-finite entries as null (plain Python: numpy's
    per-call overhead on 3-vectors was most of a 33-vehicle tick's cost)."""
    vals = a.tolist() if isinstance(a, np.ndarray) else a
    return [round(float(x), ROUND) if x is not None and math.isfinite(x) else None
            for x in vals]


def _finite(vals: list) -> bool:
    return all(x is not None and math.isfinite(x) for x in vals)


def _numpy(o):
    """msgspec's hook for what it does not encode itself: numpy scalars and arrays."""
    if isinstance(o, np.generic | np.ndarray):
        return o.tolist()
    raise NotImplementedError(f"cannot encode {type(o).__name__} as JSON")


_encode = msgspec.json.Encoder(enc_hook=_numpy).encode  # NaN and inf as null


def _xyz(a) -> dict:
    x, y, z = _v(a)
    return {"x": x, "y": y, "z": z}


def _f(x: float, nd: int = ROUND):
    x = float(x)
    return round(x, nd) if math.isfinite(x) else None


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


class McapWriter:
    """Writes one flight's MCAP file: `write(item)` for each queued item (a tick record,
    an event, a mocap frame), `flush()` closes the chunk, `finish()` the file. Runs in
    the recorder's process (Recorder), or anywhere a flight is rewritten."""

    def __init__(self, path: str | Path, cfg, config_text: str | None = None,
                 command: str = "", scene_rate: float = 10.0, chunk_size: int = 512 * 1024,
                 mono0: float | None = None, wall0: int | None = None) -> None:
        self.path = Path(path)
        self._fp = open(self.path, "wb")  # noqa: SIM115 (closed by finish())
        self._w = Writer(self._fp, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library="swarmcap")
        self.cfg = cfg
        self.names = [v.name for v in cfg.captures] + [cfg.target.name]
        self.n = len(self.names) - 1
        self._mono0 = time.monotonic() if mono0 is None else mono0
        self._wall0 = time.time_ns() if wall0 is None else wall0
        self._scene_every = 1.0 / scene_rate
        self._last_scene = -math.inf
        self.messages = 0
        self._k = 0  # the file's own tick count: control runs restart theirs
        self._ids: dict[str, int] = {}
        self._register()
        meta = {"schema_version": SCHEMA_VERSION, "captures": ",".join(self.names[:-1]),
                "target": self.names[-1], "dt": repr(cfg.mission.dt), "command": command,
                "started": datetime.now().astimezone().isoformat(timespec="seconds"),
                "host": platform.node(), "pid": str(os.getppid())}
        self._w.add_metadata("swarmcap", meta)
        conf = {"json": config_json(cfg)}
        if config_text is not None:
            conf["toml"] = config_text
        self._w.add_metadata("config", conf)
        self._w.flush()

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

    def log_time(self, mono: float) -> int:
        return self._wall0 + int((mono - self._mono0) * 1e9)

    def write(self, item: tuple) -> None:
        getattr(self, "_write_" + item[0])(*item[1:])

    def flush(self) -> None:
        self._w.flush()

    def finish(self) -> None:
        try:
            self._w.finish()
        finally:
            self._fp.close()

    def _write_metadata(self, name: str, values: dict[str, str]) -> None:
        self._w.add_metadata(name, {str(k): str(v) for k, v in values.items()})

    def _put(self, topic: str, ns: int, msg: dict) -> None:
        self._w.add_message(self._ids[topic], log_time=ns, publish_time=ns,
                            data=_encode(msg))
        self.messages += 1

    def _write_event(self, mono: float, e: Event) -> None:
        ns = self.log_time(mono)
        level = fx.WARNING if e.kind in ("safety", "fault") else fx.INFO
        self._put(EVENTS, ns, {"timestamp": fx.stamp(ns), "level": level, "message": e.text,
                               "name": e.kind, "file": "", "line": 0, "t": round(e.t, 3)})

    def _write_mocap(self, frame_time: float, bodies: dict, raw: dict, rejected) -> None:
        ns = self.log_time(frame_time)

        def pose(k, p, q, **extra):
            return {"name": k, "position": _xyz(p),
                    "orientation": dict(zip("wxyz", _v(q), strict=True)), **extra}

        self._put(MOCAP, ns, {
            "frame_time": round(frame_time - self._mono0, 6),
            "raw": [pose(k, p, q) for k, (p, q) in raw.items()],
            "bodies": [pose(k, p, q, rejected=k in rejected) for k, (p, q) in bodies.items()]})

    def _write_tick(self, r: TickRecord) -> None:
        ns = self.log_time(r.mono)
        # The file's tick number, not the record's: a flight that runs its control loop
        # more than once (fly, hold, fly again) restarts r.k, and the reader keys by k.
        k = self._k
        self._k += 1
        t = round(float(r.t), 4)
        out = r.out
        self._put(MISSION, ns, {
            "k": k, "t": t, "mode": r.mode, "centre": _xyz(out.centre),
            "ring_angle": _f(out.ring_angle), "r_l": r.r_l, "r_x": r.r_x,
            "captured": bool(out.captured), "capture_time": _f(out.capture_time),
            "filtered": int(out.filtered), "fenced": int(out.fenced),
            "reassigned": bool(out.reassigned), "active": int(r.active.sum()),
            "min_separation": _f(r.min_separation), "target_known": bool(r.target_known),
            "target": {"position": _xyz(r.target_position),
                       "velocity": _xyz(r.target_velocity)}})
        self._put(LOOP, ns, {"k": k, "t": t, "lateness_ms": _f(r.lateness * 1e3, 3),
                             "compute_ms": _f(r.compute * 1e3, 3),
                             "telemetry_age_ms": _f(r.telemetry_age * 1e3, 2),
                             "overruns": int(r.overruns)})
        transforms = []
        n = r.n
        world_att = scene.attitude_enu([s.attitude for s in r.vehicles]).tolist()
        positions, velocities = r.positions.tolist(), r.velocities.tolist()
        commands = r.commands.tolist()
        for i, s in enumerate(r.vehicles):
            is_target = i == n
            p = _v(r.target_position if is_target else positions[i])
            v = _v(r.target_velocity if is_target else velocities[i])
            cmd = _v(r.target_command if is_target else commands[i])
            if is_target:
                extra = {"role": "target", "phase": None, "phase_code": -1, "assigned": -1,
                         "active": True, "game_converged": True, "game_iterations": 0}
            else:
                ph = int(out.phase[i])
                extra = {"role": "capture", "phase": PHASE_NAMES[ph], "phase_code": ph,
                         "assigned": int(out.assigned[i]), "active": bool(r.active[i]),
                         "predicted": _xyz(out.predicted[i]),
                         "game_converged": bool(out.converged[i]),
                         "game_iterations": int(out.iterations[i])}
            qw = world_att[i]
            sent = _finite(cmd)
            self._put(state_topic(s.name), ns, {
                "k": k, "t": t, "position": _xyz(p), "velocity": _xyz(v),
                "attitude_ned": dict(zip("wxyz", _v(s.attitude), strict=True)),
                "commanded": sent, **({"command": _xyz(cmd)} if sent else {}), **extra,
                "raw": {"position_ned": _xyz(s.position_ned), "velocity_ned": _xyz(
                    s.velocity_ned), "origin": _xyz(s.origin), "armed": bool(s.armed),
                        "flight_mode": s.mode, "battery": _f(s.battery, 3),
                        "connected": bool(s.connected), "link_age": _f(s.age, 3),
                        "link_rtt": _f(s.link_delay, 4) if s.link_delay > 0 else None,
                        "local_position_ok": bool(s.local_ok), "in_air": bool(s.in_air)}})
            if _finite(p):
                ps = fx.pose(p, qw)
                self._put(pose_topic(s.name), ns, {"timestamp": fx.stamp(ns),
                                                   "frame_id": "world", "pose": ps})
                transforms.append({"timestamp": fx.stamp(ns), "parent_frame_id": "world",
                                   "child_frame_id": s.name, "translation": ps["position"],
                                   "rotation": ps["orientation"]})
        self._put(TF, ns, {"transforms": transforms})
        if r.mono - self._last_scene >= self._scene_every or k % 60 == 0:
            self._last_scene = r.mono
            self._put(SCENE, ns, self._scene(ns, k, r, world_att))

    def _scene(self, ns: int, k_file: int, r: TickRecord, att) -> dict:
        ents = []
        out = r.out
        for i, name in enumerate(self.names):
            p = r.target_position if i == self.n else r.positions[i]
            if not np.isfinite(p).all():
                continue
            rgb = (scene.TARGET_COLOUR if i == self.n else
                   scene.PHASE_COLOURS[int(out.phase[i])])
            label = name if i == self.n else f"{name} {PHASE_NAMES[int(out.phase[i])]}"
            ents.append(fx.entity(ns, f"vehicle/{name}", lifetime=LIFETIME, cubes=[{
                "pose": fx.pose(p, att[i]), "size": fx.vec((0.3, 0.3, 0.08)),
                "color": fx.color(rgb)}], texts=[fx.text(np.asarray(p) + (0, 0, 0.3), label)]))
        k = int(r.active.sum())
        centre = np.asarray(out.centre)
        ring = centre + scene.circle(r.r_l, 48)[:, 0]
        pts = scene.capture_points(out.centre, r.r_l, k, out.ring_angle)
        inner = centre + scene.circle(r.r_l - r.r_x, 32)[:, 0]
        outer = centre + scene.circle(r.r_l + r.r_x, 32)[:, 0]
        pred = out.predicted[r.active & np.isfinite(out.predicted).all(1)]
        ents.append(fx.entity(ns, "pipeline", lifetime=LIFETIME, lines=[
            fx.line(ring, (20, 90, 200), kind=1),
            fx.line(inner, (60, 160, 255), kind=1, thickness=1.0, a=0.6),
            fx.line(outer, (60, 160, 255), kind=1, thickness=1.0, a=0.6)],
            spheres=[fx.sphere(q, 0.1, (20, 20, 200)) for q in pts]
            + [fx.sphere(q, 0.12, (255, 0, 200), 0.8) for q in pred]))
        if k_file % 60 == 0:  # a forced scene: the fence does not move, every ~2 s will do
            lo, hi = self.cfg.geofence
            ents.append(fx.entity(ns, "geofence", lines=[fx.line(
                scene.box_edges(lo, hi).reshape(-1, 3), (200, 60, 60), kind=2,
                thickness=1.5)]))
        return {"deletions": [], "entities": ents}
