"""The ground station's configuration: vehicles, flight settings, mission, world, mocap.

A TOML file, every field declared once (mission.declare: type, default, unit, range, one
line of doc) and validated on load with messages that name the field, its value and what
is allowed; cross-field rules sit next to the fields they tie together. The tables:

    [[vehicle]]          # one per vehicle (VehicleConfig)
    [flight]             # take-off, link and watchdog settings (FlightConfig)
    [mission]            # the mission's parameters (mission.params), with its geofence:
    [mission.arena]      #   lo / hi, the world ENU box the vehicles are held inside
    [world]              # geodetic reference of the world origin, for origin = "home"
    [mocap]              # motion capture as every vehicle's position source (MocapConfig)

`reference_markdown()` writes the full reference of every key, which the README carries
(`python -m gcs.config` prints it; a test keeps the README current).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mission.declare import SettingError, Settings, build, reference, setting
from mission.params import MissionParams, read_toml
from mission.params import from_dict as mission_from_dict

ROLES = ("capture", "target")
TARGET_MODES = ("fly", "observe")
MOCAP_SYSTEMS = ("vicon", "optitrack", "qualisys", "vrpn", "mock", "sim", "udp")
MOCAP_AXES = ("zup", "yup")
LOST_ACTIONS = ("hold", "land")
MOCAP_MESSAGES = ("vision", "odometry")

ConfigError = SettingError  # the refusal of a configuration; the message names the field

# Keys of earlier versions, and where they live now.
MOVED = {
    "safety": "[safety] is now [flight] (takeoff_altitude, low_battery, link_timeout, "
              "watchdog_timeout); the geofence is [mission.arena] lo / hi, fence_margin is "
              "[mission.safety] fence_margin, min_separation is [mission.safety] separation "
              "(at least 2 x [mission.pipeline] r_s)",
}


@dataclass(frozen=True)
class VehicleConfig(Settings):
    """One vehicle: its link, its role and where its local frame sits in the world."""

    name: str = setting(doc="the vehicle's name in the ground station")
    role: str = setting(choices=ROLES, doc="a capture UAV, or the target (exactly one)")
    url: str | None = setting(None, doc="MAVSDK 4 connection URL (vehicles may share one, "
                                        "told apart by system id)")
    system_id: int | None = setting(None, ge=1, le=255, doc="MAVLink system id, matched on "
                                                            "discovery")
    origin: tuple[float, float, float] | str = setting(
        (0.0, 0.0, 0.0), unit="m", doc='world ENU of its local NED origin, or "home": its '
                                      "home position placed by [world]")
    target_mode: str = setting("fly", choices=TARGET_MODES,
                               doc="a target: we fly its strategy, or only observe it")
    body: str | None = setting(None, doc="its mocap rigid body (default: its name)")
    ulog_dir: str | None = setting(None, doc="where its PX4 writes its ULogs (`swarmcap px4` "
                                             "sets it): the flight's summary lists those "
                                             "written during the flight")

    @property
    def rigid_body(self) -> str:
        return self.body or self.name

    @property
    def linked(self) -> bool:
        return self.url is not None

    def rules(self):
        # An observed target (the mocap sees it) may have no link: url and system_id absent.
        linkless = (self.role == "target" and self.target_mode == "observe"
                    and self.url is None and self.system_id is None)
        yield "name", bool(self.name), "must be a non-empty string"
        yield "url", linkless or self.url is not None, "missing"
        yield ("url", self.url is None or "://" in self.url,
               "must be a MAVSDK URL such as udpin://0.0.0.0:14540")
        yield "system_id", linkless or self.system_id is not None, "missing"
        yield ("origin", not isinstance(self.origin, str) or self.origin == "home",
               'must be [x, y, z] (m) or "home"')
        yield "body", self.body is None or bool(self.body), "must be a non-empty string"


@dataclass(frozen=True)
class FlightConfig(Settings):
    """Take-off, pre-flight and the ground station's own safety timings."""

    takeoff_altitude: float = setting(3.0, unit="m", ge=0.5, le=100.0,
                                      doc="world z the vehicles take off to")
    low_battery: float = setting(0.25, ge=0.0, le=1.0,
                                 doc="pre-flight refuses a vehicle below this charge")
    battery_land: float = setting(0.15, ge=0.0, le=1.0,
                                  doc="in flight, a vehicle below this charge is landed "
                                      "and leaves the mission")
    link_timeout: float = setting(1.0, unit="s", ge=0.1, le=30.0,
                                  doc="a vehicle silent this long leaves the mission")
    watchdog_timeout: float = setting(0.25, unit="s", ge=0.05, le=5.0,
                                      doc="no control tick this long: the watchdog holds all")
    command_timeout: float = setting(5.0, unit="s", ge=0.5, le=60.0,
                                     doc="longest wait for one command to a vehicle")
    takeoff_timeout: float = setting(30.0, unit="s", ge=1.0, le=300.0,
                                     doc="longest wait for every vehicle to reach the "
                                         "take-off altitude")
    landing_timeout: float = setting(60.0, unit="s", ge=1.0, le=600.0,
                                     doc="longest wait for every vehicle to land and disarm")
    starved_overruns: int = setting(3, ge=0, le=100,
                                    doc="control ticks missed (overruns) within 2 s that "
                                        "make the loop starved: every vehicle is held, as "
                                        "for a stall (0: never)")
    realtime: bool = setting(True, doc="run the control loop and the link processes at "
                                       "real-time priority (SCHED_FIFO 20 and 10) where "
                                       "the system allows it (root, CAP_SYS_NICE, "
                                       "RLIMIT_RTPRIO)")
    state_rate: float = setting(50.0, unit="Hz", ge=5.0, le=250.0,
                                doc="LOCAL_POSITION_NED asked of every vehicle (the state "
                                    "the mission reads)")
    attitude_rate: float = setting(10.0, unit="Hz", ge=1.0, le=250.0,
                                   doc="ATTITUDE_QUATERNION asked of every vehicle (the view, "
                                       "the recording)")
    quiet_streams: bool = setting(True, doc="turn off the streams of PX4's offboard link the "
                                            "ground station does not read (gcs.flight.streams)")

    def rules(self):
        yield ("battery_land", self.battery_land < self.low_battery,
               f"must be < flight.low_battery ({self.low_battery:g})")
        yield ("watchdog_timeout", self.watchdog_timeout < self.link_timeout,
               f"must be < flight.link_timeout ({self.link_timeout:g} s): the watchdog holds "
               "a stalled loop before any link counts as lost")


