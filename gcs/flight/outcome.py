"""How a flight ended, vehicle by vehicle, and the exit code that says it.

Every vehicle we fly ends in one of five states:
- `landed`: it flew and is now disarmed on the ground;
- `disarmed`: disarmed without a landing of ours (it never took off, or was killed);
- `left to failsafe`: out of our reach (its link silent, or it refused land and hold):
  PX4's own failsafe decides, and the note says which action its parameters select;
- `airborne`: still armed in the air when the ground station gave up waiting;
- `unknown`: no telemetry to tell.

Exit codes of `swarmcap sim` / `fly`: 0 every vehicle ended on the ground; 3 any did
not, or is unknown; 2 bad input; 1 the flight could not start (everything on the ground).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["EXIT_BAD_INPUT", "EXIT_NOT_ON_GROUND", "EXIT_NOT_STARTED", "EXIT_OK", "STATES",
           "VehicleOutcome", "exit_code"]

STATES = ("landed", "disarmed", "left to failsafe", "airborne", "unknown")
ON_GROUND = ("landed", "disarmed")
EXIT_OK, EXIT_NOT_STARTED, EXIT_BAD_INPUT, EXIT_NOT_ON_GROUND = 0, 1, 2, 3


@dataclass(frozen=True)
class VehicleOutcome:
    name: str
    state: str  # one of STATES
    position: tuple[float, float, float] | None  # last world ENU position, m
    what: str  # what happened to it, in a few words

    def as_dict(self) -> dict:
        pos = None if self.position is None else [round(c, 3) for c in self.position]
        return {"name": self.name, "state": self.state, "position": pos, "what": self.what}

    def line(self) -> str:
        where = ("?" if self.position is None else
                 "({:.1f}, {:.1f}, {:.1f})".format(*self.position))
        return f"{self.name:<8} {self.state:<17} at {where:<20} {self.what}"


def last_position(p) -> tuple[float, float, float] | None:
    p = np.asarray(p, float)
    return tuple(float(c) for c in p) if p.shape == (3,) and np.isfinite(p).all() else None


def classify(name: str, *, known: bool, armed: bool, in_air: bool, took_off: bool,
             position, what: str, left: bool = False, killed: bool = False) -> VehicleOutcome:
    """The outcome of one vehicle from its last telemetry: `known` (telemetry recent
    enough to trust), `left` (we stopped reaching it: silent, or it refused land and
    hold), `took_off` in this flight, `killed` by the operator."""
    pos = last_position(position)
    if left:
        state = "left to failsafe"
    elif not known:
        state = "unknown"
    elif not armed:
        state = "landed" if took_off and not killed else "disarmed"
    elif in_air:
        state = "airborne"
    else:
        state = "landed"  # on the ground, motors still armed: PX4 disarms it shortly
        what = f"{what}; on the ground, still armed" if what else "on the ground, still armed"
    return VehicleOutcome(name, state, pos, what)


def exit_code(outcomes: list[VehicleOutcome], started: bool) -> int:
    """0 all on the ground after a flight; 1 could not start (all on the ground); 3 any
    vehicle not on the ground or unknown."""
    if any(o.state not in ON_GROUND for o in outcomes):
        return EXIT_NOT_ON_GROUND
    return EXIT_OK if started else EXIT_NOT_STARTED
