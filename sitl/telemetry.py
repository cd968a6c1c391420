"""Telemetry of a simulated PX4: the MAVLink messages it streams, built from an Autopilot.

Each stream has PX4's default rate for an offboard (onboard-mode) link, PX4's whole set
(about 400 messages a second); the ground station may change rates with
MAV_CMD_SET_MESSAGE_INTERVAL, as it does with PX4. SYS_STATUS carries the
sensor bits MAVSDK 4 turns into its Health (gyro, accel, mag calibration from their
health bits; global and local position from GPS present + healthy; armable from
PREARM_CHECK healthy); HOME_POSITION gives is_home_position_ok. With vision as the
position source the VISION_POSITION bit carries the local position (healthy while vision
is fused; MAVSDK reads is_local_position_ok from it), GPS is present but not enabled (no
global position: GLOBAL_POSITION_INT is not sent, as PX4 has none without GPS or a set
origin), LOCAL_POSITION_NED only while the local position is valid (MAVSDK takes any
LOCAL_POSITION_NED as "local position ok"), and position, velocity and attitude are the
estimator's (sitl.estimator).
"""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as mav

from mission.frames import GeoRef, enu_to_ned, euler_from_accel, quaternion_from_euler
from sitl.autopilot import Autopilot
from sitl.modes import base_mode

__all__ = ["FIXED", "STREAMS", "Telemetry"]

S = mav  # MAV_SYS_STATUS_* bits
SENSORS = (S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | S.MAV_SYS_STATUS_SENSOR_3D_MAG | S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | S.MAV_SYS_STATUS_LOGGING)
NEEDS_READY = (S.MAV_SYS_STATUS_SENSOR_GPS | S.MAV_SYS_STATUS_AHRS
               | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
               | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
BATTERY = S.MAV_SYS_STATUS_SENSOR_BATTERY
VISION = S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
GPS = S.MAV_SYS_STATUS_SENSOR_GPS
XY_CONTROL = S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
PREARM = S.MAV_SYS_STATUS_PREARM_CHECK

# PX4 v1.15.0 release: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL
FLIGHT_SW_VERSION = 1 << 24 | 15 << 16 | 0 << 8 | 255
CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)


