"""PX4 parameters that decide a flight's safety: rules, the check, the fix (`--set-params`).

A `ParamRule` says what one parameter must be; `check_vehicles` reads every rule's
parameter on every vehicle (through the link's parameter calls, with timeouts) and
returns the mismatches; with `write` it writes each fix and reads it back. Two rule sets
use it: EKF2's vision settings for a mocap flight (gcs.flight.ekf) and, here, PX4's own
failsafes, which decide what a vehicle does when our setpoints or our link stop
(PX4's parameter reference, main of 2026):

- COM_OBL_RC_ACT (PX4 default 0), on setpoint loss (COM_OF_LOSS_T, 1 s): 0 Position,
  1 Altitude, 2 Stabilized (these need a pilot; without RC PX4 falls back to
  NAV_RCL_ACT), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm.
- NAV_DLL_ACT (0), on ground-station link loss (COM_DL_LOSS_T): 0 off, 1 Hold, 2 Return,
  3 Land, 5 Terminate, 6 Disarm.
- NAV_RCL_ACT (2), on RC loss and as the fallback above: 1 Hold, 2 Return, 3 Land,
  5 Terminate, 6 Disarm.
- RTL_RETURN_ALT (60 m): Return climbs to this above home (never higher);
  RTL_DESCEND_ALT (30 m): then descends to this above home before landing.
- GF_ACTION (2), PX4's geofence breach: 0 none, 1 warn, 2 Hold, 3 Return, 4 Terminate,
  5 Land; GF_MAX_HOR_DIST, GF_MAX_VER_DIST (0: off): its geofence, from home, m.

`failsafe_rules` refuses, for a vehicle at `home` under a geofence, every setting with
which one of these would take it out of the fence (Return climbing to RTL_RETURN_ALT
under a low ceiling), leave it with no one flying (a manual fallback without RC, no
action on link loss) or stop its motors in the air, and asks for PX4's own geofence
around ours; the fixes land it on setpoint and link loss.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

import numpy as np

from gcs.flight.link import CommandError

__all__ = ["Mismatch", "ParamRule", "check_vehicles", "failsafe_rules"]

LAND, HOLD, RETURN = 4, 5, 3  # COM_OBL_RC_ACT values
DLL_LAND = 3  # NAV_DLL_ACT / NAV_RCL_ACT value of Land
GF_LAND = 5
CEILING_MARGIN = 0.5  # m below the fence top that Return may climb to
GF_MARGIN = 2.0  # m PX4's geofence lies outside ours


@dataclass(frozen=True)
class ParamRule:
    """What one parameter must be. kind "int" or "float"; check: "equal" (== want),
    "bits" (every bit of want set; the fix sets them, keeping the others), "near"
    (|value - want| <= tolerance), "max" (<= want), "min" (>= want) or "oneof" (in
    `allowed`; the fix is want)."""

    name: str
    kind: str
    check: str
    want: float
    tolerance: float = 0.0
    why: str = ""
    allowed: tuple[float, ...] = field(default=())

    def ok(self, value: float) -> bool:
        if self.check == "bits":
            return (int(value) & int(self.want)) == int(self.want)
        if self.check == "near":
            return abs(value - self.want) <= self.tolerance
        # PX4 keeps a float parameter as float32: 81.2 reads back as 81.19999695
        want = float(np.float32(self.want)) if self.kind == "float" else self.want
        if self.check == "max":
            return value <= want + 1e-6
        if self.check == "min":
            return value >= want - 1e-6
        if self.check == "oneof":
            return value in self.allowed
        return value == want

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
        if self.check == "max":
            return f"<= {self.want:.3g}"
        if self.check == "min":
            return f">= {self.want:.3g}"
        if self.check == "oneof":
            return "one of " + ", ".join(f"{a:g}" for a in self.allowed)
        return f"{self.want:g}"


@dataclass(frozen=True)
class Mismatch:
    vehicle: str
    rule: ParamRule
    value: float | None  # None: could not be read
    error: str = ""
    purpose: str = "a mocap flight"

    def text(self) -> str:
        if self.value is None:
            return f"{self.rule.name}: cannot read ({self.error})"
        return (f"{self.rule.name} = {self.value:g}, {self.purpose} needs {self.rule.wanted()}"
                f" ({self.rule.why})")


async def check_params(link, rules: list[ParamRule], write: bool = False, wrote=None,
                       purpose: str = "a mocap flight") -> list[Mismatch]:
    """The rules `link` (a VehicleLink) fails; with write, each mismatch is written and
    read back, and only what is still wrong (or failed to write) is returned; what was
    written is appended to `wrote` as (vehicle, name, old value, new value)."""
    out = []
    silent = ""  # a vehicle that did not answer one request is not asked again
    for rule in rules:
        if silent:
            out.append(Mismatch(link.name, rule, None, silent, purpose))
            continue
        try:
            value = await link.get_param(rule.name, rule.kind)
        except CommandError as e:  # unknown to this PX4, or no answer
            out.append(Mismatch(link.name, rule, None, str(e), purpose))
            if e.result == "TIMEOUT":
                silent = f"not asked: {link.name} did not answer {rule.name}"
            continue
        if rule.ok(value):
            continue
        if write:
            old = value
            try:
                await link.set_param(rule.name, rule.kind, rule.fixed(value))
                value = await link.get_param(rule.name, rule.kind)
            except CommandError as e:
                out.append(Mismatch(link.name, rule, value, f"write failed: {e}", purpose))
                continue
            if wrote is not None:
                wrote.append((link.name, rule.name, old, value))
            if rule.ok(value):
                continue
        out.append(Mismatch(link.name, rule, value, "", purpose))
    return out


async def check_vehicles(links, rules, write: bool = False, names=None, wrote=None,
                         purpose: str = "a mocap flight") -> list[Mismatch]:
    """check_params on every link of `links` ({name: VehicleLink}), or those in `names`,
    concurrently. `rules` is a list, or a function of the link giving its own list."""
    chosen = [v for n, v in links.items() if names is None or n in names]

    async def one(link) -> list[Mismatch]:
        mine = rules(link) if callable(rules) else rules
        return await check_params(link, mine, write, wrote, purpose)

    results = await asyncio.gather(*(one(v) for v in chosen))
    return [m for r in results for m in r]


def failsafe_rules(home, fence_lo, fence_hi) -> list[ParamRule]:
    """The failsafe settings a vehicle at `home` (world ENU, on the ground) needs under the
    geofence fence_lo..fence_hi."""
    home = np.asarray(home, float)
    ceiling = float(fence_hi[2] - home[2]) - CEILING_MARGIN
    # Home is wherever it arms next, anywhere in the fence: PX4's fence must hold the
    # whole of ours seen from any point of it, its horizontal diagonal.
    reach = float(np.hypot(fence_hi[0] - fence_lo[0], fence_hi[1] - fence_lo[1]))
    falls = "motors off in the air: it falls"
    return [
        ParamRule("COM_OBL_RC_ACT", "int", "oneof", LAND, allowed=(RETURN, LAND, HOLD),
                  why="on setpoint loss: 0-2 need a pilot (without RC PX4 falls back to "
                      f"NAV_RCL_ACT or holds with no one flying), 6-7 {falls}; 4 lands"),
        ParamRule("NAV_DLL_ACT", "int", "oneof", DLL_LAND, allowed=(1, 2, DLL_LAND),
                  why="on link loss: 0 does nothing (a vehicle out of Offboard hovers until "
                      f"its battery is empty), 5-6 {falls}; 3 lands"),
        ParamRule("NAV_RCL_ACT", "int", "oneof", DLL_LAND, allowed=(1, 2, DLL_LAND),
                  why=f"the fallback of setpoint loss without RC: 5-6 {falls}; 3 lands"),
        ParamRule("RTL_RETURN_ALT", "float", "max", round(max(ceiling, 0.5), 2),
                  why=f"Return climbs to it above home: the fence top is {ceiling:.2f} m "
                      "above this vehicle's home, less a margin"),
        ParamRule("RTL_DESCEND_ALT", "float", "max", round(max(ceiling, 0.5), 2),
                  why="Return loiters at it above home before landing: inside the fence"),
        ParamRule("GF_ACTION", "int", "oneof", GF_LAND, allowed=(1, 2, 3, GF_LAND),
                  why=f"PX4's geofence breach: 4 {falls}; 5 lands"),
        ParamRule("GF_MAX_HOR_DIST", "float", "min", round(reach + GF_MARGIN, 1),
                  why=f"PX4's geofence around ours, from wherever it arms: our fence's "
                      f"diagonal is {reach:.1f} m"),
        ParamRule("GF_MAX_VER_DIST", "float", "min",
                  round(max(ceiling + CEILING_MARGIN + GF_MARGIN, 1.0), 1),
                  why="PX4's geofence around ours, above home"),
    ]
