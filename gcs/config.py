"""The ground station's configuration: vehicles, safety settings and mission parameters.

A TOML file, validated on load with messages that name the field, its value and the
allowed range:

    [[vehicle]]
    name = "c1"
    role = "capture"                # or "target"
    url = "udpin://0.0.0.0:14540"   # MAVSDK connection URL
    system_id = 1                   # MAVLink system id (matched on discovery)
    origin = [0.0, 0.0, 0.0]        # world ENU of the vehicle's local NED origin (its EKF
                                    # origin: for PX4 SITL / our simulated vehicles, the spawn),
                                    # or "home": its home position, placed by [world]

    [world]                         # geodetic reference of the world origin (needed by "home")
    lat = 47.397742
    lon = 8.545594
    alt = 488.0
    target_mode = "fly"             # targets only: "fly" (we fly a strategy) or "observe"

    [safety]
    geofence_lo = [-10.0, -10.0, 0.5]   # world ENU box, m
    geofence_hi = [10.0, 10.0, 5.5]
    fence_margin = 1.0                  # m inside the box
    min_separation = 0.3                # m, 2 r_s
    takeoff_altitude = 3.0              # m above the world origin
    low_battery = 0.25                  # fraction: refused below at pre-flight
    link_timeout = 1.0                  # s of silence before a vehicle leaves the mission
    watchdog_timeout = 0.25             # s without a tick before the watchdog holds all

    [mission]                           # the tables of mission/params.py
    method = "swarmcap"
    [mission.pipeline]
    v_e = 0.5

    [mocap]                             # optional: motion capture as every vehicle's position
    system = "vicon"                    # vicon, optitrack, qualisys, vrpn, mock, sim
    host = "192.168.1.10"               # the mocap server (not for mock and sim)
    axes = "zup"                        # the mocap's up axis: "zup" or "yup" (OptiTrack)
    rate = 100.0                        # Hz: poses forwarded to each vehicle, >= 50
    stale = 0.2                         # s unseen: the body is stale
    lost = 0.5                          # s unseen: lost, its vehicle is held or landed
    lost_action = "land"                # or "hold" (PX4 cannot hold without a position)
    max_speed = 10.0                    # m/s: a faster jump is an outlier, rejected
    noise = 0.002                       # m: position std sent as PX4's covariance
    angle_noise = 0.02                  # rad: attitude std sent as covariance
    message = "vision"                  # VISION_POSITION_ESTIMATE, or "odometry" (ODOMETRY)
    latency = 0.0                       # s: the mocap's own latency (stamps, EKF2_EV_DELAY)
    yaw = true                          # PX4 fuses the mocap's yaw (EKF2_EV_CTRL bit 3)
    target_q = 1.0                      # m^2/s^3: the target filter's white acceleration
    mock_bodies = "c1(0,0,0,1,0,0,0)"   # mock only: static bodies name(x,y,z,qw,qx,qy,qz);...

With [mocap], a vehicle's rigid body is `body = "cf1"` in its [[vehicle]] table (default:
its name); a target with target_mode = "observe" may then have no url and system_id: the
ground station only sees it through the mocap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mission.params import MissionParams, ParamError, merge_dicts, read_toml
from mission.params import from_dict as mission_from_dict

ROLES = ("capture", "target")
TARGET_MODES = ("fly", "observe")
MOCAP_SYSTEMS = ("vicon", "optitrack", "qualisys", "vrpn", "mock", "sim")
MOCAP_AXES = ("zup", "yup")
LOST_ACTIONS = ("hold", "land")
MOCAP_MESSAGES = ("vision", "odometry")


class ConfigError(ValueError):
    """The configuration is refused; the message names the field."""


@dataclass(frozen=True)
class VehicleConfig:
    name: str
    role: str
    url: str | None  # None: no MAVLink link (a target only observed by mocap)
    system_id: int | None
    origin: tuple[float, float, float] | str = (0.0, 0.0, 0.0)  # or "home"
    target_mode: str = "fly"
    body: str | None = None  # mocap rigid-body name (None: the vehicle's name)

    @property
    def rigid_body(self) -> str:
        return self.body or self.name

    @property
    def linked(self) -> bool:
        return self.url is not None


@dataclass(frozen=True)
class MocapConfig:
    """Motion capture: the source, the frame, the health limits and PX4's vision feed."""

    system: str
    host: str = ""
    axes: str = "zup"
    rate: float = 100.0
    stale: float = 0.2
    lost: float = 0.5
    lost_action: str = "land"
    max_speed: float = 10.0
    noise: float = 0.002
    angle_noise: float = 0.02
    message: str = "vision"
    latency: float = 0.0
    yaw: bool = True
    target_q: float = 1.0  # white-acceleration spectral density of the target filter
    mock_bodies: str = ""