class Telemetry:
    """Builds one vehicle's messages; `mav` is its pymavlink MAVLink instance."""

    def __init__(self, ap: Autopilot, georef: GeoRef, mavlink: mav.MAVLink) -> None:
        self.ap = ap
        self.geo = georef
        self.mav = mavlink
        self._att = (0.0, 0.0, 0.0)  # last (t, roll, pitch), for body rates
        self._rates = (0.0, 0.0)
        self._fillers: dict = {}

    def _ms(self) -> int:
        return int(self.ap.t * 1000) & 0xFFFFFFFF

    def _attitude(self) -> tuple[float, float, float, float, float, float]:
        ap = self.ap
        acc = enu_to_ned(ap.nav_acceleration)
        roll, pitch, yaw = euler_from_accel(acc, ap.yaw)
        t0, r0, p0 = self._att
        if ap.t > t0:
            self._rates = ((roll - r0) / (ap.t - t0), (pitch - p0) / (ap.t - t0))
            self._att = (ap.t, roll, pitch)
        return roll, pitch, yaw, self._rates[0], self._rates[1], ap.yaw_rate

    def heartbeat(self):
        ap = self.ap
        if not ap.ready:
            state = mav.MAV_STATE_BOOT if ap.t < ap.boot_time else mav.MAV_STATE_CRITICAL
        elif ap.armed:
            state = mav.MAV_STATE_CRITICAL if ap.failsafe is not None else mav.MAV_STATE_ACTIVE
        else:
            state = mav.MAV_STATE_STANDBY
        nav = ap.nav_mode
        return self.mav.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4,
                                         base_mode(nav, ap.armed), int(nav), state)

    def sys_status(self):
        ap = self.ap
        present = SENSORS | NEEDS_READY | BATTERY | PREARM
        enabled = present
        health = SENSORS
        if ap.ready:
            health |= NEEDS_READY
        if ap.vision_mode:
            present |= VISION
            enabled = present & ~GPS
            health &= ~GPS
            health = health | VISION if ap.position_ok else health & ~XY_CONTROL
        if ap.battery > ap.params["BAT_CRIT_THR"]:
            health |= BATTERY
        if ap.armed or ap.arming_denied() is None:
            health |= PREARM
        volts, amps = self._battery()
        return self.mav.sys_status_encode(present, enabled, health, 250, int(volts * 1000),
                                          int(amps * 100), int(round(ap.battery * 100)),
                                          0, 0, 0, 0, 0, 0)

    def _battery(self) -> tuple[float, float]:
        cells = self.ap.params["BAT1_N_CELLS"]
        volts = cells * (3.5 + 0.7 * self.ap.battery)
        amps = (10.0 if not self.ap.landed else 2.0) if self.ap.armed else 0.5
        return volts, amps

    def extended_sys_state(self):
        return self.mav.extended_sys_state_encode(mav.MAV_VTOL_STATE_UNDEFINED,
                                                  self.ap.landed_state)

    def battery_status(self):
        ap = self.ap
        cells = int(ap.params["BAT1_N_CELLS"])
        volts, amps = self._battery()
        cell_mv = int(volts / cells * 1000)
        voltages = [cell_mv] * min(cells, 10) + [0xFFFF] * (10 - min(cells, 10))
        b, p = ap.battery, ap.params
        level = (mav.MAV_BATTERY_CHARGE_STATE_EMERGENCY if b <= p["BAT_EMERGEN_THR"]
                 else mav.MAV_BATTERY_CHARGE_STATE_CRITICAL if b <= p["BAT_CRIT_THR"]
                 else mav.MAV_BATTERY_CHARGE_STATE_LOW if b <= p["BAT_LOW_THR"]
                 else mav.MAV_BATTERY_CHARGE_STATE_OK)
        consumed = int((1.0 - ap.battery) * 5000)  # mAh of a 5000 mAh pack
        return self.mav.battery_status_encode(
            0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 0x7FFF, voltages,
            int(amps * 100), consumed, -1, int(round(ap.battery * 100)), 0, level)

    def attitude(self):
        roll, pitch, yaw, p, q, r = self._attitude()
        return self.mav.attitude_encode(self._ms(), roll, pitch, yaw, p, q, r)

    def attitude_quaternion(self):
        roll, pitch, yaw, p, q, r = self._attitude()
        w, x, y, z = quaternion_from_euler(roll, pitch, yaw)
        return self.mav.attitude_quaternion_encode(self._ms(), w, x, y, z, p, q, r)

    def local_position_ned(self):
        if self.ap.vision_mode and not self.ap.position_ok:
            return None  # PX4 sends it only while xy (and v_xy) are valid
        x, y, z = self.ap.nav_local_position
        vx, vy, vz = enu_to_ned(self.ap.nav_velocity)
        return self.mav.local_position_ned_encode(self._ms(), x, y, z, vx, vy, vz)

    def global_position_int(self):
        ap = self.ap
        if ap.vision_mode:
            return None
        nav = ap.nav_position
        lat, lon, alt = self.geo.to_geodetic(nav)
        vn, ve, vd = enu_to_ned(ap.velocity)
        hdg = int(round(math.degrees(ap.yaw) * 100)) % 36000
        return self.mav.global_position_int_encode(
            self._ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            int(round((nav[2] - ap.home[2]) * 1000)), int(round(vn * 100)),
            int(round(ve * 100)), int(round(vd * 100)), hdg)

    def gps_raw_int(self):
        ap = self.ap
        lat, lon, alt = self.geo.to_geodetic(ap.position)
        v = ap.velocity
        speed = math.hypot(v[0], v[1])
        cog = int(round(math.degrees(math.atan2(v[0], v[1])) * 100)) % 36000 if speed > 0.1 \
            else 0xFFFF
        fix, sats = (mav.GPS_FIX_TYPE_3D_FIX, 12) if ap.ready else (mav.GPS_FIX_TYPE_NO_FIX, 3)
        return self.mav.gps_raw_int_encode(
            int(ap.t * 1e6), fix, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000)), 70, 110, int(round(speed * 100)), cog, sats,
            int(round(alt * 1000)), 500, 800, 200, 0)

    def home_position(self):
        ap = self.ap
        lat, lon, alt = self.geo.to_geodetic(ap.home)
        x, y, z = enu_to_ned(ap.home - ap.spawn)
        return self.mav.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                             int(round(alt * 1000)), x, y, z, [1.0, 0, 0, 0],
                                             0.0, 0.0, 0.0, int(ap.t * 1e6))

    def system_time(self):
        return self.mav.system_time_encode(int(time.time() * 1e6), self._ms())

    def timesync(self):
        """A TIMESYNC request (tc1 = 0), as PX4 sends them to sync with its peers."""
        return self.mav.timesync_encode(0, int(self.ap.t * 1e9))

    def autopilot_version(self, system_id: int):
        return self.mav.autopilot_version_encode(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC,
            0x0001, 0x5358_0000_0000_0000 | system_id)


    # -- the rest of PX4's onboard-mode set: what nobody on the ground reads, sent at
    # PX4's rates so the simulated vehicles load a ground station as PX4 does

    def highres_imu(self):
        ax, ay, az = enu_to_ned(self.ap.nav_acceleration)
        return self.mav.highres_imu_encode(int(self.ap.t * 1e6), ax, ay, az - 9.80665,
                                           0.0, 0.0, self.ap.yaw_rate, 0.2, 0.0, 0.4,
                                           1013.0, 0.0, 0.0, 25.0, 0x1FFF)

    def odometry(self):
        if self.ap.vision_mode and not self.ap.position_ok:
            return None
        roll, pitch, yaw, p, q, r = self._attitude()
        x, y, z = self.ap.nav_local_position
        vx, vy, vz = enu_to_ned(self.ap.nav_velocity)
        nan21 = [math.nan] * 21
        return self.mav.odometry_encode(int(self.ap.t * 1e6), mav.MAV_FRAME_LOCAL_NED,
                                        mav.MAV_FRAME_BODY_FRD, x, y, z,
                                        quaternion_from_euler(roll, pitch, yaw),
                                        vx, vy, vz, p, q, r, nan21, nan21)

    def attitude_target(self):
        roll, pitch, yaw, *_ = self._attitude()
        return self.mav.attitude_target_encode(self._ms(), 0,
                                               quaternion_from_euler(roll, pitch, yaw),
                                               0.0, 0.0, 0.0, 0.5)

    def position_target_local_ned(self):
        sp = self.ap.setpoint
        v = sp.velocity if sp is not None and sp.velocity is not None else (0.0, 0.0, 0.0)
        return self.mav.position_target_local_ned_encode(
            self._ms(), mav.MAV_FRAME_LOCAL_NED, 0b0000_1100_0111, 0.0, 0.0, 0.0,
            float(v[0]), float(v[1]), float(v[2]), 0.0, 0.0, 0.0, 0.0, 0.0)

    def vfr_hud(self):
        v = self.ap.nav_velocity
        return self.mav.vfr_hud_encode(0.0, math.hypot(v[0], v[1]),
                                       int(math.degrees(self.ap.yaw)) % 360, 50,
                                       float(self.ap.nav_position[2]), float(v[2]))

    def filler(self, name: str):
        """A message of stream `name` with every field zero (its content unread)."""
        msg = self._fillers.get(name)
        if msg is None:
            cls = getattr(mav, f"MAVLink_{name.lower()}_message")
            length = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
            kinds = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
            args = [(b"" if kinds[f] == "char" else [0] * length[f]) if length[f]
                    else (b"" if kinds[f] == "char" else 0) for f in cls.fieldnames]
            msg = self._fillers[name] = cls(*args)
        return msg


