"""PX4's EKF2 parameters for a motion-capture flight: read, compare, and (on request) write.

With mocap as the only position source PX4's EKF2 must fuse external vision (EV)
position and take its height from it, and must not wait for GPS. PX4's parameter
reference (EKF2 group, v1.14 and later):

- EKF2_EV_CTRL, bitmask: 0 horizontal position, 1 vertical position, 2 3D velocity,
  3 yaw. A mocap flight needs bits 0 and 1, and 3 when the mocap's yaw is fused.
- EKF2_HGT_REF: 0 barometer, 1 GPS, 2 range sensor, 3 vision. Needs 3.
- EKF2_GPS_CTRL: GPS aiding bitmask; 0 = GPS off (indoors there is none to wait for).
- EKF2_EV_DELAY (ms): the vision measurement's delay relative to the IMU; close to the
  latency from the mocap frame to PX4 (PX4 applies it after a reboot).

The rules are data (`mocap_rules`); gcs.flight.px4params.check_vehicles runs them on
every linked vehicle and reports each mismatch.
"""

from __future__ import annotations

from gcs.config import MocapConfig
from gcs.flight.px4params import ParamRule

EV_HPOS, EV_VPOS, EV_VEL, EV_YAW = 1, 2, 4, 8  # EKF2_EV_CTRL bits
HGT_REF_VISION = 3
EV_DELAY_TOLERANCE_MS = 5.0  # at least; or half the expected delay, whichever is larger


def mocap_rules(cfg: MocapConfig, latency_s: float = 0.0) -> list[ParamRule]:
    """The EKF2 settings a flight on `cfg`'s mocap needs; latency_s: the measured delay
    from a mocap frame to its send (added to the mocap's own configured latency)."""
    bits = EV_HPOS | EV_VPOS | (EV_YAW if cfg.yaw else 0)
    delay_ms = round(1000.0 * (cfg.latency + latency_s), 1)
    return [
        ParamRule("EKF2_EV_CTRL", "int", "bits", bits,
                  why="fuse vision horizontal and vertical position"
                      + (" and yaw" if cfg.yaw else "")),
        ParamRule("EKF2_HGT_REF", "int", "equal", HGT_REF_VISION, why="height from vision"),
        ParamRule("EKF2_GPS_CTRL", "int", "equal", 0, why="GPS off indoors"),
        ParamRule("EKF2_EV_DELAY", "float", "near", delay_ms,
                  max(EV_DELAY_TOLERANCE_MS, 0.5 * delay_ms),
                  why="the mocap's latency; PX4 applies it after a reboot"),
    ]
