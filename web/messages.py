"""What the web view is given: the fixed description of what it draws (`ViewSetup`).

Everything that changes arrives as the flight's tick records and events (the view is an
observer: `on_tick(record)` reads the fields of gcs.flight.tick.TickRecord, `on_event(e)`
those of its Event), and operator commands go back through the `control` object the view
is given (start, hold_all, resume, land_all, return_all, kill_all(confirm=True),
set_pipeline(name, value) -> error text or None, all coroutines).
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["EDITABLE", "ViewSetup"]

EDITABLE = ("v_e", "k1", "k2", "k3", "k4", "r_l", "r_x")  # pipeline values the operator sets


@dataclass(frozen=True)
class ViewSetup:
    captures: tuple[str, ...]
    target: str
    geofence_lo: tuple[float, float, float]
    geofence_hi: tuple[float, float, float]
    r_l: float
    r_x: float
    dt: float
    pipeline: dict[str, float] = field(default_factory=dict)  # EDITABLE's values

    @property
    def names(self) -> tuple[str, ...]:
        return self.captures + (self.target,)