@dataclass(frozen=True)
class WorldConfig(Settings):
    """The geodetic reference of the world origin (needed by origin = "home")."""

    lat: float = setting(unit="deg", ge=-90.0, le=90.0, doc="latitude")
    lon: float = setting(unit="deg", ge=-180.0, le=180.0, doc="longitude")
    alt: float = setting(unit="m", ge=-500.0, le=9000.0, doc="altitude AMSL")

    def as_tuple(self) -> tuple[float, float, float]:
        return self.lat, self.lon, self.alt


@dataclass(frozen=True)
class MocapConfig(Settings):
    """Motion capture: the source, the frame, the health limits and PX4's vision feed."""

    system: str = setting(choices=MOCAP_SYSTEMS,
                          doc="libmotioncapture's system, sim, or udp (swarmcap px4 --indoor)")
    host: str = setting("", doc="the mocap server; udp: HOST:PORT to listen on")
    axes: str = setting("zup", choices=MOCAP_AXES, doc="the mocap's up axis (OptiTrack: yup)")
    rate: float = setting(100.0, unit="Hz", ge=50.0, le=1000.0,
                          doc="poses forwarded to each vehicle")
    stale: float = setting(0.2, unit="s", ge=0.01, le=5.0, doc="unseen this long: stale")
    lost: float = setting(0.5, unit="s", ge=0.02, le=10.0,
                          doc="unseen this long: lost, its vehicle is held or landed")
    lost_action: str = setting("land", choices=LOST_ACTIONS,
                               doc="what a vehicle whose body is lost does")
    max_speed: float = setting(10.0, unit="m/s", ge=0.5, le=100.0,
                               doc="a faster jump is an outlier, rejected")
    noise: float = setting(0.002, unit="m", ge=1e-5, le=1.0,
                           doc="position std sent as PX4's covariance")
    angle_noise: float = setting(0.02, unit="rad", ge=1e-4, le=1.0,
                                 doc="attitude std sent as covariance")
    message: str = setting("vision", choices=MOCAP_MESSAGES,
                           doc="VISION_POSITION_ESTIMATE, or ODOMETRY")
    latency: float = setting(0.0, unit="s", ge=0.0, le=0.5,
                             doc="the mocap's own latency (stamps, EKF2_EV_DELAY)")
    yaw: bool = setting(True, doc="PX4 fuses the mocap's yaw (EKF2_EV_CTRL bit 3)")
    blind_disarm: float = setting(15.0, unit="s", ge=0.0, le=120.0,
                                  doc="landing blind (its body lost) this long and PX4 still "
                                      "armed: motors stopped (0: never)")
    target_hold: float = setting(3.0, unit="s", ge=0.02, le=30.0,
                                 doc="the target's body unseen this long: gone (a flown "
                                     "target lands); until then the mission holds")
    target_q: float = setting(1.0, unit="m^2/s^3", ge=0.001, le=1000.0,
                              doc="the target filter's white acceleration")
    mock_bodies: str = setting("", doc="mock only: static bodies name(x,y,z,qw,qx,qy,qz);...")

    def rules(self):
        real = self.system in ("vicon", "optitrack", "qualisys", "vrpn")
        yield "host", not real or bool(self.host), f"missing (the {self.system} server)"
        if self.system == "udp":
            _, sep, port = self.host.rpartition(":")
            yield ("host", bool(sep) and port.isdigit() and 0 < int(port) < 65536,
                   f"{self.host!r}: udp needs HOST:PORT to listen on, e.g. 127.0.0.1:17900")
        yield ("mock_bodies", self.system != "mock" or bool(self.mock_bodies),
               "missing (static bodies for the mock: name(x,y,z,qw,qx,qy,qz);...)")
        yield "lost", self.stale < self.lost, f"must be greater than mocap.stale ({self.stale})"
        yield ("target_hold", self.target_hold >= self.lost,
               f"must be at least mocap.lost ({self.lost})")


