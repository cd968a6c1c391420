"""The flight's figures, gathered as an observer of its tick records.

What `swarmcap sim --json` prints: capture and its time, the closest pair over the whole
flight, separation-filter corrections, and the loop's timing (lateness, jitter, compute,
telemetry age, overruns), from the records alone.
"""

from __future__ import annotations

import math

import numpy as np

from gcs.flight.tick import Observer, TickRecord

__all__ = ["FlightMetrics"]


class FlightMetrics(Observer):
    def __init__(self, period: float) -> None:
        self.period = period
        self.ticks = 0
        self.captured = False
        self.capture_time = math.nan
        self.min_separation = math.inf
        self.filtered = 0
        self.overruns = 0
        self._times: list[float] = []
        self._lateness: list[float] = []
        self._compute: list[float] = []
        self._age: list[float] = []

    def on_tick(self, r: TickRecord) -> None:
        self.ticks += 1
        self.min_separation = min(self.min_separation, r.min_separation)
        self.filtered += r.out.filtered
        if r.out.captured and not self.captured:
            self.captured, self.capture_time = True, r.out.capture_time
        self.overruns = r.overruns
        self._times.append(r.mono)
        self._lateness.append(r.lateness)
        self._compute.append(r.compute)
        self._age.append(r.telemetry_age)

    def summary(self) -> dict:
        def ms(x: list[float], q: float) -> float:
            return float(np.percentile(x, q) * 1e3) if x else math.nan

        jitter = np.abs(np.diff(np.array(self._times)) - self.period)
        return {
            "captured": self.captured,
            "capture_time_s": self.capture_time if self.captured else None,
            "min_separation_m": self.min_separation,
            "loop_p99_jitter_ms": float(np.percentile(jitter, 99) * 1e3) if len(jitter) else 0.0,
            "loop_max_jitter_ms": float(jitter.max() * 1e3) if len(jitter) else 0.0,
            "overruns": self.overruns,
            "ticks": self.ticks,
            "lateness_p99_ms": ms(self._lateness, 99),
            "telemetry_age_median_ms": ms(self._age, 50),
            "telemetry_age_p99_ms": ms(self._age, 99),
            "compute_median_ms": ms(self._compute, 50),
            "compute_p99_ms": ms(self._compute, 99),
            "safety_filter_corrections": self.filtered,
        }
