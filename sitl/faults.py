"""Fault injection for one simulated vehicle: what its radio link and battery do wrong.

`Faults` is an immutable, validated description; a vehicle holds one and swaps it whole
when changed at run time (`SimVehicle.set_faults`), so a reader never sees half an update.
`LinkGate` applies the link faults to each datagram, both directions.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, fields

__all__ = ["Faults", "LinkGate"]


@dataclass(frozen=True)
class Faults:
    """Per-vehicle faults (times in seconds since the swarm started).

    loss: probability that a datagram is dropped, each direction independently.
    latency: seconds added to every datagram, each direction (one way).
    cut_at, restore_at: the link is dead from cut_at until restore_at (None: for good).
    cut: the link is dead now, whatever the schedule (the run-time switch).
    mute: the vehicle stops answering: sends nothing at all (no heartbeat, telemetry or
    acks) but keeps flying and keeps acting on what it receives.
    deaf_commands: heartbeats and telemetry continue, but commands, parameter and
    mission requests get no answer and are not acted on (a hung commander).
    battery_drain: percent of full charge used per second while armed.
    """

    loss: float = 0.0
    latency: float = 0.0
    cut_at: float | None = None
    restore_at: float | None = None
    cut: bool = False
    mute: bool = False
    deaf_commands: bool = False
    battery_drain: float = 0.0

    def __post_init__(self) -> None:
        def num(name, lo, hi, optional=False):
            v = getattr(self, name)
            if optional and v is None:
                return
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and not math.isnan(v)
            if not ok or not lo <= v <= hi:
                opt = " or None" if optional else ""
                raise ValueError(f"Faults.{name} = {v!r}: must be in [{lo}, {hi}]{opt}")

        num("loss", 0.0, 1.0)
        num("latency", 0.0, 10.0)
        num("cut_at", 0.0, math.inf, optional=True)
        num("restore_at", 0.0, math.inf, optional=True)
        num("battery_drain", 0.0, 100.0)
        for f in fields(self):
            if f.type == "bool" and not isinstance(getattr(self, f.name), bool):
                raise ValueError(f"Faults.{f.name} = {getattr(self, f.name)!r}: must be a bool")
        if self.restore_at is not None and self.cut_at is None:
            raise ValueError("Faults.restore_at needs cut_at (use cut=False to restore now)")
        if self.restore_at is not None and self.restore_at <= self.cut_at:
            raise ValueError(f"Faults.restore_at = {self.restore_at}: must be after "
                             f"cut_at = {self.cut_at}")

    def link_dead(self, t: float) -> bool:
        """Whether the link is cut at time t (s since the swarm started)."""
        if self.cut:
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
