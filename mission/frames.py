"""Frame conversions at the vehicle boundary: world ENU, local NED, geodetic, mocap axes.

The mission works in one world ENU frame (SPEC.md, "Frames, units, time"); each simulated
PX4 reports local NED about its own origin (its spawn point) and geodetic positions from a
shared reference point (the world origin). A motion-capture system reports positions and
rigid-body quaternions in its own axes ("zup" or "yup", below); PX4 wants body FRD in
local NED. Conversions here are the only place that knows all the conventions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "AXES",
    "GRAVITY",
    "GeoRef",
    "enu_to_mocap",
    "enu_to_ned",
    "euler_from_accel",
    "euler_from_quat_ned",
    "mocap_to_enu",
    "ned_to_enu",
    "quat_conj",
    "quat_enu_flu_to_ned_frd",
    "quat_enu_to_mocap",
    "quat_from_axis_angle",
    "quat_from_yaw_enu",
    "quat_mocap_to_enu",
    "quat_mul",
    "quat_ned_frd_to_enu_flu",
    "quat_normalize",
    "quat_rotate",
    "quat_to_matrix",
    "quaternion_from_euler",
    "wrap_pi",
    "yaw_from_quat_ned",
]

GRAVITY = 9.80665  # m/s^2

# WGS84, for the local radii of curvature of the tangent-plane approximation.
_A = 6378137.0
_E2 = 6.69437999014e-3


_SWAP = np.array([1, 0, 2])
_FLIP = np.array([1.0, 1.0, -1.0])


def enu_to_ned(v) -> np.ndarray:
    """(east, north, up) -> (north, east, down); works on (3,) and (n, 3)."""
    return np.asarray(v, dtype=np.float64)[..., _SWAP] * _FLIP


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


# ---------------------------------------------------------------------- motion capture
#
# Quaternions are (w, x, y, z) numpy arrays (Hamilton, scalar first), shape (..., 4); a
# quaternion q_AB rotates body-B coordinates into frame A: v_A = q_AB v_B q_AB^-1.
# Outputs are normalised and put in the w >= 0 hemisphere (q and -q are one rotation).
#
# Mocap axis conventions ("axes"), the mocap origin being placed at the world origin:
#   "zup": Vicon, Qualisys, VRPN and libmotioncapture's usual: x, y horizontal, z up,
#          taken as the world ENU as is (align the mocap x axis with east), and a rigid
#          body defined with its x forward, y left, z up (FLU).
#   "yup": OptiTrack Motive's default: right-handed, y up, x and z horizontal. We use
#          ENU = (x_m, -z_m, y_m): Motive's x is the world's x (east) as with "zup",
#          -z north, y up. (PX4's motion-capture guide writes NED = (x_m, z_m, -y_m),
#          which takes Motive's x as north instead: the same up axis, the world turned
#          90 deg in yaw; align the room's x axis with the world x of the configuration
#          either way, since the geofence and origins are in that frame.) It is the
#          proper rotation of
#          +90 deg about x (det +1), so a Motive rigid body's own axes (created aligned
#          with the ground plane: x forward, y up, z right) map the same way and a body
#          at Motive's identity pose is at the ENU identity pose (facing east, level).

AXES = ("zup", "yup")

# Matrices taking mocap coordinates to ENU coordinates.
_M_TO_ENU = {"zup": np.eye(3),
             "yup": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])}
_S2 = math.sqrt(0.5)
# The same rotations as quaternions: identity, and +90 deg about x.
_Q_TO_ENU = {"zup": np.array([1.0, 0.0, 0.0, 0.0]), "yup": np.array([_S2, _S2, 0.0, 0.0])}
# q_NED<-ENU: 180 deg about (1, 1, 0)/sqrt2 (swaps x, y and flips z); q_FLU<-FRD: 180
# deg about x (flips y and z). Both are proper rotations, so no handedness trouble.
_Q_NED_ENU = np.array([0.0, _S2, _S2, 0.0])
_Q_FLU_FRD = np.array([0.0, 1.0, 0.0, 0.0])


def _axes(axes: str) -> str:
    if axes not in AXES:
        raise ValueError(f"axes = {axes!r}: must be one of {', '.join(AXES)}")
    return axes


def quat_normalize(q) -> np.ndarray:
    """q / |q| with w >= 0; raises ValueError for a zero or non-finite quaternion."""
    a = np.asarray(q, dtype=np.float64)
    if a.shape[-1:] != (4,):
        raise ValueError(f"quaternion shape {a.shape}: must be (..., 4) as (w, x, y, z)")
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    if not np.all(np.isfinite(a)) or np.any(n < 1e-12):
        raise ValueError(f"quaternion {a!r}: must be finite and non-zero")
    a = a / n
    return np.where(a[..., :1] < 0.0, -a, a)


def quat_conj(q) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    a = np.asarray(q, dtype=np.float64)
    return a * np.array([1.0, -1.0, -1.0, -1.0])


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product a b (apply b, then a); broadcasts over leading axes."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)


def quat_rotate(q, v) -> np.ndarray:
    """v (..., 3) rotated by the unit quaternion q: the body vector v in q's frame."""
    return np.einsum("...ij,...j->...i", quat_to_matrix(q), np.asarray(v, dtype=np.float64))


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of a quaternion (normalised first)."""
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


def quat_from_axis_angle(axis, angle: float) -> np.ndarray:
    """Rotation by `angle` (rad, right hand) about `axis` (any length > 0)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * a])


