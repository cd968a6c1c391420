"""Reading a flight recording (`gcs.log.writer`) back into arrays, for replay and reports.

`read_recording(path)` streams the file record by record, so a file cut short (a process
killed mid-flight, a copy interrupted) reads up to its last complete chunk: the result says
`truncated` and how far it got. A file that is not MCAP, or holds none of our topics,
raises RecordingError with a one-line message. A flight that ended before its first
control tick (a refused take-off, say) is still a recording: no ticks, but its events.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from gcs.log.topics import EVENTS, LOOP, MISSION, MOCAP, state_topic

MAGIC = b"\x89MCAP0\r\n"


class RecordingError(ValueError):
    """The file cannot be read as a swarmcap recording; the message says why."""


@dataclass
class Recording:
    """A flight, one row per control tick (K ticks; V = N capture UAVs + the target, which
    is last)."""

    path: Path
    meta: dict[str, str]
    config: dict
    config_toml: str | None
    captures: list[str]
    target: str
    dt: float
    t: np.ndarray  # (K,) mission time, s
    wall: np.ndarray  # (K,) log time, ns since the epoch
    mode: list[str]  # (K,) the ground station's mode
    position: np.ndarray  # (K, V, 3) world ENU
    velocity: np.ndarray  # (K, V, 3)
    attitude: np.ndarray  # (K, V, 4) w x y z, NED body (as PX4 reports it)
    command: np.ndarray  # (K, V, 3) the velocity sent, NaN where none was
    phase: np.ndarray  # (K, N) phase codes
    assigned: np.ndarray  # (K, N)
    active: np.ndarray  # (K, N) bool
    predicted: np.ndarray  # (K, N, 3)
    converged: np.ndarray  # (K, N) bool
    iterations: np.ndarray  # (K, N)
    armed: np.ndarray  # (K, V) bool
    flight_mode: list[list[str]]  # (K, V)
    battery: np.ndarray  # (K, V)
    connected: np.ndarray  # (K, V) bool
    link_age: np.ndarray  # (K, V) s
    centre: np.ndarray  # (K, 3)
    ring_angle: np.ndarray  # (K,)
    r_l: np.ndarray  # (K,)
    r_x: np.ndarray  # (K,)
    captured: np.ndarray  # (K,) bool
    capture_time: float  # mission s, NaN if never
    filtered: np.ndarray  # (K,) separation-filter corrections per tick
    fenced: np.ndarray  # (K,)
    lateness_ms: np.ndarray  # (K,)
    compute_ms: np.ndarray  # (K,)
    telemetry_age_ms: np.ndarray  # (K,)
    overruns: int
    events: list[tuple[float, str, str]] = field(default_factory=list)  # (t, kind, text)
    event_wall: list[int] = field(default_factory=list)  # ns
    mocap: list[dict] = field(default_factory=list)
    truncated: bool = False
    problem: str = ""  # what stopped the reading, when truncated
    link_rtt: np.ndarray | None = None  # (K, V) s, each link's measured round trip (NaN:
    # not recorded; recordings before TIMESYNC round trips)
    position_ned: np.ndarray | None = None  # (K, V, 3) PX4's local NED as received
    ulogs: dict[str, list[str]] = field(default_factory=dict)  # each vehicle's PX4 logs

    @property
    def names(self) -> list[str]:
        return self.captures + [self.target]

    @property
    def geofence(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) of the flight's geofence: the mission's arena (recordings before
        schema 2: the [safety] table's geofence)."""
        arena = (self.config.get("mission") or {}).get("arena") or {}
        old = self.config.get("safety") or {}
        lo = arena.get("lo", old.get("geofence_lo"))
        hi = arena.get("hi", old.get("geofence_hi"))
        if lo is None or hi is None:
            from mission.params import ArenaParams

            lo, hi = ArenaParams().lo, ArenaParams().hi
        return np.asarray(lo, float), np.asarray(hi, float)

    @property
    def min_separation(self) -> float:
        """The flight's minimum separation, m: 2 r_s of its mission (or as recorded by
        schema 1)."""
        old = (self.config.get("safety") or {}).get("min_separation")
        if old is not None:
            return float(old)
        r_s = ((self.config.get("mission") or {}).get("pipeline") or {}).get("r_s")
        if r_s is None:
            from mission.params import PipelineParams

            r_s = PipelineParams().r_s
        return 2 * float(r_s)

    @property
    def n(self) -> int:
        return len(self.captures)

    def __len__(self) -> int:
        return len(self.t)

    def event_times(self) -> np.ndarray:
        """Each event's mission time (s; negative before the first control tick)."""
        if not len(self.t):
            return np.full(len(self.events), math.nan)
        return self.t[0] + (np.array(self.event_wall, float) - self.wall[0]) / 1e9

    def describe(self) -> str:
        span = f"{self.t[-1] - self.t[0]:.1f} s" if len(self.t) else "no ticks"
        s = f"{self.path}: {len(self.t)} ticks, {span}, {self.n} capture UAVs + target"
        if self.truncated:
            s += f"; truncated ({self.problem}): read up to t = " + (
                f"{self.t[-1]:.2f} s" if len(self.t) else "the start")
        return s


