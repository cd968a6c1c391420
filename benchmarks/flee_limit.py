"""Why the fleeing target on the slower vehicle (lag x 1.5, N = 4) is the row that fails.

    .venv/bin/python benchmarks/flee_limit.py [--episodes K] [--seed S]

Prints two measurements (issue 15, item 4):
1. the fleeing target against a ring of 4 held still at r_l around it: how far off the
   ring's centre it circles (RMS, last 54 s of 60) and the share of ticks the capture
   test's gap condition fails, on the fitted vehicle and with every lag x 1.5. The target
   flees at full speed whenever it is off centre, so it circles by its own lag; the gap
   test (+-20 % of even at r_l = 1.5 m) allows about 0.33 m;
2. the robustness row flee x lag x 1.5 x 4 (`mission.sim.run_episode`, episodes seeds S..)
   with the mission's model as it is (the fitted vehicle) and told the true lag: what a
   vehicle model adapted in flight could gain at most.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np

from mission.capture import gap_error
from mission.evader import evader_command, initial_state, target_kernel, waypoint_array
from mission.methods import variant_params
from mission.sim import SimOptions, run_episode
from mission.vehicle import N_STATE, P_A_H_MAX, P_V_H_MAX, vehicle_init_state, vehicle_step


def still_ring(lag: float, seconds: float = 60.0) -> tuple[float, float]:
    """(RMS offset m, gap-fail share) of the fleeing target inside a still ring of 4."""
    p = variant_params("swarmcap", {"target": {"strategy": "flee"}}).sized_for(4)
    kp, tk = p.kernel(), target_kernel(p.target)
    tvp = p.vehicle.variant(lag=lag).packed()
    tvp[P_A_H_MAX] = min(tvp[P_A_H_MAX], p.target.a_max)
    tvp[P_V_H_MAX] = p.target.v_max
    r_l = p.pipeline.r_l
    ang = np.arange(4) * math.pi / 2 + 0.3
    ring = np.stack([[r_l * math.cos(a), r_l * math.sin(a), 2.0] for a in ang])
    active = np.ones(4, bool)
    tpos, tvel = np.array([[0.2, 0.1, 2.0]]), np.zeros((1, 3))
    tstate = np.zeros((1, N_STATE))
    vehicle_init_state(tvel, tstate, tvp)
    st, wp = initial_state(tk), waypoint_array(p.target)
    cmd, wind = np.zeros((1, 3)), np.zeros((1, 3))
    off, fail = [], []
    ticks = int(seconds / p.dt)
    for k in range(ticks):
        evader_command(kp, tk, tpos[0], tvel[0], ring, np.zeros((4, 3)), active, wp, st,
                       cmd[0])
        vehicle_step(tpos, tvel, tstate, cmd, wind, p.dt, tvp)
        if k > ticks // 10:
            off.append(math.hypot(tpos[0, 0], tpos[0, 1]))
            fail.append(gap_error(ring, active, tpos[0]) > p.capture.gap_tolerance)
    return float(np.sqrt(np.mean(np.square(off)))), float(np.mean(fail))


def row(episodes: int, seed: int, told: bool) -> tuple[float, float]:
    """(success rate, mean capture time s) of flee x lag x 1.5 x 4."""
    p = variant_params("swarmcap", {"target": {"strategy": "flee"}})
    truth = p.vehicle.variant(lag=1.5)
    if told:
        p = replace(p, vehicle=truth)
    opt = SimOptions(vehicle=truth)
    res = [run_episode(p, 4, seed + k, opt) for k in range(episodes)]
    times = [r.capture_time for r in res if r.success]
    return float(np.mean([r.success for r in res])), float(np.mean(times)) if times else math.nan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=3000)
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error("--episodes must be >= 1")
    t0 = time.perf_counter()
    for lag in (1.0, 1.5):
        o, f = still_ring(lag)
        print(f"still ring, vehicle lag x {lag}: target {o:.2f} m RMS off centre, "
              f"gap test failing {100 * f:.0f} % of ticks")
    for told in (False, True):
        s, c = row(args.episodes, args.seed, told)
        what = "told the true lag" if told else "the fitted vehicle"
        print(f"flee x lag x 1.5 x 4, mission model = {what}: success {s:.2f}, "
              f"capture {c:.1f} s ({args.episodes} episodes from seed {args.seed})")
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
