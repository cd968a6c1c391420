"""`swarmcap px4`: N PX4 SITL instances, headless, with the SIH quadrotor (no Gazebo).

From a user's PX4-Autopilot build (`PX4_DIR`, built with `make px4_sitl_default`), each
instance i runs in its own working folder `instance_i` (PX4 keeps its parameters and logs
there; `--fresh` clears them) as

    PX4_SYS_AUTOSTART=10040 PX4_SIM_MODEL=sihsim_quadx PX4_SIMULATOR=sihsim \\
        build/px4_sitl_default/bin/px4 -i i -d build/px4_sitl_default/etc

It has system id i + 1 and sends to the offboard API port 14540 + i (instances 10 and up
all share 14549, told apart by system id). Every SIH instance starts at the same place;
since SIH vehicles cannot touch each other, each gets its own place as an offset in the
ground station's configuration this writes (`--config-out`, default swarm.toml): `swarmcap
fly swarm.toml` flies the swarm as it is. About 5 s from start to healthy; lockstep at
real time unless `--speed-factor` (PX4_SIM_SPEED_FACTOR) speeds it up, which compresses
every wall-clock timing on the ground too. All instances stop by their process ids on
Ctrl-C or after `--duration`.
"""

from __future__ import annotations

import collections
import math
import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np

AIRFRAME = "10040"  # 10040_sihsim_quadx


class Px4NotFound(RuntimeError):
    pass


def px4_build(px4_dir: str | None) -> Path:
    """The build folder of a PX4-Autopilot checkout, or Px4NotFound saying what to do."""
    if not px4_dir:
        raise Px4NotFound("PX4_DIR is not set: point it (or --px4-dir) at a PX4-Autopilot "
                          "checkout built with `make px4_sitl_default`; without PX4, "
                          "`swarmcap sitl` runs simulated vehicles on the same ports")
    build = Path(px4_dir).expanduser() / "build" / "px4_sitl_default"
    binary = build / "bin" / "px4"
    if not binary.is_file() or not os.access(binary, os.X_OK):
        raise Px4NotFound(f"no PX4 SITL binary at {binary}: run `make px4_sitl_default` in "
                          f"{px4_dir} first (or use `swarmcap sitl` without PX4)")
    return build


def indoor_params(ev_delay_ms: float = 0.0) -> dict[str, float]:
    """A motion-capture lab's PX4, set at boot (some are read only then): no GPS (SIH's
    GPS driver not started, none expected), EKF2 on external vision for horizontal
    position, height (its reference) and yaw, EKF2_EV_DELAY the mocap's latency, and a
    mocap's noise as the lower bound of the poses' variance (PX4's 0.1 m default is a
    camera's)."""
    return {"SENS_EN_GPSSIM": 0, "SYS_HAS_GPS": 0, "EKF2_GPS_CTRL": 0,
            "EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3, "EKF2_EV_DELAY": round(ev_delay_ms, 1),
            "EKF2_EVP_NOISE": EVP_NOISE, "EKF2_EVA_NOISE": EVA_NOISE,
            "EKF2_BARO_CTRL": 0, "EKF2_RNG_CTRL": 0}


