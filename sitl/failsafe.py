"""PX4's failsafe actions as its parameters choose them (commander/failsafe/failsafe.cpp).

An action is a Mode to fly (Hold, Return, Land) or one of DISARM / TERMINATE (motors
off). The simulated vehicle has no RC, so an offboard loss action that falls back to a
manual mode (COM_OBL_RC_ACT 0-2) cannot run and the RC loss action (NAV_RCL_ACT) decides.
"""

from __future__ import annotations

from sitl.modes import Mode

__all__ = ["DISARM", "TERMINATE", "battery_action", "data_link_loss_action",
           "geofence_action", "offboard_loss_action", "severity"]

TERMINATE, DISARM = "terminate", "disarm"
Action = Mode | str

_SEVERITY = {Mode.HOLD: 1, Mode.RTL: 2, Mode.LAND: 3, DISARM: 4, TERMINATE: 5}
# NAV_RCL_ACT / NAV_DLL_ACT values: 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm.
_LINK_LOSS = {1: Mode.HOLD, 2: Mode.RTL, 3: Mode.LAND, 5: TERMINATE, 6: DISARM}
# GF_ACTION values: 0 none, 1 warning (None here), 2 Hold, 3 Return, 4 Terminate, 5 Land.
_GEOFENCE = {2: Mode.HOLD, 3: Mode.RTL, 4: TERMINATE, 5: Mode.LAND}
# COM_OBL_RC_ACT values 3..7 (0-2 are manual modes).
_OFFBOARD_LOSS = {3: Mode.RTL, 4: Mode.LAND, 5: Mode.HOLD, 6: TERMINATE, 7: DISARM}


def severity(action: Action) -> int:
    """Order of actions: a worse one replaces an active one, not the reverse."""
    return _SEVERITY[action]


def offboard_loss_action(params) -> Action:
    act = int(params["COM_OBL_RC_ACT"])
    if act in _OFFBOARD_LOSS:
        return _OFFBOARD_LOSS[act]
    # Manual fallback without RC: RC loss action; "disabled" (0) leaves only landing.
    return _LINK_LOSS.get(int(params["NAV_RCL_ACT"]), Mode.LAND)


def data_link_loss_action(params) -> Action | None:
    """NAV_DLL_ACT's action, or None when disabled (0, PX4's default)."""
    act = int(params["NAV_DLL_ACT"])
    return _LINK_LOSS.get(act, Mode.LAND) if act else None


def battery_action(level: int, params) -> Action | None:
    """COM_LOW_BAT_ACT at a battery level (1 low, 2 critical, 3 emergency): 0 warns only,
    2 lands at critical, 3 returns at critical, and any action lands at emergency (1 is
    older PX4's "Return"). None means a warning."""
    act = int(params["COM_LOW_BAT_ACT"])
    if level == 3 and act:
        return Mode.LAND
    if level == 2 and act in (1, 3):
        return Mode.RTL
    if level == 2 and act == 2:
        return Mode.LAND
    return None


def geofence_action(params) -> Action | None:
    """GF_ACTION's action on a breach of PX4's own geofence (None: none or a warning)."""
    return _GEOFENCE.get(int(params["GF_ACTION"]))
