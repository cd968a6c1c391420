"""The fixed-rate schedule: no drift, overruns counted and skipped."""

from __future__ import annotations

import asyncio
import time

import numpy as np

from gcs.flight.timing import Schedule


def test_ticks_keep_to_their_deadlines_without_drift():
    """Tick k never starts before start + k * period, and no tick is made up late: the
    deadlines are the grid, not the last tick plus a period (which would drift by every
    tick's lateness)."""
    async def go():
        s = Schedule(0.01)
        ks = []
        async for k in s:
            ks.append(k)
            if k >= 60:
                break
        return s, ks

    s, ks = asyncio.run(go())
    late = np.array(s.stats.lateness)  # each tick's start after its own deadline
    assert (late >= 0).all()  # never early
    # a tick late by more than a period skips the deadlines it missed (an overrun), so
    # every tick starts within one period of its own deadline: no lateness carried on
    assert (late <= 0.01 + 1e-9).all()
    assert ks == sorted(set(ks)) and s.stats.summary()["ticks"] == len(ks)


def test_an_overrun_is_counted_and_the_schedule_skips_ahead():
    """A 35 ms tick body at a 10 ms period: the ticks it missed are skipped (no burst of
    catch-up ticks) and counted as an overrun."""
    async def go():
        s = Schedule(0.01)
        ks = []
        async for k in s:
            ks.append(k)
            if k == 10:
                time.sleep(0.035)  # a blocking tick body
            if len(ks) >= 30:
                break
        return s, ks

    s, ks = asyncio.run(go())
    assert s.stats.overruns >= 1
    after = ks[ks.index(10) + 1]
    assert after >= 13  # 10, then the deadlines 11..12 (at least) skipped