# name: (message id, default rate in Hz, Telemetry method, or None for a zeroed
# filler). Rates as PX4 SIH (main of 2026-03) streams them on the offboard API port in
# onboard mode, measured: about 400 messages a second before the ground station asks.
_F = None
STREAMS: dict[str, tuple[int, float, str | None]] = {
    "HEARTBEAT": (mav.MAVLINK_MSG_ID_HEARTBEAT, 1.0, "heartbeat"),
    "SYS_STATUS": (mav.MAVLINK_MSG_ID_SYS_STATUS, 5.0, "sys_status"),
    "EXTENDED_SYS_STATE": (mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0, "extended_sys_state"),
    "BATTERY_STATUS": (mav.MAVLINK_MSG_ID_BATTERY_STATUS, 0.5, "battery_status"),
    "ATTITUDE": (mav.MAVLINK_MSG_ID_ATTITUDE, 100.0, "attitude"),
    "ATTITUDE_QUATERNION": (mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 50.0,
                            "attitude_quaternion"),
    "LOCAL_POSITION_NED": (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 30.0, "local_position_ned"),
    "GLOBAL_POSITION_INT": (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 50.0,
                            "global_position_int"),
    "GPS_RAW_INT": (mav.MAVLINK_MSG_ID_GPS_RAW_INT, 8.0, "gps_raw_int"),
    "HOME_POSITION": (mav.MAVLINK_MSG_ID_HOME_POSITION, 0.5, "home_position"),
    "SYSTEM_TIME": (mav.MAVLINK_MSG_ID_SYSTEM_TIME, 1.0, "system_time"),
    "TIMESYNC": (mav.MAVLINK_MSG_ID_TIMESYNC, 10.0, "timesync"),
    "HIGHRES_IMU": (mav.MAVLINK_MSG_ID_HIGHRES_IMU, 50.0, "highres_imu"),
    "ODOMETRY": (mav.MAVLINK_MSG_ID_ODOMETRY, 30.0, "odometry"),
    "ATTITUDE_TARGET": (mav.MAVLINK_MSG_ID_ATTITUDE_TARGET, 10.0, "attitude_target"),
    "POSITION_TARGET_LOCAL_NED": (mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 10.0,
                                  "position_target_local_ned"),
    "VFR_HUD": (mav.MAVLINK_MSG_ID_VFR_HUD, 10.0, "vfr_hud"),
    "ALTITUDE": (mav.MAVLINK_MSG_ID_ALTITUDE, 10.0, _F),
    "DISTANCE_SENSOR": (mav.MAVLINK_MSG_ID_DISTANCE_SENSOR, 10.0, _F),
    "SERVO_OUTPUT_RAW": (mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 10.0, _F),
    "ESTIMATOR_STATUS": (mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS, 1.0, _F),
    "SCALED_PRESSURE": (mav.MAVLINK_MSG_ID_SCALED_PRESSURE, 1.0, _F),
    "VIBRATION": (mav.MAVLINK_MSG_ID_VIBRATION, 0.5, _F),
    "PING": (mav.MAVLINK_MSG_ID_PING, 1.0, _F),
    "MISSION_CURRENT": (mav.MAVLINK_MSG_ID_MISSION_CURRENT, 1.0, _F),
    "OPEN_DRONE_ID_LOCATION": (mav.MAVLINK_MSG_ID_OPEN_DRONE_ID_LOCATION, 1.0, _F),
    "OPEN_DRONE_ID_SYSTEM": (mav.MAVLINK_MSG_ID_OPEN_DRONE_ID_SYSTEM, 1.0, _F),
    "ACTUATOR_OUTPUT_STATUS": (mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, 0.0, _F),
}
FIXED = frozenset({"MISSION_CURRENT"})  # PX4 refuses to change its rate (MAV_RESULT_FAILED)
