"""Real-time scheduling where the system allows it (root, CAP_SYS_NICE, RLIMIT_RTPRIO).

On a machine whose cores are shared (PX4 SITL instances or simulated vehicles beside the
ground station), the ground station's control loop and its link processes, and the
simulated vehicles standing in for autopilots that would have boards of their own, run
when they are ready instead of after everyone else's time slices. Measured on 2 cores at
12 + 1 real PX4 (benchmarks/bench_px4.py): loop jitter p99 2.3 ms and telemetry age p99
24 ms at real-time priority, 59-63 ms and 199 ms without.
"""

from __future__ import annotations

import contextlib
import os

__all__ = ["LINK_PRIORITY", "LOOP_PRIORITY", "normal_priority", "realtime"]

LINK_PRIORITY = 10  # SCHED_FIFO: link processes, simulated vehicles ...
LOOP_PRIORITY = 20  # ... and the control loop, which preempts them


def realtime(on: bool = True, priority: int = LINK_PRIORITY) -> bool:
    """The calling thread (and the threads it starts from now on) at SCHED_FIFO
    `priority`, if asked and allowed; False (normal priority) otherwise."""
    if not on or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError):
        return False
    return True


def normal_priority() -> None:
    """The calling thread back to normal scheduling (after `realtime`)."""
    with contextlib.suppress(PermissionError, OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
