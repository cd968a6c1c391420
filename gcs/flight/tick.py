"""What a flight publishes: events, and one immutable record per control tick.

The control tick observes (every vehicle's latest telemetry), steps the mission and
dispatches the commands, then publishes a `TickRecord`: time, world states, the target
estimate, the step's outputs, the commands sent and the events of that tick. Everything
that watches a flight (the recorder, the web view, the metrics, the mocap health) is an
`Observer` and reads only these records and events, never the flight's own state.
Arrays in a record are read-only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission.step import StepOutput

__all__ = ["Event", "Observer", "TickRecord", "VehicleSample", "frozen"]


@dataclass(frozen=True)
class Event:
    """Something that happened: to the operator, a link, safety, a phase, a fault."""

    t: float  # s since the flight started (monotonic)
    kind: str  # "operator", "link", "safety", "phase", "fault", "outcome"
    text: str


@dataclass(frozen=True)
class VehicleSample:
    """One vehicle's telemetry as a tick read it (world ENU unless named _ned)."""

    name: str
    position: np.ndarray  # (3,) m; NaN before the first sample
    velocity: np.ndarray  # (3,) m/s
    attitude: np.ndarray  # (4,) w x y z, PX4's body FRD in NED
    position_ned: np.ndarray  # (3,) local NED, as PX4 reports it
    velocity_ned: np.ndarray
    origin: np.ndarray  # (3,) world ENU of the local origin
    armed: bool
    mode: str  # PX4's flight mode name (MAVSDK's FlightMode), e.g. "OFFBOARD"
    battery: float  # remaining fraction, NaN if unknown
    connected: bool
    age: float  # s since its last position sample (inf: none yet)
    local_ok: bool
    in_air: bool
    link_delay: float = 0.0  # s, the link's measured round trip (0: not measured)


@dataclass(frozen=True)
class TickRecord:
    """One control tick (N capture UAVs; per-vehicle tuples hold the captures, then the
    target)."""

    k: int  # tick number of this control run
    t: float  # mission time, s
    mono: float  # monotonic time the tick started
    mode: str  # the flight's mode (gcs.flight.modes.Mode) when it dispatched
    captures: tuple[str, ...]
    target: str
    vehicles: tuple[VehicleSample, ...]  # N + 1
    positions: np.ndarray  # (N, 3) the mission's input
    velocities: np.ndarray  # (N, 3)
    active: np.ndarray  # (N,) in the mission this tick
    target_position: np.ndarray  # (3,) the target estimate the mission used
    target_velocity: np.ndarray  # (3,)
    target_known: bool
    out: StepOutput
    commands: np.ndarray  # (N, 3) velocity sent to each capture UAV, NaN where none
    target_command: np.ndarray  # (3,) sent to a target we fly, NaN where none
    r_l: float  # the ring's radii at this tick (editable live)
    r_x: float
    min_separation: float  # m, closest pair this tick (active capture UAVs and target)
    lateness: float  # s after the tick's deadline
    compute: float  # s from the tick's start to its commands sent
    telemetry_age: float  # s, the oldest telemetry the mission used
    overruns: int  # ticks started more than a period late so far
    events: tuple[Event, ...]  # raised during this tick

    @property
    def names(self) -> tuple[str, ...]:
        return self.captures + (self.target,)

    @property
    def n(self) -> int:
        return len(self.captures)

    @property
    def sent(self) -> bool:
        """Whether this tick dispatched commands (the flight was flying)."""
        return bool(np.isfinite(self.commands).all(axis=1).any())


def frozen(a) -> np.ndarray:
    """A read-only float array (a record's arrays cannot be changed by an observer)."""
    out = np.array(a, dtype=float)
    out.flags.writeable = False
    return out


class Observer:
    """Watches a flight: `on_event` for every event, `on_tick` for every control tick,
    `on_status` for the vehicles' state while no control loop runs (pre-flight, take-off,
    landing; about 10 Hz). All run in the flight's event loop and must return quickly
    (queue, don't write)."""

    def on_event(self, event: Event) -> None:
        """An event, in or outside the control loop."""

    def on_tick(self, record: TickRecord) -> None:
        """A control tick's record."""

    def on_status(self, mode: str, vehicles: tuple[VehicleSample, ...]) -> None:
        """The flight's mode and every vehicle's latest sample, outside the control loop."""
