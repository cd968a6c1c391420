"""The MAVLink streams the ground station asks of every vehicle, and the ones it turns off.

PX4 streams about 400 messages a second on its offboard API link before anyone asks
(onboard mode: ATTITUDE 100/s, HIGHRES_IMU, GLOBAL_POSITION_INT, ATTITUDE_QUATERNION 50,
LOCAL_POSITION_NED, ODOMETRY 30, ...). The ground station reads a few of them: each one
it does not read still costs a UDP datagram, MAVSDK's parsing and, for a subscribed
one, a Python callback under the GIL the control loop needs. So at connection it asks
each vehicle (MAV_CMD_SET_MESSAGE_INTERVAL, which PX4 applies to the link it came on)
for the state at the rate the mission reads it, the attitude at the view's rate, health
and landed state (SYS_STATUS, EXTENDED_SYS_STATE: MAVSDK's health, landed state) at
STATUS_HZ, and turns off the streams nobody reads. PX4's own TIMESYNC requests (10 Hz)
go too: MAVSDK 4 does not answer them, and each cost a callback; PX4 still answers the
ground station's round trips (gcs.flight.link.VehicleLink.ping). What stays at PX4's
rate: HEARTBEAT (armed, mode), BATTERY_STATUS, HOME_POSITION, STATUSTEXT.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as _mav

__all__ = ["OFF", "STATUS_HZ", "message_id", "stream_rates"]

# Streams of PX4's onboard mode that nothing on the ground station reads (rate >= 1 Hz).
OFF = ("ATTITUDE", "HIGHRES_IMU", "GLOBAL_POSITION_INT", "ODOMETRY", "ALTITUDE",
       "DISTANCE_SENSOR", "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED", "SERVO_OUTPUT_RAW",
       "VFR_HUD", "GPS_RAW_INT", "ESTIMATOR_STATUS", "SCALED_PRESSURE", "VIBRATION",
       "SYSTEM_TIME", "PING", "OPEN_DRONE_ID_LOCATION", "OPEN_DRONE_ID_SYSTEM", "TIMESYNC")
STATUS_HZ = 2.0  # SYS_STATUS and EXTENDED_SYS_STATE (PX4: 5 Hz)


def message_id(name: str) -> int:
    """MAVLink id of a common message, e.g. 32 for LOCAL_POSITION_NED."""
    try:
        return getattr(_mav, f"MAVLINK_MSG_ID_{name}")
    except AttributeError:
        raise ValueError(f"{name}: not a MAVLink common message") from None


def stream_rates(state_hz: float, attitude_hz: float, quiet: bool) -> dict[str, float]:
    """{message: Hz} to ask for; 0 Hz turns a stream off (its interval -1)."""
    rates = {"LOCAL_POSITION_NED": state_hz, "ATTITUDE_QUATERNION": attitude_hz}
    if quiet:
        rates.update({"SYS_STATUS": STATUS_HZ, "EXTENDED_SYS_STATE": STATUS_HZ})
        rates.update(dict.fromkeys(OFF, 0.0))
    return rates