@dataclass(frozen=True)
class SafetyConfig:
    geofence_lo: tuple[float, float, float] = (-10.0, -10.0, 0.5)
    geofence_hi: tuple[float, float, float] = (10.0, 10.0, 5.5)
    fence_margin: float = 1.0
    min_separation: float = 0.3
    takeoff_altitude: float = 3.0
    low_battery: float = 0.25
    link_timeout: float = 1.0
    watchdog_timeout: float = 0.25


@dataclass(frozen=True)
class GcsConfig:
    vehicles: tuple[VehicleConfig, ...]
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    mission: MissionParams = field(default_factory=MissionParams)
    world: tuple[float, float, float] | None = None  # lat deg, lon deg, alt m of the origin
    mocap: MocapConfig | None = None

    @property
    def linked(self) -> tuple[VehicleConfig, ...]:
        """The vehicles with a MAVLink link (an observed target may have none)."""
        return tuple(v for v in self.vehicles if v.linked)

    @property
    def captures(self) -> list[VehicleConfig]:
        return [v for v in self.vehicles if v.role == "capture"]

    @property
    def target(self) -> VehicleConfig | None:
        return next((v for v in self.vehicles if v.role == "target"), None)


def _err(name: str, value: Any, allowed: str) -> ConfigError:
    return ConfigError(f"{name} = {value!r}: {allowed}")


def _vec(name: str, v: Any) -> tuple[float, float, float]:
    if not (isinstance(v, list | tuple) and len(v) == 3 and all(
            isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c)
            for c in v)):
        raise _err(name, v, "must be [x, y, z], finite numbers (m)")
    return (float(v[0]), float(v[1]), float(v[2]))


def _number(name: str, v: Any, lo: float, hi: float) -> float:
    if not isinstance(v, int | float) or isinstance(v, bool) or not lo <= v <= hi:
        raise _err(name, v, f"must be a number in [{lo}, {hi}]")
    return float(v)


def _vehicle(i: int, d: Any) -> VehicleConfig:
    p = f"vehicle[{i}]"
    if not isinstance(d, dict):
        raise _err(p, d, "must be a table")
    known = {"name", "role", "url", "system_id", "origin", "target_mode", "body"}
    for k in d:
        if k not in known:
            raise ConfigError(f"{p}.{k}: unknown key (allowed: {', '.join(sorted(known))})")
    # An observed target (mocap sees it) may have no link: url and system_id both absent.
    linkless = (d.get("role") == "target" and d.get("target_mode") == "observe"
                and "url" not in d and "system_id" not in d)
    for k in ("name", "role") + (() if linkless else ("url", "system_id")):
        if k not in d:
            raise ConfigError(f"{p}.{k}: missing")
    name, role, url, sid = d["name"], d["role"], d.get("url"), d.get("system_id")
    if not isinstance(name, str) or not name:
        raise _err(f"{p}.name", name, "must be a non-empty string")
    if role not in ROLES:
        raise _err(f"{p}.role", role, f"must be one of {', '.join(ROLES)}")
    if not linkless and (not isinstance(url, str) or "://" not in url):
        raise _err(f"{p}.url", url, "must be a MAVSDK URL such as udpin://0.0.0.0:14540")
    if not linkless and (not isinstance(sid, int) or isinstance(sid, bool)
                         or not 1 <= sid <= 255):
        raise _err(f"{p}.system_id", sid, "must be an integer in [1, 255]")
    origin = d.get("origin", [0.0, 0.0, 0.0])
    origin = "home" if origin == "home" else _vec(f"{p}.origin", origin)
    mode = d.get("target_mode", "fly")
    if mode not in TARGET_MODES:
        raise _err(f"{p}.target_mode", mode, f"must be one of {', '.join(TARGET_MODES)}")
    body = d.get("body")
    if body is not None and (not isinstance(body, str) or not body):
        raise _err(f"{p}.body", body, "must be a non-empty string (the mocap rigid body)")
    return VehicleConfig(name, role, url, sid, origin, mode, body)