def _xyz(d) -> list[float]:
    if d is None:
        return [math.nan] * 3
    return [math.nan if d.get(c) is None else d[c] for c in "xyz"]


def _wxyz(d) -> list[float]:
    return [math.nan if d.get(c) is None else d[c] for c in "wxyz"]


def _num(x) -> float:
    return math.nan if x is None else float(x)


def read_recording(path: str | Path) -> Recording:
    """The recording at `path`; RecordingError if it is not one (see the module doc)."""
    path = Path(path)
    try:
        fp = open(path, "rb")  # noqa: SIM115
    except OSError as e:
        raise RecordingError(f"{path}: cannot open: {e.strerror}") from None
    with fp:
        if fp.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"{path}: not an MCAP file (no MCAP magic at the start)")
        fp.seek(0)
        return _read(path, fp)


def _read(path: Path, fp) -> Recording:
    meta: dict[str, str] = {}
    conf: dict[str, str] = {}
    topics: dict[int, str] = {}
    ticks: dict[int, dict] = {}
    events, event_wall, mocap = [], [], []
    ulogs: dict[str, list[str]] = {}
    truncated, problem = True, "no footer"
    try:
        for rec in StreamReader(fp, skip_magic=False).records:
            if isinstance(rec, Channel):
                topics[rec.id] = rec.topic
            elif isinstance(rec, Message):
                topic = topics.get(rec.channel_id)
                if topic is None:
                    continue
                msg = json.loads(rec.data)
                if topic == EVENTS:
                    events.append((msg.get("t", math.nan), msg.get("name", ""),
                                   msg.get("message", "")))
                    event_wall.append(rec.log_time)
                elif topic == MOCAP:
                    mocap.append(msg)
                elif "k" in msg:
                    row = ticks.setdefault(msg["k"], {"_ns": rec.log_time})
                    row[topic] = msg
            elif isinstance(rec, Metadata):
                if rec.name == "swarmcap":
                    meta = dict(rec.metadata)
                elif rec.name == "config":
                    conf = dict(rec.metadata)
                elif rec.name == "ulogs":
                    ulogs = {k: json.loads(v) for k, v in rec.metadata.items()}
            elif isinstance(rec, Footer):
                truncated, problem = False, ""
    except Exception as e:  # noqa: BLE001 (any damage past the cut: report what was read)
        truncated, problem = True, f"{type(e).__name__}: {e}".strip(": ")
    if not meta or "captures" not in meta or "target" not in meta:
        if truncated and not topics:
            raise RecordingError(f"{path}: truncated before its first records ({problem})")
        raise RecordingError(f"{path}: an MCAP file, but not a swarmcap recording (no "
                             "'swarmcap' metadata: recorded by something else?)")
    captures = [c for c in meta["captures"].split(",") if c]
    target = meta["target"]
    names = captures + [target]
    need = [MISSION, LOOP] + [state_topic(v) for v in names]
    rows = [ticks[k] for k in sorted(ticks) if all(t in ticks[k] for t in need)]
    if not rows and not events and not truncated:
        missing = [t for t in need if not any(t in r for r in ticks.values())]
        raise RecordingError(f"{path}: a swarmcap recording without control ticks "
                             f"(missing {', '.join(missing) or 'every tick'})")
    try:
        out = _assemble(path, meta, conf, captures, target, rows, events, event_wall, mocap,
                        truncated, problem)
        out.ulogs = ulogs
        return out
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise RecordingError(f"{path}: a swarmcap recording this version cannot read "
                             f"(schema {meta.get('schema_version', '?')}: "
                             f"{type(e).__name__} {e})") from None


def _assemble(path, meta, conf, captures, target, rows, events, event_wall, mocap,
              truncated, problem) -> Recording:
    names = captures + [target]
    n, v, k = len(captures), len(names), len(rows)
    st = [[r[state_topic(name)] for name in names] for r in rows]
    mi = [r[MISSION] for r in rows]
    lo = [r[LOOP] for r in rows]

    def per_vehicle(key, conv, shape=()):
        return np.array([[conv(s[j].get(key)) for j in range(v)] for s in st],
                        float).reshape((k, v) + shape)

    def per_capture(key, conv, default=math.nan):
        return np.array([[conv(s[j].get(key, default)) for j in range(n)] for s in st],
                        float).reshape(k, n)

    position = per_vehicle("position", _xyz, (3,))
    velocity = per_vehicle("velocity", _xyz, (3,))
    attitude = np.array([[_wxyz(s[j]["attitude_ned"]) for j in range(v)] for s in st],
                        float).reshape(k, v, 4)
    command = np.array([[_xyz(s[j].get("command")) for j in range(v)] for s in st],
                       float).reshape(k, v, 3)
    predicted = np.array([[_xyz(s[j].get("predicted")) for j in range(n)] for s in st],
                         float).reshape(k, n, 3)
    raw = [[s[j]["raw"] for j in range(v)] for s in st]
    cap_times = [m["capture_time"] for m in mi if m.get("capture_time") is not None]
    try:
        config = json.loads(conf.get("json", "{}"))
    except json.JSONDecodeError:
        config = {}
    return Recording(
        path=path, meta=meta, config=config, config_toml=conf.get("toml"),
        captures=captures, target=target, dt=float(meta.get("dt", "0.03")),
        t=np.array([m["t"] for m in mi], float), wall=np.array([r["_ns"] for r in rows],
                                                               np.int64),
        mode=[m["mode"] for m in mi], position=position, velocity=velocity,
        attitude=attitude, command=command,
        phase=per_capture("phase_code", int, -1).astype(int),
        assigned=per_capture("assigned", int, -1).astype(int),
        active=per_capture("active", bool, False).astype(bool), predicted=predicted,
        converged=per_capture("game_converged", bool, False).astype(bool),
        iterations=per_capture("game_iterations", int, 0).astype(int),
        armed=np.array([[x["armed"] for x in r] for r in raw], bool).reshape(k, v),
        flight_mode=[[x["flight_mode"] for x in r] for r in raw],
        battery=np.array([[_num(x["battery"]) for x in r] for r in raw], float).reshape(k, v),
        connected=np.array([[x["connected"] for x in r] for r in raw], bool).reshape(k, v),
        link_age=np.array([[_num(x["link_age"]) for x in r] for r in raw],
                          float).reshape(k, v),
        link_rtt=np.array([[_num(x.get("link_rtt")) for x in r] for r in raw],
                          float).reshape(k, v),
        position_ned=np.array([[_xyz(x.get("position_ned")) for x in r] for r in raw],
                              float).reshape(k, v, 3),
        centre=np.array([_xyz(m["centre"]) for m in mi], float).reshape(k, 3),
        ring_angle=np.array([_num(m["ring_angle"]) for m in mi], float),
        r_l=np.array([m["r_l"] for m in mi], float), r_x=np.array([m["r_x"] for m in mi],
                                                                   float),
        captured=np.array([m["captured"] for m in mi], bool),
        capture_time=float(cap_times[0]) if cap_times else math.nan,
        filtered=np.array([m["filtered"] for m in mi], int),
        fenced=np.array([m["fenced"] for m in mi], int),
        lateness_ms=np.array([_num(x["lateness_ms"]) for x in lo], float),
        compute_ms=np.array([_num(x["compute_ms"]) for x in lo], float),
        telemetry_age_ms=np.array([_num(x["telemetry_age_ms"]) for x in lo], float),
        overruns=int(lo[-1]["overruns"]) if lo else 0,
        events=events, event_wall=event_wall, mocap=mocap, truncated=truncated,
        problem=problem)
