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

The rules are data (`mocap_rules`); `check_vehicles` runs them on every linked vehicle
through MAVSDK's param plugin and reports each mismatch as (vehicle, text).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

from mavsdk.asyncio.plugins.param import ParamAsync

from gcs.config import MocapConfig

EV_HPOS, EV_VPOS, EV_VEL, EV_YAW = 1, 2, 4, 8  # EKF2_EV_CTRL bits
HGT_REF_VISION = 3
EV_DELAY_TOLERANCE_MS = 5.0  # at least; or half the expected delay, whichever is larger


@dataclass(frozen=True)
class ParamRule:
    """What one parameter must be. kind: "int" or "float"; check: "equal" (== want),
    "bits" (every bit of want set; the fix sets them, keeping the others) or "near"
    (|value - want| <= tolerance)."""

    name: str
    kind: str
    check: str
    want: float
    tolerance: float = 0.0
    why: str = ""

    def ok(self, value: float) -> bool:
        if self.check == "bits":
            return (int(value) & int(self.want)) == int(self.want)
        if self.check == "near":
            return abs(value - self.want) <= self.tolerance
        return value == self.want

    def fixed(self, value: float) -> float:
        """The value to write for a mismatching `value`."""
        if self.check == "bits":
            return int(value) | int(self.want)
        return self.want

    def wanted(self) -> str:
        if self.check == "bits":
            return f"bits {int(self.want)} set"
        if self.check == "near":
            return f"{self.want:g} +- {self.tolerance:g}"
        return f"{self.want:g}"


@dataclass(frozen=True)
class Mismatch:
    vehicle: str
    rule: ParamRule
    value: float | None  # None: could not be read
    error: str = ""

    def text(self) -> str:
        if self.value is None:
            return f"{self.rule.name}: cannot read ({self.error})"
        return (f"{self.rule.name} = {self.value:g}, a mocap flight needs {self.rule.wanted()}"
                f" ({self.rule.why})")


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


async def _get(param: ParamAsync, rule: ParamRule) -> float:
    if rule.kind == "int":
        return float(await param.get_param_int(rule.name))
    return float(await param.get_param_float(rule.name))


async def _set(param: ParamAsync, rule: ParamRule, value: float) -> None:
    if rule.kind == "int":
        await param.set_param_int(rule.name, int(value))
    else:
        await param.set_param_float(rule.name, float(value))


async def check_params(name: str, param, rules: list[ParamRule], write: bool = False,
                       wrote=None) -> list[Mismatch]:
    """The rules `param` (a ParamAsync) fails; with write, each mismatch is written and
    read back, and only what is still wrong (or failed to write) is returned; what was
    written is appended to `wrote` as (vehicle, name, old value, new value)."""
    out = []
    for rule in rules:
        try:
            value = await _get(param, rule)
        except Exception as e:  # noqa: BLE001 (MAVSDK's ParamError, timeouts)
            out.append(Mismatch(name, rule, None, str(e)))
            continue
        if rule.ok(value):
            continue
        if write:
            try:
                old = value
                await _set(param, rule, rule.fixed(value))
                value = await _get(param, rule)
                if wrote is not None:
                    wrote.append((name, rule.name, old, value))
                if rule.ok(value):
                    continue
            except Exception as e:  # noqa: BLE001
                out.append(Mismatch(name, rule, value, f"write failed: {e}"))
                continue
        out.append(Mismatch(name, rule, value))
    return out


async def check_vehicles(links, rules: list[ParamRule], write: bool = False,
                         names=None, wrote=None) -> list[Mismatch]:
    """check_params on every link of `links` ({name: VehicleLink}), or those in `names`,
    concurrently; each vehicle's param plugin is made for the check and destroyed."""
    chosen = [v for n, v in links.items() if names is None or n in names]

    async def one(link) -> list[Mismatch]:
        param = ParamAsync(link.system)
        try:
            return await check_params(link.name, param, rules, write, wrote)
        finally:
            param.destroy()

    results = await asyncio.gather(*(one(v) for v in chosen))
    return [m for r in results for m in r]