def quat_from_yaw_enu(yaw_enu: float) -> np.ndarray:
    """Body FLU in ENU, level, heading yaw_enu (rad from east, counter-clockwise)."""
    return quat_from_axis_angle((0.0, 0.0, 1.0), yaw_enu)


def mocap_to_enu(p, axes: str = "zup") -> np.ndarray:
    """Positions (..., 3) in mocap axes -> world ENU (m)."""
    return np.asarray(p, dtype=np.float64) @ _M_TO_ENU[_axes(axes)].T


def enu_to_mocap(p, axes: str = "zup") -> np.ndarray:
    """World ENU positions (..., 3) -> mocap axes (m); inverse of mocap_to_enu."""
    return np.asarray(p, dtype=np.float64) @ _M_TO_ENU[_axes(axes)]


def quat_mocap_to_enu(q_wxyz, axes: str = "zup") -> np.ndarray:
    """A rigid body's orientation as the mocap reports it -> body FLU in world ENU.

    For "yup" both the world and the body axes are Motive's, so the change of basis
    acts on both sides: q_enu = c q_m c^-1, c the mocap-to-ENU rotation."""
    c = _Q_TO_ENU[_axes(axes)]
    return quat_normalize(quat_mul(quat_mul(c, q_wxyz), quat_conj(c)))


def quat_enu_to_mocap(q_wxyz, axes: str = "zup") -> np.ndarray:
    """Inverse of quat_mocap_to_enu: body FLU in ENU -> the mocap's quaternion."""
    c = _Q_TO_ENU[_axes(axes)]
    return quat_normalize(quat_mul(quat_mul(quat_conj(c), q_wxyz), c))


def quat_enu_flu_to_ned_frd(q_wxyz) -> np.ndarray:
    """Body FLU in world ENU -> body FRD in local NED, the attitude PX4 wants (e.g. in
    VISION_POSITION_ESTIMATE / ODOMETRY): q_ned_frd = q_NED<-ENU q q_FLU<-FRD.

    Both sides change: swapping the components alone (w, y, x, -z), a common slip,
    changes only the world side and leaves a 90 deg yaw error. Facing east in ENU
    (identity) comes out as yaw +90 deg in NED; facing north as yaw 0."""
    return quat_normalize(quat_mul(quat_mul(_Q_NED_ENU, q_wxyz), _Q_FLU_FRD))


def quat_ned_frd_to_enu_flu(q_wxyz) -> np.ndarray:
    """Inverse of quat_enu_flu_to_ned_frd (both fixed rotations are their own inverse
    up to sign)."""
    return quat_normalize(quat_mul(quat_mul(quat_conj(_Q_NED_ENU), q_wxyz),
                                   quat_conj(_Q_FLU_FRD)))


def yaw_from_quat_ned(q_wxyz) -> np.ndarray | float:
    """Heading (rad, from north, clockwise, in [-pi, pi]) of body FRD in NED: the ZYX
    Euler yaw, as PX4 computes it."""
    w, x, y, z = np.moveaxis(quat_normalize(q_wxyz), -1, 0)
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return float(yaw) if np.ndim(yaw) == 0 else yaw


def euler_from_quat_ned(q_wxyz) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad, ZYX, of one body FRD in NED quaternion."""
    w, x, y, z = (float(c) for c in quat_normalize(q_wxyz))
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw
