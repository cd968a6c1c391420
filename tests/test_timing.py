"""The fixed-rate schedule: no drift, overruns counted and skipped."""

from __future__ import annotations

import asyncio
import time

from gcs.flight.timing import Schedule


def _run(period, ticks, work=lambda k: 0.0):
    async def go():
        s = Schedule(period)
        t0 = time.monotonic()
        async for k in s:
            if k >= ticks:
                break
            busy = work(k)
            if busy:
                time.sleep(busy)  # a blocking tick body
        return s, time.monotonic() - t0

    return asyncio.run(go())


def test_no_drift_over_many_ticks():
    s, wall = _run(0.01, 100)
    # 100 deadlines at 10 ms: the 101st tick starts at 1.0 s, not 1.0 s + accumulated error.
    assert abs(wall - 1.0) < 0.02
    summary = s.stats.summary()
    assert summary["overruns"] == 0 and summary["ticks"] == 101
    assert summary["lateness_p99_ms"] < 10


def test_overrun_is_counted_and_the_schedule_skips_ahead():
    s, _ = _run(0.01, 30, work=lambda k: 0.035 if k == 10 else 0.0)
    assert s.stats.overruns == 1
    # Later ticks are back on the grid: no burst of catch-up ticks.
    late = s.stats.lateness[-10:]
    assert max(late) < 0.005
