"""COMMAND_LONG / COMMAND_INT of a simulated PX4: what it does and how it acknowledges.

As on PX4, a command the vehicle does not know is answered MAV_RESULT_UNSUPPORTED, and
DO_SET_MODE (how MAVSDK changes modes) is acknowledged twice: an immediate ACCEPTED
(configurable: IN_PROGRESS, or none) and then commander's real answer. NAV_TAKEOFF,
NAV_LAND and NAV_RETURN_TO_LAUNCH get commander's answer only. A ground station that
takes the first ack for success must check the mode in the next HEARTBEAT: its custom
mode is the truth.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mav

from sitl.modes import Mode

__all__ = ["Command", "handle_command"]

ACCEPTED, DENIED, UNSUPPORTED = (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED,
                                 mav.MAV_RESULT_UNSUPPORTED)
FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force (arm unchecked, kill)
MODE_ANSWER_DELAY = 0.02  # s from the immediate ack to commander's answer


class Command(NamedTuple):
    """A command as received: id, params 1..7 (COMMAND_INT x/y as degrees), sender."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int
    frame: int | None = None  # COMMAND_INT only

    @classmethod
    def from_message(cls, msg) -> Command:
        if msg.get_type() == "COMMAND_INT":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7,
                 msg.z)
            frame = msg.frame
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                 msg.param7)
            frame = None
        return cls(msg.command, p, msg.get_srcSystem(), msg.get_srcComponent(), frame)


def _int(x: float, default: int = -1) -> int:
    """A float param as an integer (MAVSDK sends NaN for unused params)."""
    return int(round(x)) if math.isfinite(x) else default


def _ack(v, cmd: Command, result: int, delay: float = 0.0) -> None:
    msg = v.mav.command_ack_encode(cmd.command, result, 0, 0, cmd.source_system,
                                   cmd.source_component)
    v.send([msg], delay=delay)


def _mode_change(v, cmd: Command, result: int) -> None:
    first = v.spec.first_mode_ack
    if first is not None:
        _ack(v, cmd, first)
    _ack(v, cmd, result, delay=MODE_ANSWER_DELAY if first is not None else 0.0)


def _takeoff_altitude(v, cmd: Command) -> float:
    """Param 7 of NAV_TAKEOFF as AMSL (NaN: PX4's default altitude)."""
    alt = cmd.params[6]
    if math.isnan(alt):
        return alt
    relative = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    if cmd.frame in relative:
        return alt + v.georef.alt_m + v.autopilot.home[2]
    return alt


def _request_message(v, cmd: Command, msg_id: int) -> None:
    """REQUEST_MESSAGE and its deprecated single-message forms: ack, then the message."""
    if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        msg = v.telemetry.autopilot_version(v.system_id)
    else:
        name = v.stream_name(msg_id)
        if name is None:
            _ack(v, cmd, DENIED)
            return
        msg = v.build(name)
        if msg is None:  # e.g. no global position to report
            _ack(v, cmd, mav.MAV_RESULT_FAILED)
            return
    _ack(v, cmd, ACCEPTED)
    v.send([msg])


def handle_command(v, cmd: Command) -> None:
    """Act on one command addressed to this vehicle and send its acknowledgement(s)."""
    ap, c, p = v.autopilot, cmd.command, cmd.params
    if c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
        force = _int(p[1]) == FORCE_MAGIC
        _ack(v, cmd, ap.arm(force) if p[0] >= 0.5 else ap.disarm(force))
    elif c == mav.MAV_CMD_DO_SET_MODE:
        if not _int(p[0], 0) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            _mode_change(v, cmd, DENIED)
            return
        try:
            mode = Mode.from_main_sub(_int(p[1]), _int(p[2], 0))
        except ValueError:
            _mode_change(v, cmd, DENIED)
            return
        _mode_change(v, cmd, ap.set_mode(mode))
    elif c == mav.MAV_CMD_NAV_TAKEOFF:
        _ack(v, cmd, ap.takeoff(_takeoff_altitude(v, cmd), v.georef.alt_m))
    elif c == mav.MAV_CMD_NAV_LAND:
        _ack(v, cmd, ap.set_mode(Mode.LAND))
    elif c == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        _ack(v, cmd, ap.set_mode(Mode.RTL))
    elif c == mav.MAV_CMD_DO_FLIGHTTERMINATION:
        if p[0] >= 0.5:
            ap.notify(mav.MAV_SEVERITY_EMERGENCY, "Flight termination active")
            ap.disarm(force=True)
        _ack(v, cmd, ACCEPTED)
    elif c == mav.MAV_CMD_DO_SET_HOME:
        if p[0] >= 0.5:
            ap.set_home(ap.nav_position)
        elif all(math.isfinite(x) for x in p[4:7]):
            ap.set_home(v.georef.to_enu(p[4], p[5], p[6]))
        else:
            _ack(v, cmd, DENIED)
            return
        _ack(v, cmd, ACCEPTED)
    elif c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
        _ack(v, cmd, ACCEPTED if v.set_interval(_int(p[0]), p[1]) else DENIED)
    elif c == mav.MAV_CMD_REQUEST_MESSAGE:
        _request_message(v, cmd, _int(p[0]))
    elif c == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        _request_message(v, cmd, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    elif c == mav.MAV_CMD_GET_HOME_POSITION:
        _request_message(v, cmd, mav.MAVLINK_MSG_ID_HOME_POSITION)
    else:
        _ack(v, cmd, UNSUPPORTED)
