"""Loop timing: a fixed-rate schedule on the monotonic clock, and its statistics.

Deadlines are start + k * period, so lateness never accumulates into drift; a tick that
starts more than one period late is an overrun, and the schedule skips the ticks it
missed rather than bursting to catch up. The watchdog thread reads `last_tick` to tell a
stalled loop from a running one.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

import numpy as np


@dataclass
class LoopStats:
    """Per-tick lateness, compute time and telemetry age, summarised at the end."""

    period: float
    times: list[float] = field(default_factory=list)  # monotonic start of each tick
    lateness: list[float] = field(default_factory=list)  # s after the deadline
    compute: list[float] = field(default_factory=list)  # s spent in the tick body
    telemetry_age: list[float] = field(default_factory=list)  # s, oldest vehicle per tick
    overruns: int = 0

    def summary(self) -> dict[str, float]:
        def p(x: list[float], q: float) -> float:
            return float(np.percentile(x, q) * 1e3) if x else float("nan")

        periods = np.diff(np.array(self.times))
        jitter = np.abs(periods - self.period)
        return {
            "ticks": len(self.lateness),
            "overruns": self.overruns,
            "loop_p99_jitter_ms": float(np.percentile(jitter, 99) * 1e3) if len(jitter) else 0.0,
            "loop_max_jitter_ms": float(jitter.max() * 1e3) if len(jitter) else 0.0,
            "lateness_p99_ms": p(self.lateness, 99),
            "compute_median_ms": p(self.compute, 50),
            "compute_p99_ms": p(self.compute, 99),
            "telemetry_age_median_ms": p(self.telemetry_age, 50),
            "telemetry_age_p99_ms": p(self.telemetry_age, 99),
        }


class Schedule:
    """`async for k in Schedule(period):` ticks at start + k * period."""

    def __init__(self, period: float, stats: LoopStats | None = None):
        if period <= 0:
            raise ValueError(f"period = {period}: must be > 0")
        self.period = period
        self.stats = stats or LoopStats(period)
        self.last_tick = time.monotonic()
        self._start = 0.0
        self._k = 0

    def __aiter__(self):
        self._start = time.monotonic()
        self._k = 0
        return self

    async def __anext__(self) -> int:
        deadline = self._start + self._k * self.period
        now = time.monotonic()
        if deadline - now > 0.002:
            await asyncio.sleep(deadline - now - 0.0015)
        while (now := time.monotonic()) < deadline:  # the last 1.5 ms: yield, don't oversleep
            await asyncio.sleep(0)
        late = now - deadline
        if late > self.period:
            missed = int(late // self.period)
            self.stats.overruns += 1
            self._k += missed
            deadline += missed * self.period
            late = now - deadline
        self.stats.lateness.append(late)
        self.stats.times.append(now)
        self.last_tick = now
        k = self._k
        self._k += 1
        return k