# What each instance logs (its etc/logging/logger_topics.txt, which replaces PX4's default
# profile): every setpoint PX4 got (the default samples them at 5-10 Hz), its estimate at
# 100 Hz, and what Flight Review draws. (topic, minimum interval ms; 0: every message)
LOGGED_TOPICS = (
    ("trajectory_setpoint", 0), ("vehicle_local_position_setpoint", 0),
    ("offboard_control_mode", 100), ("vehicle_local_position", 10),
    ("vehicle_local_position_groundtruth", 20), ("vehicle_global_position", 200),
    ("vehicle_gps_position", 200), ("vehicle_status", 0), ("failsafe_flags", 0),
    ("vehicle_land_detected", 0), ("vehicle_control_mode", 0), ("actuator_armed", 0),
    ("vehicle_command", 0), ("vehicle_command_ack", 0), ("vehicle_attitude", 20),
    ("vehicle_attitude_setpoint", 50), ("vehicle_rates_setpoint", 20),
    ("vehicle_angular_velocity", 20), ("vehicle_attitude_groundtruth", 20),
    ("vehicle_thrust_setpoint", 20), ("vehicle_torque_setpoint", 20), ("actuator_motors", 100),
    ("actuator_outputs", 100), ("battery_status", 200), ("cpuload", 0),
    ("estimator_status", 200), ("estimator_status_flags", 100), ("estimator_innovations", 200),
    ("sensor_combined", 100), ("home_position", 0), ("position_setpoint_triplet", 200),
    ("vehicle_visual_odometry", 30), ("telemetry_status", 1000), ("timesync_status", 1000),
    ("event", 0), ("input_rc", 500), ("manual_control_setpoint", 200),
    ("vehicle_air_data", 200), ("vehicle_magnetometer", 200), ("parameter_update", 0),
    ("hover_thrust_estimate", 100), ("logger_status", 0))


def set_logging(folder: Path, build: Path, review: bool = True) -> None:
    """Give an instance swarmcap's logged topics (LOGGED_TOPICS) or PX4's default profile.
    PX4 SITL reads ./etc/logging/logger_topics.txt in the instance's folder, where `etc`
    is a link to the build's etc it makes if there is none: for ours, `etc` is a folder
    of links to the build's entries beside a logging folder of our own (the build, the
    user's, is never written)."""
    etc = folder / "etc"
    if not review:
        if etc.is_dir() and not etc.is_symlink():
            shutil.rmtree(etc)  # PX4 links the build's etc again
        return
    if etc.is_symlink() or etc.is_file():
        etc.unlink()
    (etc / "logging").mkdir(parents=True, exist_ok=True)
    for entry in (build / "etc").iterdir() if (build / "etc").is_dir() else ():
        if entry.name != "logging" and not (etc / entry.name).exists():
            (etc / entry.name).symlink_to(entry.resolve())
    (etc / "logging" / "logger_topics.txt").write_text(
        "# swarmcap px4: every setpoint PX4 got, for swarmcap report --ulog\n"
        + "".join(f"{t} {ms} 0\n" for t, ms in LOGGED_TOPICS))  # instance 0: without
    # one PX4 subscribes each topic's every possible instance and runs out of them


EVP_NOISE = 0.02  # m, EKF2's lower bound on a vision position's std
EVA_NOISE = 0.05  # rad, the same for its angles
INDOOR_MARK = "indoor"  # in an instance folder whose parameters are a lab's


def start_instances(build: Path, n: int, work: Path, fresh: bool = False,
                    speed_factor: float | None = None,
                    params: dict[str, float] | None = None,
                    review_logging: bool = True, first: int = 0,
                    preexec_fn=None) -> list[subprocess.Popen]:
    """Start n instances, each in work/instance_i, with `params` set at boot (PX4's
    PX4_PARAM_<NAME> variables; indoor_params() makes them a lab's) and swarmcap's logged
    topics (set_logging; `review_logging` False: PX4's default profile); returns their
    processes. An instance that was indoor and is now not (or the other way) starts from
    its airframe's parameters again, as with `fresh` (its logs are kept). `first`: the
    first instance's number (another swarm on this machine has the ones before);
    `preexec_fn` runs in each child before PX4 (e.g. to die with its parent)."""
    procs = []
    indoor = bool(params) and params.get("EKF2_EV_CTRL", 0) != 0
    for i in range(first, first + n):
        folder = work / f"instance_{i}"
        if fresh and folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True, exist_ok=True)
        set_logging(folder, build, review_logging)
        if (folder / INDOOR_MARK).exists() != indoor:
            for f in ("parameters.bson", "parameters_backup.bson"):
                (folder / f).unlink(missing_ok=True)
            (folder / INDOOR_MARK).unlink(missing_ok=True)
            if indoor:
                (folder / INDOOR_MARK).write_text("parameters set by swarmcap px4 --indoor\n")
        env = {**os.environ, "PX4_SYS_AUTOSTART": AIRFRAME, "PX4_SIM_MODEL": "sihsim_quadx",
               "PX4_SIMULATOR": "sihsim",
               **{f"PX4_PARAM_{k}": f"{v:g}" for k, v in (params or {}).items()}}
        if speed_factor:
            env["PX4_SIM_SPEED_FACTOR"] = f"{speed_factor:g}"
        log = open(folder / "px4.log", "ab")  # noqa: SIM115 (lives as long as the process)
        log.write(f"{START_MARK} {time.strftime('%Y-%m-%d %H:%M:%S')}\n".encode())
        log.flush()
        procs.append(subprocess.Popen(
            [str(build / "bin" / "px4"), "-i", str(i), "-d", str(build / "etc")], cwd=folder,
            env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            start_new_session=True, preexec_fn=preexec_fn))
    (work / "pids").write_text("".join(f"{p.pid}\n" for p in procs))
    return procs