_MOCAP_LIMITS = {"rate": (50.0, 1000.0), "stale": (0.01, 5.0), "lost": (0.02, 10.0),
                 "max_speed": (0.5, 100.0), "noise": (1e-5, 1.0), "angle_noise": (1e-4, 1.0),
                 "latency": (0.0, 0.5), "target_q": (0.001, 1000.0)}
_MOCAP_CHOICES = {"system": MOCAP_SYSTEMS, "axes": MOCAP_AXES, "lost_action": LOST_ACTIONS,
                  "message": MOCAP_MESSAGES}


def _mocap(m: Any) -> MocapConfig:
    """The [mocap] table, validated: every refusal names the field and its range."""
    if not isinstance(m, dict):
        raise _err("mocap", m, "must be a table")
    known = set(MocapConfig.__dataclass_fields__)
    for k in m:
        if k not in known:
            raise ConfigError(f"mocap.{k}: unknown key (allowed: {', '.join(sorted(known))})")
    if "system" not in m:
        raise ConfigError(f"mocap.system: missing (one of {', '.join(MOCAP_SYSTEMS)})")
    vals: dict[str, Any] = {}
    for k, v in m.items():
        if k in _MOCAP_CHOICES:
            if v not in _MOCAP_CHOICES[k]:
                raise _err(f"mocap.{k}", v, f"must be one of {', '.join(_MOCAP_CHOICES[k])}")
            vals[k] = v
        elif k in _MOCAP_LIMITS:
            vals[k] = _number(f"mocap.{k}", v, *_MOCAP_LIMITS[k])
        elif k == "yaw":
            if not isinstance(v, bool):
                raise _err("mocap.yaw", v, "must be true or false")
            vals[k] = v
        elif not isinstance(v, str):
            raise _err(f"mocap.{k}", v, "must be a string")
        else:
            vals[k] = v
    cfg = MocapConfig(**vals)
    if cfg.system in ("vicon", "optitrack", "qualisys", "vrpn") and not cfg.host:
        raise ConfigError(f"mocap.host: missing (the {cfg.system} server's address)")
    if cfg.system == "mock" and not cfg.mock_bodies:
        raise ConfigError("mocap.mock_bodies: missing (static bodies for the mock: "
                          "name(x,y,z,qw,qx,qy,qz);...)")
    if not cfg.stale < cfg.lost:
        raise ConfigError(f"mocap.lost = {cfg.lost!r}: must be greater than mocap.stale "
                          f"({cfg.stale!r})")
    return cfg


