"""The flight's modes and the one state machine that moves between them.

A flight goes pre-flight -> arming -> take-off -> offboard -> flying, and ends landing ->
done, whatever happens. The operator can hold, land or kill from any airborne mode and
return from most; `ModeMachine.to` refuses a transition the table does not allow (so a
late or forged command cannot, say, resume a flight that is already landing) and tells
the flight of every change.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum

__all__ = ["AIRBORNE", "Mode", "ModeMachine", "TRANSITIONS"]


class Mode(StrEnum):
    PREFLIGHT = "preflight"  # connected, checking, waiting for the operator's start
    ARMING = "arming"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"  # priming setpoints and entering PX4's Offboard mode
    FLYING = "flying"  # the mission's commands go out every tick
    HOLDING = "holding"  # every vehicle in PX4's Hold (operator or watchdog)
    LANDING = "landing"  # the safe ending: every airborne vehicle lands
    RETURNING = "returning"  # the operator's return: PX4's Return
    KILLED = "killed"  # motors off on every vehicle
    DONE = "done"  # the flight is over: each vehicle's outcome is known


AIRBORNE = frozenset({Mode.TAKEOFF, Mode.OFFBOARD, Mode.FLYING, Mode.HOLDING, Mode.LANDING,
                      Mode.RETURNING})

_ENDINGS = {Mode.LANDING, Mode.KILLED, Mode.DONE}
TRANSITIONS: dict[Mode, frozenset[Mode]] = {
    Mode.PREFLIGHT: frozenset({Mode.ARMING} | _ENDINGS),
    Mode.ARMING: frozenset({Mode.TAKEOFF} | _ENDINGS),
    Mode.TAKEOFF: frozenset({Mode.OFFBOARD, Mode.HOLDING, Mode.RETURNING} | _ENDINGS),
    Mode.OFFBOARD: frozenset({Mode.FLYING, Mode.HOLDING, Mode.RETURNING} | _ENDINGS),
    Mode.FLYING: frozenset({Mode.HOLDING, Mode.RETURNING} | _ENDINGS),
    Mode.HOLDING: frozenset({Mode.FLYING, Mode.RETURNING} | _ENDINGS),
    Mode.RETURNING: frozenset({Mode.HOLDING} | _ENDINGS),
    Mode.LANDING: frozenset({Mode.HOLDING, Mode.KILLED, Mode.DONE}),
    Mode.KILLED: frozenset({Mode.DONE}),
    Mode.DONE: frozenset(),
}


class ModeMachine:
    """The current mode; `to(new)` moves if TRANSITIONS allows it, calling
    on_change(old, new), and returns whether it moved."""

    def __init__(self, on_change: Callable[[Mode, Mode], None] | None = None) -> None:
        self.mode = Mode.PREFLIGHT
        self._on_change = on_change

    def can(self, new: Mode) -> bool:
        return new in TRANSITIONS[self.mode]

    def to(self, new: Mode) -> bool:
        if new == self.mode:
            return True
        if not self.can(new):
            return False
        old, self.mode = self.mode, new
        if self._on_change is not None:
            self._on_change(old, new)
        return True