DISPLAY_BASE_PORT = 19410  # SIH's display link of instance i sends to 19410 + i
HISTORY = 64  # states kept per instance (0.3 s at 200 Hz: a mocap's latency)
READY_LINE = "Startup script returned successfully"
START_MARK = "--- swarmcap px4: instance started"


def quiet_links(build: Path, work: Path, n: int, keep_qgc: bool = False,
                timeout: float = 30.0, truth_rate: float = 25.0, first: int = 0) -> list[str]:
    """Stop the MAVLink links of each instance that nobody here listens to: the camera
    and gimbal links, the QGroundControl link (18570 + i, which streams ~360 messages a
    second to 14550) unless `keep_qgc`, and SIH's 200 Hz HIL_ACTUATOR_CONTROLS on its
    display link (its HIL_STATE_QUATERNION stays, at `truth_rate` Hz, with a HEARTBEAT
    added: armed and mode, for --states and the mocap, gcs.cli.px4). Measured here: each
    instance takes about 2 % of a core less. Returns the instances it could not reach
    (not started within `timeout`). `first`: the first instance's number."""
    client = build / "bin" / "px4-mavlink"
    missed = []
    deadline = time.monotonic() + timeout
    for i in range(first, first + n):
        log = work / f"instance_{i}" / "px4.log"
        while READY_LINE not in _text(log) and time.monotonic() < deadline:
            time.sleep(0.2)
        if READY_LINE not in _text(log):
            missed.append(f"instance {i}")
            continue
        commands = [["stop", "-u", str(14280 + i)], ["stop", "-u", str(13030 + i)],
                    ["stream", "-u", str(19450 + i), "-s", "HIL_ACTUATOR_CONTROLS",
                     "-r", "0"],
                    ["stream", "-u", str(19450 + i), "-s", "HEARTBEAT", "-r", "2"],
                    ["stream", "-u", str(19450 + i), "-s", "HIL_STATE_QUATERNION", "-r",
                     f"{truth_rate:g}"]]
        if not keep_qgc:
            commands.append(["stop", "-u", str(18570 + i)])
        for c in commands:
            subprocess.run([str(client), "--instance", str(i), *c], cwd=work / f"instance_{i}",
                           stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, timeout=10, check=False)
    return missed


def _text(path: Path) -> str:
    """The log of the instance's last start."""
    try:
        return path.read_text(errors="replace").rpartition(START_MARK)[2]
    except OSError:
        return ""


def stop_instances(procs: list[subprocess.Popen], grace: float = 5.0) -> None:
    """SIGINT (PX4 shuts down cleanly), then SIGTERM, then SIGKILL, by process id."""
    for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
        alive = [p for p in procs if p.poll() is None]
        if not alive:
            return
        for p in alive:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and any(p.poll() is None for p in alive):
            time.sleep(0.05)


# -- the vehicles' true state, from SIH's display link ------------------------------------

