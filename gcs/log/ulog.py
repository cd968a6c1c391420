"""A PX4 ULog read into the arrays a flight review needs (pyulog, Flight Review's parser).

Only the topics below are parsed (a 20 MB log in well under a second). Times are PX4's own
clock (s since its boot); positions and velocities PX4's local NED. A file that is not a
ULog raises UlogError with a one-line message; a ULog cut short (a copy interrupted, a
vehicle that lost power) is read up to its last whole message and says `truncated`; a
topic the log does not have is named in `missing` and its arrays are empty.

PX4's default logging profile samples `trajectory_setpoint` at 5 Hz and
`vehicle_local_position_setpoint` at 10 Hz: the setpoints as PX4 got them, sampled, not
every one the ground station sent.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["FAILSAFE_FLAGS", "NAV_STATES", "Px4Log", "UlogError", "is_ulog", "read_ulog",
           "state_at", "ulog_files"]

# vehicle_status.nav_state, named as MAVSDK's flight modes (the recording's flight_mode)
NAV_STATES = {0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "MISSION", 4: "HOLD",
              5: "RETURN_TO_LAUNCH", 6: "POSITION_SLOW", 10: "ACRO", 12: "DESCEND",
              13: "TERMINATION", 14: "OFFBOARD", 15: "STABILIZED", 17: "TAKEOFF", 18: "LAND",
              19: "FOLLOW_ME", 20: "PRECISION_LAND", 21: "ORBIT", 22: "VTOL_TAKEOFF"}
# failsafe_flags fields that are conditions (the mode_req_* fields are what modes need)
FAILSAFE_FLAGS = (
    "angular_velocity_invalid", "attitude_invalid", "local_altitude_invalid",
    "local_position_invalid", "local_velocity_invalid", "global_position_invalid",
    "offboard_control_signal_lost", "home_position_invalid", "manual_control_signal_lost",
    "gcs_connection_lost", "battery_warning", "battery_unhealthy", "geofence_breached",
    "mission_failure", "wind_limit_exceeded", "flight_time_limit_exceeded",
    "position_accuracy_low", "navigator_failure", "fd_critical_failure", "fd_motor_failure")
TOPICS = ["trajectory_setpoint", "vehicle_local_position_setpoint", "vehicle_local_position",
          "vehicle_local_position_groundtruth", "vehicle_status", "failsafe_flags",
          "vehicle_land_detected", "vehicle_attitude", "vehicle_thrust_setpoint"]
POSITION_TOPICS = ("vehicle_local_position", "vehicle_local_position_groundtruth")
_HEADER = b"ULog\x01\x12\x35"


class UlogError(ValueError):
    """The file cannot be read as a PX4 ULog; the message says why, in one line."""


def _e():
    return np.zeros(0)


def _e3():
    return np.zeros((0, 3))


@dataclass
class Px4Log:
    """One vehicle's ULog. t_* in PX4 s since boot; NED metres and m/s."""

    path: Path
    sysid: int | None  # MAV_SYS_ID
    boot_utc: float  # epoch s of PX4's boot by its own clock (NaN: it had none)
    start: float
    end: float
    truncated: str = ""  # what cut it short, or ""
    missing: list[str] = field(default_factory=list)
    setpoint_t: np.ndarray = field(default_factory=_e)  # trajectory_setpoint
    setpoint_vel: np.ndarray = field(default_factory=_e3)
    setpoint_pos: np.ndarray = field(default_factory=_e3)
    lpsp_t: np.ndarray = field(default_factory=_e)  # vehicle_local_position_setpoint
    lpsp_vel: np.ndarray = field(default_factory=_e3)
    est_t: np.ndarray = field(default_factory=_e)  # vehicle_local_position
    est_pos: np.ndarray = field(default_factory=_e3)
    est_vel: np.ndarray = field(default_factory=_e3)
    est_valid: np.ndarray = field(default_factory=_e)  # xy_valid and z_valid
    est_ref: tuple[float, float, float] = (math.nan, math.nan, math.nan)  # lat, lon, alt
    truth_t: np.ndarray = field(default_factory=_e)  # SIH's ground truth, where present
    truth_pos: np.ndarray = field(default_factory=_e3)
    truth_ref: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    modes: list[tuple[float, str]] = field(default_factory=list)  # (t, mode) at each change
    armed: list[tuple[float, bool]] = field(default_factory=list)  # at each change
    landed: list[tuple[float, bool]] = field(default_factory=list)  # at each change
    failsafes: list[tuple[float, str, bool]] = field(default_factory=list)  # (t, flag, on)
    failsafes_at_start: list[str] = field(default_factory=list)  # on when logging began
    tilt_t: np.ndarray = field(default_factory=_e)
    tilt_deg: np.ndarray = field(default_factory=_e)
    thrust_t: np.ndarray = field(default_factory=_e)
    thrust: np.ndarray = field(default_factory=_e)  # |normalised thrust setpoint|
    params: dict[str, float] = field(default_factory=dict)
    messages: list[tuple[float, str]] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.path.name


def is_ulog(path) -> bool:
    """Is the file named .ulg, or does it start as a ULog does?"""
    if str(path).endswith(".ulg"):
        return True
    try:
        with open(path, "rb") as f:
            return f.read(4) == _HEADER[:4]
    except OSError:
        return False


