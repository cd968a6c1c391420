"""PX4 flight modes as MAVLink carries them: custom mode = main mode << 16 | sub mode << 24.

The values of `Mode` are the HEARTBEAT custom_mode words PX4 sends (px4_custom_mode.h),
so a heartbeat decodes with `Mode(custom_mode)` and DO_SET_MODE's (param2, param3) with
`Mode.from_main_sub`.
"""

from __future__ import annotations

from enum import IntEnum

from pymavlink.dialects.v20 import common as mav

__all__ = ["Mode", "base_mode", "custom_mode"]

# PX4 main modes (px4_custom_mode.h: PX4_CUSTOM_MAIN_MODE_*).
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO = 1, 2, 3, 4
MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 5, 6, 7
# Sub modes of MAIN_AUTO (PX4_CUSTOM_SUB_MODE_AUTO_*).
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6


def custom_mode(main: int, sub: int = 0) -> int:
    """The 32-bit custom mode word of PX4 (main mode in byte 2, sub mode in byte 3)."""
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


class Mode(IntEnum):
    """The PX4 navigation states this simulator implements or refuses by name."""

    MANUAL = custom_mode(MAIN_MANUAL)
    ALTCTL = custom_mode(MAIN_ALTCTL)
    POSCTL = custom_mode(MAIN_POSCTL)
    ACRO = custom_mode(MAIN_ACRO)
    STABILIZED = custom_mode(MAIN_STABILIZED)
    OFFBOARD = custom_mode(MAIN_OFFBOARD)
    HOLD = custom_mode(MAIN_AUTO, SUB_LOITER)
    TAKEOFF = custom_mode(MAIN_AUTO, SUB_TAKEOFF)
    LAND = custom_mode(MAIN_AUTO, SUB_LAND)
    RTL = custom_mode(MAIN_AUTO, SUB_RTL)
    MISSION = custom_mode(MAIN_AUTO, SUB_MISSION)

    @classmethod
    def from_main_sub(cls, main: int, sub: int = 0) -> Mode:
        """The mode DO_SET_MODE asks for; PX4 ignores the sub mode outside AUTO, and
        AUTO without a sub mode means Mission. Raises ValueError if unknown."""
        main, sub = int(main), int(sub)
        if main != MAIN_AUTO:
            sub = 0
        elif sub == 0:
            sub = SUB_MISSION
        return cls(custom_mode(main, sub))

    @property
    def label(self) -> str:
        """PX4's user-facing name, as in its "Switching to X" messages."""
        return _LABELS[self]

    @property
    def needs_rc(self) -> bool:
        """Manual modes need a stick input, which a simulated vehicle never has."""
        return self in (Mode.MANUAL, Mode.ALTCTL, Mode.POSCTL, Mode.ACRO, Mode.STABILIZED)


_LABELS = {
    Mode.MANUAL: "Manual", Mode.ALTCTL: "Altitude", Mode.POSCTL: "Position",
    Mode.ACRO: "Acro", Mode.STABILIZED: "Stabilized", Mode.OFFBOARD: "Offboard",
    Mode.HOLD: "Hold", Mode.TAKEOFF: "Takeoff", Mode.LAND: "Land", Mode.RTL: "Return",
    Mode.MISSION: "Mission",
}


def base_mode(mode: Mode, armed: bool) -> int:
    """HEARTBEAT base_mode flags as PX4 sets them for a navigation state."""
    flags = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        flags |= mav.MAV_MODE_FLAG_SAFETY_ARMED
    if mode.needs_rc:
        flags |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if mode is not Mode.MANUAL and mode is not Mode.ACRO:
        flags |= mav.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode in (Mode.POSCTL, Mode.OFFBOARD) or (mode >> 16) & 0xFF == MAIN_AUTO:
        flags |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
    if mode is Mode.OFFBOARD or (mode >> 16) & 0xFF == MAIN_AUTO:
        flags |= mav.MAV_MODE_FLAG_AUTO_ENABLED
    return flags