@dataclass(frozen=True)
class GcsConfig(Settings):
    """A whole configuration; rules across tables (ids, roles, the fence) are here."""

    vehicles: tuple[VehicleConfig, ...] = setting(key="vehicle", items=VehicleConfig,
                                                  doc="the swarm")
    flight: FlightConfig = setting(factory=FlightConfig)
    mission: MissionParams = setting(factory=MissionParams)
    world: WorldConfig | None = setting(None)
    mocap: MocapConfig | None = setting(None)

    @property
    def linked(self) -> tuple[VehicleConfig, ...]:
        """The vehicles with a MAVLink link (an observed target may have none)."""
        return tuple(v for v in self.vehicles if v.linked)

    @property
    def captures(self) -> list[VehicleConfig]:
        return [v for v in self.vehicles if v.role == "capture"]

    @property
    def target(self) -> VehicleConfig:
        return next(v for v in self.vehicles if v.role == "target")

    @property
    def geofence(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(lo, hi) of the world ENU box the vehicles are held in (mission.arena)."""
        return self.mission.arena.lo, self.mission.arena.hi

    def rules(self):
        vs = self.vehicles
        yield "vehicle", len(vs) > 0, "at least one [[vehicle]] table is needed"
        for attr in ("name", "system_id", "rigid_body"):
            seen: dict[Any, int] = {}
            for i, v in enumerate(vs):
                key = getattr(v, attr)
                if key is None or (attr == "rigid_body" and self.mocap is None):
                    continue
                field = "body" if attr == "rigid_body" else attr
                yield f"vehicle[{i}].{field}", key not in seen, (
                    f"duplicate of vehicle[{seen.get(key)}]")
                seen[key] = i
        yield ("vehicle", any(v.role == "capture" for v in vs),
               'no vehicle has role = "capture"')
        yield ("vehicle", sum(v.role == "target" for v in vs) == 1,
               'exactly one vehicle must have role = "target"')
        lo, hi = self.geofence
        m = self.mission.safety.fence_margin
        alt = self.flight.takeoff_altitude
        yield ("flight.takeoff_altitude", lo[2] + m <= alt <= hi[2] - m,
               f"must be inside the held geofence, in [{lo[2] + m:g}, {hi[2] - m:g}] m "
               f"(mission.arena z {lo[2]:g}..{hi[2]:g} less mission.safety.fence_margin "
               f"{m:g})")
        for i, v in enumerate(vs):
            if v.origin == "home":
                yield (f"vehicle[{i}].origin", self.world is not None,
                       "needs a [world] table (lat, lon, alt of the world origin) to place "
                       "the home position")
            else:
                inside = all(lo[k] <= v.origin[k] <= hi[k] for k in (0, 1))
                yield (f"vehicle[{i}].origin", inside and v.origin[2] <= hi[2],
                       f"must be inside the geofence (mission.arena x {lo[0]:g}..{hi[0]:g}, "
                       f"y {lo[1]:g}..{hi[1]:g})")
            yield (f"vehicle[{i}]", v.linked or self.mocap is not None,
                   "a target without url and system_id needs a [mocap] table (it is seen "
                   "only through the mocap)")
            yield f"vehicle[{i}].body", v.body is None or self.mocap is not None, (
                "needs a [mocap] table")
            if self.mocap is not None and v.linked:
                # MAVLink's vision messages have no target: every vehicle on a link fuses
                # every pose sent on it (gcs.flight.link.connect_isolated).
                same = next((j for j, w in enumerate(vs[:i]) if w.url == v.url), None)
                yield f"vehicle[{i}].url", same is None, (
                    f"shared with vehicle[{same}]; with [mocap] each vehicle needs its own "
                    "link (a vision pose reaches every vehicle on a link)")


def from_dict(data: Any) -> GcsConfig:
    """A configuration from a parsed TOML table; ConfigError names what is wrong."""
    if not isinstance(data, dict):
        raise ConfigError(f"configuration = {data!r}: must be a table")
    for key, where in MOVED.items():
        if key in data:
            raise ConfigError(f"{key}: moved: {where}")
    table = dict(data)
    params = mission_from_dict(table.pop("mission", {}), prefix="mission.")
    return build(GcsConfig, table, _Defaults(params))


class _Defaults:
    """What a configuration is built on: every field's default, the [mission] given."""

    def __init__(self, mission: MissionParams) -> None:
        self.vehicles = ()
        self.flight = FlightConfig()
        self.mission = mission
        self.world = None
        self.mocap = None


def load_config(path: str | Path) -> GcsConfig:
    """Read and validate a configuration file."""
    data = read_toml(path, ConfigError)
    try:
        return from_dict(data)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def load_vehicle(path: str | Path):
    """A vehicle response model (mission.vehicle.VehicleParams) from a TOML file with a
    [vehicle] table, as `swarmcap fit --out` writes it."""
    from mission.vehicle import VehicleParams

    data = read_toml(path, ConfigError)
    if set(data) != {"vehicle"}:
        raise ConfigError(f"{path}: expected one [vehicle] table (as swarmcap fit writes), "
                          f"found {', '.join(data) or 'nothing'}")
    try:
        return build(VehicleParams, data["vehicle"], None, "vehicle.")
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


# -- configurations the harnesses write ------------------------------------------------------


def arena_for(pursuers: int, spawns=None) -> dict[str, list[float]]:
    """The [mission.arena] (geofence) of a simulated swarm of `pursuers` capture UAVs, as
    `swarmcap sim` and `swarmcap sitl --config-out` fly it: 20 x 20 m, or wider so that the
    swarm's ring (grown with N) and its row of spawns 2 m apart fit, around the spawns'
    middle (default: the world origin), 0.5 to 6.5 m up."""
    half = max(10.0, 2.0 * pursuers / 2 + 4)
    cx = cy = 0.0
    if spawns:
        xs = [float(s[0]) for s in spawns]
        ys = [float(s[1]) for s in spawns]
        cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
        half = max(half, (max(xs) - min(xs)) / 2 + 4, (max(ys) - min(ys)) / 2 + 4)
    return {"lo": [cx - half, cy - half, 0.5], "hi": [cx + half, cy + half, 6.5]}


def swarm_config_text(vehicles: list[VehicleConfig], arena: dict | None = None,
                      params: dict[str, dict[str, float]] | None = None) -> str:
    """The TOML of a configuration for `vehicles` (what the SITL harnesses write), with the
    geofence `arena` (default: sized for the swarm)."""
    arena = arena or arena_for(sum(v.role == "capture" for v in vehicles))
    out = ["# Written by swarmcap for the swarm it started; `swarmcap fly` flies it as it is.",
           ""]
    for v in vehicles:
        out += ["[[vehicle]]", f'name = "{v.name}"', f'role = "{v.role}"', f'url = "{v.url}"',
                f"system_id = {v.system_id}",
                "origin = [{:.3f}, {:.3f}, {:.3f}]".format(*v.origin)]
        out += [f'ulog_dir = "{v.ulog_dir}"'] if v.ulog_dir else []
        out += [""]
    out += ["[mission.arena]  # the geofence (world ENU, m)"]
    for k in ("lo", "hi"):
        out.append(f"{k} = [{', '.join(f'{c:g}' for c in arena[k])}]")
    for table, values in (params or {}).items():
        out += ["", f"[{table}]"] + [f"{k} = {v!r}" for k, v in values.items()]
    return "\n".join(out) + "\n"


def swarm_vehicles(spawns: list[tuple[float, float, float]], system_ids: list[int],
                   urls: list[str], ulog_dirs: list[str] | None = None
                   ) -> list[VehicleConfig]:
    """Vehicle entries for a started swarm: the last one is the target, the rest capture."""
    n = len(spawns)
    return [VehicleConfig(f"c{i + 1}" if i < n - 1 else "target",
                          "capture" if i < n - 1 else "target", urls[i], system_ids[i],
                          tuple(float(c) for c in spawns[i]),
                          ulog_dir=ulog_dirs[i] if ulog_dirs else None)
            for i in range(n)]


# -- the reference ---------------------------------------------------------------------------


def reference_markdown() -> str:
    """The configuration reference: every key of every table, as the README shows it."""
    head = ["| key | default | unit | allowed | meaning |", "|---|---|---|---|---|"]
    parts = []
    for title, cls, table in (("Vehicles", VehicleConfig, "vehicle[]"),
                              ("Flight", FlightConfig, "flight"),
                              ("World", WorldConfig, "world"),
                              ("Motion capture", MocapConfig, "mocap"),
                              ("Mission", MissionParams, "mission")):
        parts.append(f"**{title}**\n\n" + "\n".join(head + reference(cls, table)))
    return "\n\n".join(parts) + "\n"


def main(argv: list[str] | None = None) -> int:
    """`python -m gcs.config`: print the configuration reference."""
    del argv
    sys.stdout.write(reference_markdown())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