def ulog_files(paths) -> list[Path]:
    """The .ulg files of each path (a folder: every .ulg under it, sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        out += sorted(p.rglob("*.ulg")) if p.is_dir() else [p]
    return out


def _whole_length(path: Path) -> tuple[int, int]:
    """(bytes up to the last whole message, file size): a ULog is a 16-byte header, then
    messages of [uint16 size][uint8 type][size bytes]."""
    data = path.read_bytes()
    at, n = 16, len(data)
    unpack = struct.Struct("<H").unpack_from
    while at + 3 <= n:
        size = unpack(data, at)[0]
        if at + 3 + size > n:
            break
        at += 3 + size
    return at, n


def state_at(changes: list[tuple[float, bool]], t: np.ndarray, default: bool) -> np.ndarray:
    """A logged state (its changes, e.g. Px4Log.armed) at each of the times t."""
    out = np.full(len(t), default)
    for when, x in changes:
        out[t >= when] = x
    return out


def _changes(x: np.ndarray) -> list[int]:
    return [0, *(np.flatnonzero(np.diff(x.astype(np.int64)) != 0) + 1).tolist()] if len(x) else []


def read_ulog(path: str | Path) -> Px4Log:
    """Read the review's topics of one ULog (UlogError if it is not one)."""
    from pyulog import ULog

    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError as e:
        raise UlogError(f"{path}: cannot read ({e.strerror or e})") from None
    if not head.startswith(_HEADER[:4]):
        raise UlogError(f"{path}: not a ULog (no ULog header)")
    try:
        u = ULog(str(path), TOPICS, disable_str_exceptions=True)
    except Exception as e:  # noqa: BLE001 (pyulog raises several kinds on damage)
        raise UlogError(f"{path}: not a readable ULog ({type(e).__name__}: {e})") from None
    whole, size = _whole_length(path)
    truncated = (f"cut mid-message at byte {whole} of {size}" if whole < size
                 else "file corrupt (pyulog)" if u.file_corruption else "")
    if not u.data_list:
        raise UlogError(f"{path}: a ULog without logged data"
                        + (f" ({truncated})" if truncated else ""))
    boot = u.msg_info_dict.get("boot_time_utc_us", 0)
    params = {k: float(v) for k, v in u.initial_parameters.items()}
    sysid = params.get("MAV_SYS_ID")
    log = Px4Log(path, int(sysid) if sysid is not None else None,
                 boot * 1e-6 if boot else math.nan, u.start_timestamp * 1e-6,
                 u.last_timestamp * 1e-6, truncated, params=params,
                 messages=[(m.timestamp * 1e-6, m.message) for m in u.logged_messages])
    data = {}
    for d in u.data_list:
        if d.multi_id == 0:
            data[d.name] = d.data
    log.missing = [t for t in TOPICS if t not in data]
    get = data.get

    def vec(d, fmt, axes=3):
        return np.stack([np.asarray(d[fmt.format(a)], float) for a in range(axes)], axis=1)

    if (d := get("trajectory_setpoint")) is not None:
        log.setpoint_t = d["timestamp"] * 1e-6
        log.setpoint_vel, log.setpoint_pos = vec(d, "velocity[{}]"), vec(d, "position[{}]")
    if (d := get("vehicle_local_position_setpoint")) is not None:
        log.lpsp_t = d["timestamp"] * 1e-6
        log.lpsp_vel = np.stack([d["vx"], d["vy"], d["vz"]], axis=1).astype(float)
    if (d := get("vehicle_local_position")) is not None:
        log.est_t = d["timestamp"] * 1e-6
        log.est_pos = np.stack([d["x"], d["y"], d["z"]], axis=1).astype(float)
        log.est_vel = np.stack([d["vx"], d["vy"], d["vz"]], axis=1).astype(float)
        log.est_valid = (d["xy_valid"] > 0) & (d["z_valid"] > 0)
        log.est_ref = (float(d["ref_lat"][-1]), float(d["ref_lon"][-1]), float(d["ref_alt"][-1]))
    if (d := get("vehicle_local_position_groundtruth")) is not None:
        log.truth_t = d["timestamp"] * 1e-6
        log.truth_pos = np.stack([d["x"], d["y"], d["z"]], axis=1).astype(float)
        log.truth_ref = (float(d["ref_lat"][-1]), float(d["ref_lon"][-1]),
                         float(d["ref_alt"][-1]))
    if (d := get("vehicle_status")) is not None:
        t = d["timestamp"] * 1e-6
        log.modes = [(float(t[i]), NAV_STATES.get(int(d["nav_state"][i]),
                                                  f"nav_state {int(d['nav_state'][i])}"))
                     for i in _changes(d["nav_state"])]
        armed = d["arming_state"] == 2
        log.armed = [(float(t[i]), bool(armed[i])) for i in _changes(armed)]
    if (d := get("vehicle_land_detected")) is not None:
        t = d["timestamp"] * 1e-6
        log.landed = [(float(t[i]), bool(d["landed"][i])) for i in _changes(d["landed"])]
    if (d := get("failsafe_flags")) is not None:
        t = d["timestamp"] * 1e-6
        for flag in FAILSAFE_FLAGS:
            if flag in d:
                x = d[flag] > 0
                if len(x) and x[0]:
                    log.failsafes_at_start.append(flag)
                log.failsafes += [(float(t[i]), flag, bool(x[i])) for i in _changes(x)[1:]]
        log.failsafes.sort()
    if (d := get("vehicle_attitude")) is not None:
        q = vec(d, "q[{}]", 4)
        log.tilt_t = d["timestamp"] * 1e-6
        log.tilt_deg = np.degrees(np.arccos(np.clip(1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2),
                                                    -1, 1)))
    if (d := get("vehicle_thrust_setpoint")) is not None:
        log.thrust_t = d["timestamp"] * 1e-6
        log.thrust = np.linalg.norm(vec(d, "xyz[{}]"), axis=1)
    return log