def from_dict(data: dict[str, Any]) -> GcsConfig:
    """A configuration from a parsed TOML table; ConfigError names what is wrong."""
    for k in data:
        if k not in ("vehicle", "safety", "mission", "world", "mocap"):
            raise ConfigError(f"{k}: unknown key (allowed: vehicle, safety, mission, world, "
                              "mocap)")
    raw = data.get("vehicle", [])
    if not isinstance(raw, list) or not raw:
        raise ConfigError("vehicle: at least one [[vehicle]] table is needed")
    vehicles = tuple(_vehicle(i, d) for i, d in enumerate(raw))
    for attr in ("name", "system_id"):
        seen: dict[Any, int] = {}
        for i, v in enumerate(vehicles):
            key = getattr(v, attr)
            if key is None:
                continue
            if key in seen:
                raise ConfigError(f"vehicle[{i}].{attr} = {key!r}: duplicate of "
                                  f"vehicle[{seen[key]}]")
            seen[key] = i
    if not any(v.role == "capture" for v in vehicles):
        raise ConfigError("vehicle: no vehicle has role = \"capture\"")
    if sum(v.role == "target" for v in vehicles) != 1:
        raise ConfigError("vehicle: exactly one vehicle must have role = \"target\"")
    s = data.get("safety", {})
    if not isinstance(s, dict):
        raise _err("safety", s, "must be a table")
    base = SafetyConfig()
    vals: dict[str, Any] = {}
    limits = {"fence_margin": (0.0, 10.0), "min_separation": (0.05, 5.0),
              "takeoff_altitude": (0.5, 100.0), "low_battery": (0.0, 1.0),
              "link_timeout": (0.1, 30.0), "watchdog_timeout": (0.05, 5.0)}
    for k, v in s.items():
        if k in ("geofence_lo", "geofence_hi"):
            vals[k] = _vec(f"safety.{k}", v)
        elif k in limits:
            vals[k] = _number(f"safety.{k}", v, *limits[k])
        else:
            raise ConfigError(f"safety.{k}: unknown key (allowed: geofence_lo, geofence_hi, "
                              f"{', '.join(limits)})")
    safety = SafetyConfig(**{**base.__dict__, **vals})
    m = data.get("mission", {})
    if not isinstance(m, dict):
        raise _err("mission", m, "must be a table")
    # The safety table sets the mission's arena, fence margin and safety radius.
    m = merge_dicts(m, {"arena": {"lo": list(safety.geofence_lo),
                                  "hi": list(safety.geofence_hi)},
                        "safety": {"fence_margin": safety.fence_margin},
                        "pipeline": {"r_s": safety.min_separation / 2}})
    try:
        mission = mission_from_dict(m)
    except ParamError as e:
        raise ConfigError(f"mission.{e}") from None
    world = data.get("world")
    if world is not None:
        if not isinstance(world, dict) or set(world) != {"lat", "lon", "alt"}:
            raise _err("world", world, "must be a table with lat, lon (deg) and alt (m)")
        world = (_number("world.lat", world["lat"], -90.0, 90.0),
                 _number("world.lon", world["lon"], -180.0, 180.0),
                 _number("world.alt", world["alt"], -500.0, 9000.0))
    for i, v in enumerate(vehicles):
        if v.origin == "home" and world is None:
            raise ConfigError(f"vehicle[{i}].origin = 'home': needs a [world] table (lat, "
                              "lon, alt of the world origin) to place the home position")
    mocap = _mocap(data["mocap"]) if "mocap" in data else None
    seen_body: dict[str, int] = {}
    for i, v in enumerate(vehicles):
        if not v.linked and mocap is None:
            raise ConfigError(f"vehicle[{i}]: a target without url and system_id needs a "
                              "[mocap] table (it is seen only through the mocap)")
        if v.body is not None and mocap is None:
            raise ConfigError(f"vehicle[{i}].body = {v.body!r}: needs a [mocap] table")
        if mocap is not None:
            # MAVLink's vision messages have no target: every vehicle on a link fuses
            # every pose sent on it (gcs.link.connect_isolated).
            same = [j for j, w in enumerate(vehicles[:i]) if v.linked and w.url == v.url]
            if same:
                raise ConfigError(f"vehicle[{i}].url = {v.url!r}: shared with vehicle"
                                  f"[{same[0]}]; with [mocap] each vehicle needs its own "
                                  "link (a vision pose reaches every vehicle on a link)")
            if v.rigid_body in seen_body:
                raise ConfigError(f"vehicle[{i}].body = {v.rigid_body!r}: duplicate of "
                                  f"vehicle[{seen_body[v.rigid_body]}]")
            seen_body[v.rigid_body] = i
    return GcsConfig(vehicles, safety, mission, world, mocap)


def load_config(path: str | Path) -> GcsConfig:
    """Read and validate a configuration file."""
    data = read_toml(path, ConfigError)
    try:
        return from_dict(data)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def swarm_config_text(vehicles: list[VehicleConfig], safety: SafetyConfig | None = None) -> str:
    """The TOML of a configuration for `vehicles` (what the SITL harnesses write)."""
    safety = safety or SafetyConfig()
    out = ["# Written by swarmcap for the swarm it started; `swarmcap fly` flies it as it is.",
           ""]
    for v in vehicles:
        out += ["[[vehicle]]", f'name = "{v.name}"', f'role = "{v.role}"', f'url = "{v.url}"',
                f"system_id = {v.system_id}",
                "origin = [{:.3f}, {:.3f}, {:.3f}]".format(*v.origin), ""]
    out += ["[safety]"]
    for k, val in safety.__dict__.items():
        out.append(f"{k} = " + (f"[{', '.join(f'{c:g}' for c in val)}]"
                                if isinstance(val, tuple) else f"{val:g}"))
    return "\n".join(out) + "\n"


def swarm_vehicles(spawns: list[tuple[float, float, float]], system_ids: list[int],
                   urls: list[str]) -> list[VehicleConfig]:
    """Vehicle entries for a started swarm: the last one is the target, the rest capture."""
    n = len(spawns)
    return [VehicleConfig(f"c{i + 1}" if i < n - 1 else "target",
                          "capture" if i < n - 1 else "target", urls[i], system_ids[i],
                          tuple(float(c) for c in spawns[i]))
            for i in range(n)]