class Truth:
    """Every instance's true state as SIH sends it on its display link (19410 + i):
    HIL_STATE_QUATERNION (25 Hz) for the position, HEARTBEAT (quiet_links asks for it
    there) for armed and mode. `read()` gives `swarmcap sitl --states`' vehicles list:
    world ENU = `spawns[i]` + the offset from where the vehicle first reported (on the
    ground, at boot), as the ground station's configuration places it."""

    def __init__(self, n: int, spawns: list[tuple[float, float, float]],
                 host: str = "127.0.0.1", first: int = 0) -> None:
        import socket

        from pymavlink.dialects.v20 import common as mav

        self.spawns = [np.array(s, float) for s in spawns]
        self.first = first
        self._socks = []
        for i in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((host, DISPLAY_BASE_PORT + first + i))
            s.setblocking(False)
            self._socks.append(s)
        self._mav = [mav.MAVLink(None) for _ in range(n)]
        for m in self._mav:
            m.robust_parsing = True
        self._origin: list = [None] * n
        self.position = [np.full(3, np.nan) for _ in range(n)]
        self.attitude = [np.array([1.0, 0.0, 0.0, 0.0]) for _ in range(n)]  # body FLU in ENU
        self.received = [-math.inf] * n  # time.monotonic() of the last state
        self.history: list[collections.deque] = [collections.deque(maxlen=HISTORY)
                                                 for _ in range(n)]
        self.armed = [False] * n
        self.mode = ["UNKNOWN"] * n
        self.lock = threading.Lock()  # poll() from the mocap's thread and the states' loop

    def poll(self) -> None:
        """Read what has arrived (non-blocking)."""
        with self.lock:
            self._poll()

    def at(self, i: int, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Instance i's (world ENU position, body-FLU-in-ENU quaternion) as last received
        at or before monotonic time t, or None."""
        with self.lock:
            for when, pos, q in reversed(self.history[i]):
                if when <= t:
                    return pos, q
        return None

    def _poll(self) -> None:
        from mission.frames import GeoRef, quat_ned_frd_to_enu_flu
        from sitl.modes import Mode

        now = time.monotonic()
        for i, s in enumerate(self._socks):
            while True:
                try:
                    data = s.recv(65535)
                except (BlockingIOError, OSError):
                    break
                for msg in self._mav[i].parse_buffer(data) or []:
                    kind = msg.get_type()
                    if kind == "HIL_STATE_QUATERNION":
                        lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
                        if self._origin[i] is None:
                            self._origin[i] = GeoRef(lat, lon, alt)
                        self.position[i] = self.spawns[i] + self._origin[i].to_enu(lat, lon,
                                                                                  alt)
                        self.attitude[i] = quat_ned_frd_to_enu_flu(msg.attitude_quaternion)
                        self.received[i] = now
                        self.history[i].append((now, self.position[i], self.attitude[i]))
                    elif kind == "HEARTBEAT" and msg.autopilot != 0:
                        self.armed[i] = bool(msg.base_mode & 128)  # MAV_MODE_FLAG_SAFETY_ARMED
                        try:
                            self.mode[i] = Mode(msg.custom_mode).name
                        except ValueError:
                            self.mode[i] = f"custom {msg.custom_mode:#x}"

    def read(self) -> list[dict]:
        self.poll()
        return [{"sysid": self.first + i + 1, "position_enu": [round(float(c), 3) for c in p],
                 "armed": a, "mode": m}
                for i, (p, a, m) in enumerate(zip(self.position, self.armed, self.mode,
                                                  strict=True))]

    def close(self) -> None:
        for s in self._socks:
            s.close()


def ulogs(work: Path, n: int, since: float) -> dict[int, list[str]]:
    """Each instance's ULog files written since `since` (epoch s): {system id: paths}."""
    out = {}
    for i in range(n):
        logs = sorted((work / f"instance_{i}" / "log").glob("*/*.ulg"))
        out[i + 1] = [str(p) for p in logs if p.stat().st_mtime >= since]
    return out
