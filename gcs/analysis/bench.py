"""`swarmcap bench`: the wall time of one full mission step, numba against plain numpy.

For each N, a mid-mission state (half the capture UAVs on the ring, half still in
pursuit, the target moving) is stepped `--ticks` times after JIT warm-up; the compiled
step (`mission.step.step_kernel`, as the ground station and the simulator call it) and
the numpy step (`mission.step_reference`) run on the same states in the same run, once
with the default (closed-form) game solver and once with the paper's iterative solver.
"""

from __future__ import annotations

import gc
import math
import time

import numpy as np

from mission.capture import PIPELINE, PURSUIT
from mission.params import MissionParams
from mission.step import F_K, Mission
from mission.step_reference import ReferenceStep

NUMPY_BUDGET_S = 3.0  # per row: the numpy step is timed for at most this long


def bench_state(n: int, params: MissionParams, seed: int = 0):
    """(params sized for n, pos, vel, phase, tpos, tvel): half on the ring, half pursuing."""
    p = params.sized_for(n)
    q = p.pipeline
    half = 40.0 + q.r_c + q.r_l
    p = p.replace(arena={"lo": [-half, -half, 0.0], "hi": [half, half, 10.0]})
    rng = np.random.default_rng(seed)
    tpos = np.array([0.0, 0.0, 5.0])
    tvel = np.array([1.0, 0.5, 0.0])
    ring = np.arange(n) < (n + 1) // 2
    az = 2 * math.pi * rng.random(n)
    r = np.where(ring, q.r_l + rng.uniform(-0.2, 0.2, n), q.r_c + p.capture.hysteresis + 2 +
                 rng.uniform(0, 20, n))
    z = tpos[2] + np.where(ring, rng.uniform(-0.2, 0.2, n), rng.uniform(-3, 3, n))
    pos = np.stack([r * np.cos(az), r * np.sin(az), z], 1)
    vel = rng.normal(0, 1.0, (n, 3))
    phase = np.where(ring, PIPELINE, PURSUIT).astype(np.int64)
    return p, pos, vel, phase, tpos, tvel


def _time(fn, ticks: int, budget: float | None = None) -> np.ndarray:
    out = []
    start = time.perf_counter()
    for _ in range(ticks):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
        if budget is not None and time.perf_counter() - start > budget and len(out) >= 5:
            break
    return np.array(out) * 1e3


def bench_row(n: int, solver: str, ticks: int) -> dict:
    base = MissionParams().replace(game={"solver": solver})
    p, pos, vel, phase, tpos, tvel = bench_state(n, base)
    mission = Mission(p, n)
    mission.phase[:] = phase
    mission.fstate[F_K] = n  # the assignment is settled: no event this tick
    ref = ReferenceStep(p, n)
    for _ in range(3):  # JIT warm-up and warm start
        mission.step(0.0, pos, vel, tpos, tvel)
        ref.step(pos, vel, phase, tpos, tvel)
    mission.phase[:] = phase
    gc.disable()
    try:
        t_nb = _time(lambda: mission.step(0.0, pos, vel, tpos, tvel), ticks)
        t_np = _time(lambda: ref.step(pos, vel, phase, tpos, tvel), ticks, NUMPY_BUDGET_S)
    finally:
        gc.enable()
    med, med_np = float(np.median(t_nb)), float(np.median(t_np))
    return {
        "n": n, "median_ms": med, "p99_ms": float(np.percentile(t_nb, 99)),
        "numpy_median_ms": med_np, "numpy_p99_ms": float(np.percentile(t_np, 99)),
        "ratio": med_np / med, "numpy_ticks": len(t_np),
    }


GOALS = {("riccati", 4): 0.05, ("riccati", 100): 0.5, ("riccati", 256): 2.0,
         ("iterative", 100): 30.0}
