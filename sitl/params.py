"""The simulated vehicle's parameters: a small PX4 set, PX4's names, defaults and types.

Only parameters the simulator acts on are listed. Values travel in PARAM_VALUE /
PARAM_SET as PX4 sends them: REAL32 as the float, INT32 bit-copied into the float
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), which is what MAVSDK expects from PX4.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping

from pymavlink.dialects.v20 import common as mav

__all__ = ["PARAMS", "ParamStore", "decode_value", "encode_value"]

INT32, REAL32 = mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_REAL32

# name: (type, default, min, max). Defaults are PX4's (v1.14/1.15) except where noted.
PARAMS: dict[str, tuple[int, float, float, float]] = {
    "MAV_SYS_ID": (INT32, 1, 1, 250),
    "MAV_TYPE": (INT32, 2, 0, 40),
    "SYS_AUTOSTART": (INT32, 10040, 0, 9999999),
    # Offboard: signal timeout and loss action (0 Position, 1 Altitude, 2 Manual,
    # 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm); manual modes need RC, which a
    # simulated vehicle has none of, so they fall through to the RC loss action.
    "COM_OF_LOSS_T": (REAL32, 1.0, 0.0, 60.0),
    "COM_OBL_RC_ACT": (INT32, 0, 0, 7),
    "NAV_RCL_ACT": (INT32, 2, 0, 6),  # RC loss: 1 Hold, 2 Return, 3 Land, 5 Term., 6 Disarm
    "COM_RCL_EXCEPT": (INT32, 0, 0, 31),
    "COM_RC_IN_MODE": (INT32, 1, 0, 4),
    # Data link (GCS heartbeat) loss: 0 off, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm.
    "NAV_DLL_ACT": (INT32, 0, 0, 6),
    "COM_DL_LOSS_T": (INT32, 10, 5, 300),
    "COM_DISARM_LAND": (REAL32, 2.0, -1.0, 20.0),
    "COM_DISARM_PRFLT": (REAL32, 10.0, -1.0, 20.0),
    "MIS_TAKEOFF_ALT": (REAL32, 2.5, 0.0, 1000.0),
    "MPC_TKO_SPEED": (REAL32, 1.5, 1.0, 5.0),
    "MPC_LAND_SPEED": (REAL32, 0.7, 0.6, 10.0),
    "MPC_LAND_ALT2": (REAL32, 5.0, 0.0, 122.0),
    "MPC_XY_CRUISE": (REAL32, 5.0, 3.0, 20.0),
    "MPC_XY_VEL_MAX": (REAL32, 12.0, 0.0, 20.0),
    "MPC_Z_VEL_MAX_UP": (REAL32, 3.0, 0.5, 8.0),
    "MPC_Z_VEL_MAX_DN": (REAL32, 1.5, 0.5, 4.0),
    "MPC_XY_P": (REAL32, 0.95, 0.0, 2.0),
    "MPC_Z_P": (REAL32, 1.0, 0.1, 1.5),
    "MPC_YAWRAUTO_MAX": (REAL32, 45.0, 5.0, 360.0),
    "RTL_RETURN_ALT": (REAL32, 60.0, 0.0, 150.0),
    "RTL_DESCEND_ALT": (REAL32, 30.0, 0.0, 100.0),
    # PX4's own geofence, from home (0: off); GF_ACTION: 0 none, 1 warning, 2 Hold,
    # 3 Return, 4 Terminate, 5 Land.
    "GF_ACTION": (INT32, 2, 0, 5),
    "GF_MAX_HOR_DIST": (REAL32, 0.0, 0.0, 10000.0),
    "GF_MAX_VER_DIST": (REAL32, 0.0, 0.0, 1000.0),
    # Battery: warning thresholds (fraction) and the action at them (0 Warning,
    # 1 Return, 2 Land, 3 Return at critical; any action lands at emergency).
    "BAT_LOW_THR": (REAL32, 0.15, 0.12, 0.5),
    "BAT_CRIT_THR": (REAL32, 0.07, 0.05, 0.5),
    "BAT_EMERGEN_THR": (REAL32, 0.05, 0.03, 0.5),
    "COM_LOW_BAT_ACT": (INT32, 0, 0, 3),
    "BAT1_N_CELLS": (INT32, 4, 1, 16),
    # EKF2 aiding sources (src/modules/ekf2/params_*.yaml). GPS_CTRL bits: 1 lon/lat,
    # 2 altitude, 4 3D velocity, 8 dual-antenna heading (0: GPS not fused). EV_CTRL bits:
    # 1 horizontal position, 2 vertical position, 4 3D velocity, 8 yaw. HGT_REF: 0 baro,
    # 1 GPS, 2 range, 3 vision. EV_DELAY: ms of the vision sample behind its timestamp.
    # EV_NOISE_MD: 0 the message's variance (parameters as lower bound), 1 parameters.
    # MAG_TYPE: 0 automatic, 1 heading, 5 none, 6 init only. Simulated: GPS_CTRL 0 with
    # EV_CTRL bit 1 makes vision the position source (sitl.estimator).
    "EKF2_GPS_CTRL": (INT32, 7, 0, 15),
    "EKF2_EV_CTRL": (INT32, 0, 0, 15),
    "EKF2_HGT_REF": (INT32, 1, 0, 3),
    "EKF2_EV_DELAY": (REAL32, 0.0, 0.0, 300.0),
    "EKF2_EV_NOISE_MD": (INT32, 0, 0, 1),
    "EKF2_EVP_NOISE": (REAL32, 0.1, 0.01, 10.0),
    "EKF2_EVA_NOISE": (REAL32, 0.1, 0.05, 10.0),
    "EKF2_MAG_TYPE": (INT32, 0, 0, 6),
    # A lab's (sitl.px4.indoor_params), accepted and not simulated: the simulated height
    # has no barometer or range finder to be off, and there is no GPS driver to stop.
    "EKF2_BARO_CTRL": (INT32, 1, 0, 1),
    "EKF2_RNG_CTRL": (INT32, 1, 0, 2),
    "SENS_EN_GPSSIM": (INT32, 1, 0, 1),
    "SYS_HAS_GPS": (INT32, 1, 0, 1),
}


def encode_value(ptype: int, value: float) -> float:
    """The float that carries `value` in PARAM_VALUE (bytewise for integers)."""
    if ptype == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(ptype: int, carried: float) -> float:
    """Inverse of encode_value."""
    if ptype == INT32:
        return struct.unpack("<i", struct.pack("<f", carried))[0]
    return float(carried)


def _check(name: str, value) -> float:
    if name not in PARAMS:
        raise ValueError(f"unknown parameter {name!r}: known are {', '.join(sorted(PARAMS))}")
    ptype, _, lo, hi = PARAMS[name]
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ptype == INT32:
        ok = ok and float(value).is_integer()
    if not ok or not lo <= value <= hi:
        kind = "an integer" if ptype == INT32 else "a number"
        raise ValueError(f"parameter {name} = {value!r}: must be {kind} in [{lo}, {hi}]")
    return int(value) if ptype == INT32 else float(value)


class ParamStore:
    """Current values by name, in PARAMS order (that order gives the param_index)."""

    def __init__(self, overrides: Mapping[str, float] | None = None) -> None:
        self._names = list(PARAMS)
        self._values = {n: (int(d) if t == INT32 else float(d)) for n, (t, d, _, _) in
                        PARAMS.items()}
        for name, value in (overrides or {}).items():
            self._values[name] = _check(name, value)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __len__(self) -> int:
        return len(self._names)

    def set(self, name: str, value: float) -> None:
        """Set from Python: unknown names and out-of-range values raise ValueError."""
        self._values[name] = _check(name, value)

    def set_carried(self, name: str, carried: float) -> bool:
        """Set from a PARAM_SET's float; False if the name is unknown. Like PX4, the
        stored type wins over the sender's and the value is not range-checked."""
        if name not in PARAMS:
            return False
        ptype = PARAMS[name][0]
        value = decode_value(ptype, carried)
        if ptype == REAL32 and not math.isfinite(value):
            return False
        self._values[name] = value
        return True

    def index_of(self, name: str) -> int:
        return self._names.index(name) if name in PARAMS else -1

    def name_at(self, index: int) -> str | None:
        return self._names[index] if 0 <= index < len(self._names) else None

    def wire(self, name: str) -> tuple[bytes, float, int, int, int]:
        """(param_id, carried value, type, count, index): the PARAM_VALUE fields."""
        ptype = PARAMS[name][0]
        return (name.encode(), encode_value(ptype, self._values[name]), ptype,
                len(self._names), self._names.index(name))
