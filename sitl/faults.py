"""Fault injection for one simulated vehicle: what its radio link and battery do wrong.

`Faults` is an immutable, validated description; a vehicle holds one and swaps it whole
when changed at run time (`SimVehicle.set_faults`), so a reader never sees half an update.
`LinkGate` applies the link faults to each datagram, both directions.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from mission.declare import Settings, setting

__all__ = ["KINDS", "Faults", "LinkGate", "parse_fault"]


KINDS = ("cut", "mute", "deaf", "weak", "battery")
WEAK_HEIGHT = 1.0  # m above the ground a weak vehicle can still climb to
BATTERY_FAULT_DRAIN = 10.0  # %/s of a battery fault: PX4's low level (15 %) in about 9 s


@dataclass(frozen=True)
class Faults(Settings):
    """Per-vehicle faults (times in seconds since the swarm started).

    loss: probability that a datagram is dropped, each direction independently.
    latency: seconds added to every datagram, each direction (one way).
    cut_at, restore_at: the link is dead from cut_at until restore_at (None: for good).
    cut: the link is dead now, whatever the schedule (the run-time switch).
    mute: the vehicle stops answering: sends nothing at all (no heartbeat, telemetry or
    acks) but keeps flying and keeps acting on what it receives.
    deaf_commands: heartbeats and telemetry continue, but commands (land, hold, mode
    changes), parameter and mission requests get no answer and are not acted on (a hung
    commander); setpoints are still flown.
    weak: it cannot climb above WEAK_HEIGHT over the ground (motors or battery too weak).
    battery_drain: percent of full charge used per second while armed.
    at: scheduled faults, (kind, t) with kind in KINDS ("battery": BATTERY_FAULT_DRAIN):
    from t on, as if set (`swarmcap sitl --fault SYSID:KIND@T`).
    """

    loss: float = setting(0.0, ge=0.0, le=1.0, doc="datagram loss probability, each way")
    latency: float = setting(0.0, unit="s", ge=0.0, le=10.0, doc="added to every datagram")
    cut_at: float | None = setting(None, unit="s", ge=0.0, doc="the link dies then")
    restore_at: float | None = setting(None, unit="s", ge=0.0, doc="and comes back then")
    cut: bool = setting(False, doc="the link is dead now")
    mute: bool = setting(False, doc="sends nothing, still obeys")
    deaf_commands: bool = setting(False, doc="ignores commands, flies setpoints")
    battery_drain: float = setting(0.0, unit="%/s", ge=0.0, le=100.0,
                                   doc="battery used per second while armed")
    weak: bool = setting(False, doc="cannot climb above WEAK_HEIGHT")
    at: tuple[tuple[str, float], ...] = setting((), doc="scheduled faults (kind, t)")

    def rules(self):
        for kind, t in self.at:
            yield ("at", kind in KINDS and isinstance(t, int | float) and 0 <= t < math.inf,
                   f"({kind!r}, {t!r}): kind must be one of {', '.join(KINDS)}, time >= 0 s")
        yield ("restore_at", self.restore_at is None or self.cut_at is not None,
               "needs cut_at (use cut=False to restore now)")
        yield ("restore_at", self.restore_at is None or self.cut_at is None
               or self.restore_at > self.cut_at, f"must be after cut_at = {self.cut_at}")

    def on(self, kind: str, t: float) -> bool:
        """Whether fault `kind` (KINDS) is on at time t, set or scheduled."""
        flag = {"cut": self.cut, "mute": self.mute, "deaf": self.deaf_commands,
                "weak": self.weak, "battery": False}[kind]
        return flag or any(k == kind and t >= at for k, at in self.at)

    def drain(self, t: float) -> float:
        """Battery use (%/s while armed) at time t."""
        return max(self.battery_drain, BATTERY_FAULT_DRAIN if self.on("battery", t) else 0.0)

    def link_dead(self, t: float) -> bool:
        """Whether the link is cut at time t (s since the swarm started)."""
        if self.on("cut", t):
            return True
        if self.cut_at is None or t < self.cut_at:
            return False
        return self.restore_at is None or t < self.restore_at


class LinkGate:
    """Decides each datagram's fate: None to drop it, else the delay (s) to deliver it."""

    def __init__(self, seed: int | None = None) -> None:
        self._rng = random.Random(seed)

    def admit(self, faults: Faults, t: float) -> float | None:
        if faults.link_dead(t):
            return None
        if faults.loss > 0.0 and self._rng.random() < faults.loss:
            return None
        return faults.latency


def parse_fault(text: str) -> tuple[int, str, float]:
    """`SYSID:KIND@T` (T seconds after start, default 0) as (system id, kind, t);
    ValueError saying what is wrong."""
    head, _, when = text.partition("@")
    sysid, sep, kind = head.partition(":")
    try:
        sid = int(sysid)
        t = float(when) if when else 0.0
    except ValueError:
        raise ValueError(f"--fault {text!r}: expected SYSID:KIND@T, e.g. 2:deaf@10") from None
    if not sep or kind not in KINDS:
        raise ValueError(f"--fault {text!r}: KIND must be one of {', '.join(KINDS)}")
    if not (1 <= sid <= 254) or not (0 <= t < math.inf):
        raise ValueError(f"--fault {text!r}: SYSID in 1..254, T >= 0 s")
    return sid, kind, t
