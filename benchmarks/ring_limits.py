"""Where the ring's limits are: the fleeing target inside the ring, and the wobble against runners.

    .venv/bin/python benchmarks/ring_limits.py [--episodes K] [--seed S]

Prints three measurements (issue 15, items 2 and 4):
1. the fleeing target against a ring of 4 held still around it: how far off the ring's
   centre it circles (RMS, last 54 s of 60) and the share of ticks the capture test's gap
   condition fails, on the fitted vehicle and with every lag x 1.5, on the paper's ring
   (r_l = 1.5 m) and swarmcap's (2 m). The target flees at full speed whenever it is off
   centre, so it circles by its own lag, about as far whatever the ring's size; the gap
   test (+-20 % of even) allows 0.29-0.49 m of offset on the 1.5 m ring and 0.39-0.65 m
   on the 2 m one (depending on the direction);
2. the robustness row flee x lag x 1.5 x 4 (`mission.sim.run_episode`, episodes seeds
   S..): with the ring as it flew before the velocity tracker (track_q 0, accel_ff
   0.7 s), on the 1.5 m ring with the mission's model as it is (the fitted vehicle) and
   told the true lag (what a vehicle model adapted in flight could gain at most), and
   on the 2 m ring; then swarmcap as it is, on both rings;
3. the ring wobble against the straight runner (fitted vehicle, N = 4, the last 30 s of a
   30 s hold after the capture, 10 episodes from seed S), over all of it and outside the
   target's turns (its acceleration above 1 m/s^2, and 1 s either side): the runner
   reverses at the walls at 2.5 m/s. Measured twice: before the velocity tracker (PX4's
   own velocity loop, which follows about 0.7 s late, inside the ring's) and with it.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np

from mission.capture import gap_error
from mission.evader import evader_command, initial_state, target_kernel, waypoint_array
from mission.methods import UNTRACKED_RING, variant_params
from mission.sim import SimOptions, run_episode, target_vehicle
from mission.vehicle import N_STATE, vehicle_init_state, vehicle_step


def fleeing(r_l: float, before: bool = False):
    """swarmcap against the fleeing target on a ring of r_l (r_c 3 m beyond it, as the
    default's braking room); `before`: without the velocity tracker."""
    ring = {"r_l": r_l, "r_c": r_l + 3.0, **(UNTRACKED_RING if before else {})}
    return variant_params("swarmcap", {"target": {"strategy": "flee"}, "pipeline": ring})


def still_ring(lag: float, r_l: float, seconds: float = 60.0) -> tuple[float, float]:
    """(RMS offset m, gap-fail share) of the fleeing target inside a still ring of 4."""
    p = fleeing(r_l)
    kp, tk = p.kernel(), target_kernel(p.target)
    tvp = target_vehicle(p.vehicle.variant(lag=lag).packed(), p.target)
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


def row(episodes: int, seed: int, told: bool, r_l: float,
        before: bool) -> tuple[float, float]:
    """(success rate, mean capture time s) of flee x lag x 1.5 x 4 on a ring of r_l."""
    p = fleeing(r_l, before)
    truth = p.vehicle.variant(lag=1.5)
    if told:
        p = replace(p, vehicle=truth)
    opt = SimOptions(vehicle=truth)
    res = [run_episode(p, 4, seed + k, opt) for k in range(episodes)]
    times = [r.capture_time for r in res if r.success]
    return float(np.mean([r.success for r in res])), float(np.mean(times)) if times else math.nan


def runner_wobble(seed: int, before: bool, episodes: int = 10) -> tuple[float, float, float]:
    """(wobble m, wobble outside the turns m, share of the time in turns) against the
    straight runner: the worst UAV's RMS of its distance to the target minus its mean."""
    p = variant_params("swarmcap", {"target": {"strategy": "straight"},
                                    "pipeline": UNTRACKED_RING if before else {}})
    every, quiet, busy_share = [], [], []
    for k in range(episodes):
        r = run_episode(p, 4, seed + k, SimOptions(record_every=1, hold=30.0))
        t, pos, tgt = r.times, r.positions, r.target
        m = t > t[-1] - 30.0
        dd = np.linalg.norm(pos[m] - tgt[m][:, None, :], axis=2)
        dd -= dd.mean(axis=0)
        v = np.gradient(tgt[m], t[m], axis=0)
        acc = np.linalg.norm(np.gradient(v, t[m], axis=0)[:, :2], axis=1)
        w = round(1.0 / p.dt)
        busy = np.convolve((acc > 1.0).astype(float), np.ones(2 * w + 1), "same") > 0
        every.append(np.sqrt(np.mean(dd ** 2, axis=0)).max())
        if (~busy).any():
            quiet.append(np.sqrt(np.mean(dd[~busy] ** 2, axis=0)).max())
        busy_share.append(busy.mean())
    return float(np.mean(every)), float(np.mean(quiet)), float(np.mean(busy_share))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=3000)
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error("--episodes must be >= 1")
    t0 = time.perf_counter()
    for r_l in (1.5, 2.0):
        for lag in (1.0, 1.5):
            o, f = still_ring(lag, r_l)
            print(f"still ring of r_l {r_l} m, vehicle lag x {lag}: target {o:.2f} m RMS off "
                  f"centre, gap test failing {100 * f:.0f} % of ticks")
    for r_l, told, before in ((1.5, False, True), (1.5, True, True), (2.0, False, True),
                              (1.5, False, False), (2.0, False, False)):
        s, c = row(args.episodes, args.seed, told, r_l, before)
        what = "told the true lag" if told else "the fitted vehicle"
        when = "before the tracker" if before else "with the tracker"
        print(f"flee x lag x 1.5 x 4, {when}, r_l {r_l} m, mission model = {what}: success "
              f"{s:.2f}, capture {c:.1f} s ({args.episodes} episodes from seed {args.seed})")
    for before in (True, False):
        w, q, b = runner_wobble(args.seed, before)
        when = "before the tracker" if before else "with the tracker"
        print(f"straight runner, fitted vehicle x 4, {when}: ring wobble {w:.3f} m, outside "
              f"its turns {q:.3f} m; turning {100 * b:.0f} % of the time (10 episodes from "
              f"seed {args.seed})")
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
