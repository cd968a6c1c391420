"""Frame conversions at the simulated vehicle's boundary: world ENU, local NED, geodetic.

The mission works in one world ENU frame (SPEC.md, "Frames, units, time"); each simulated
PX4 reports local NED about its own origin (its spawn point) and geodetic positions from a
shared reference point (the world origin). Conversions here are the only place that knows
both conventions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "GRAVITY",
    "GeoRef",
    "enu_to_ned",
    "euler_from_accel",
    "ned_to_enu",
    "quaternion_from_euler",
    "wrap_pi",
]

GRAVITY = 9.80665  # m/s^2

# WGS84, for the local radii of curvature of the tangent-plane approximation.
_A = 6378137.0
_E2 = 6.69437999014e-3


def enu_to_ned(v) -> np.ndarray:
    """(east, north, up) -> (north, east, down); works on (3,) and (n, 3)."""
    a = np.asarray(v, dtype=np.float64)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def ned_to_enu(v) -> np.ndarray:
    """(north, east, down) -> (east, north, up); the same swap, its own inverse."""
    return enu_to_ned(v)


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class GeoRef:
    """Geodetic reference of the world ENU origin (degrees, metres AMSL).

    Default: PX4 SITL's default home (Zurich). Positions within a few km are mapped with
    the local tangent plane, the same approximation PX4's map projection makes.
    """

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def __post_init__(self) -> None:
        for name, lo, hi in (("lat_deg", -89.0, 89.0), ("lon_deg", -180.0, 180.0),
                             ("alt_m", -500.0, 9000.0)):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise ValueError(f"GeoRef.{name} = {v!r}: must be in [{lo}, {hi}]")

    def _radii(self) -> tuple[float, float]:
        s = math.sin(math.radians(self.lat_deg))
        d = 1.0 - _E2 * s * s
        r_north = _A * (1.0 - _E2) / d**1.5  # meridian radius
        r_east = _A / math.sqrt(d) * math.cos(math.radians(self.lat_deg))
        return r_north, r_east

    def to_geodetic(self, enu) -> tuple[float, float, float]:
        """World ENU (m) -> (lat deg, lon deg, alt m AMSL)."""
        e, n, u = (float(x) for x in enu)
        r_north, r_east = self._radii()
        return (self.lat_deg + math.degrees(n / r_north),
                self.lon_deg + math.degrees(e / r_east),
                self.alt_m + u)

    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """(lat deg, lon deg, alt m AMSL) -> world ENU (m)."""
        r_north, r_east = self._radii()
        return np.array([math.radians(lon_deg - self.lon_deg) * r_east,
                         math.radians(lat_deg - self.lat_deg) * r_north,
                         alt_m - self.alt_m])


def euler_from_accel(acc_ned, yaw: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of a multicopter producing acceleration acc_ned (m/s^2)
    at heading yaw: the thrust axis points along (a - g), as a hovering PX4 tilts."""
    an, ae, ad = (float(x) for x in acc_ned)
    c, s = math.cos(yaw), math.sin(yaw)
    ax = c * an + s * ae  # forward
    ay = -s * an + c * ae  # right
    up = GRAVITY - ad  # thrust per unit mass along -z
    pitch = math.atan2(-ax, up)
    roll = math.atan2(ay, math.hypot(ax, up))
    return roll, pitch, yaw


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    """(w, x, y, z) of the ZYX Euler angles (rad), as MAVLink's ATTITUDE_QUATERNION."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)
