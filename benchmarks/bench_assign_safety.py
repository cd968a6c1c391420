"""Measurements for mission.assign and mission.safety; prints tables.

    .venv/bin/python benchmarks/bench_assign_safety.py [--quick]

Assignment: UAVs uniform in a 20 x 20 x 5 m box, N capture points on a horizontal ring
of radius 1.5 m around a centre uniform in the box; worst and mean UAV-to-point distance
per rule (mean over trials, and the largest worst case), time per call.
Safety filter: time per call and pairs corrected, (a) in closed loop while N vehicles
are driven into one point (lag 0.35 s, 6 m/s^2, commands at 5 m/s aimed at the centre,
so the crowd packs as tight as the filter allows), (b) on synthetic snapshots.
"""

import argparse
import time

import numpy as np

from mission.assign import (
    assignment_cost,
    cyclic_assign_kernel,
    greedy_assign_kernel,
    optimal_assign,
)
from mission.safety import constraint_violations, separation_filter

R_MIN, A_MAX, V_MAX, TAU, DT, MARGIN = 0.3, 6.0, 5.0, 0.35, 0.03, 0.05


def per_call(fn, min_time=0.2):
    """Seconds per call of fn(), median of 5 batches after a warm-up."""
    fn()
    reps = 1
    while True:
        t = time.perf_counter()
        for _ in range(reps):
            fn()
        el = time.perf_counter() - t
        if el > min_time / 5:
            break
        reps *= 4
    runs = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(reps):
            fn()
        runs.append((time.perf_counter() - t) / reps)
    return float(np.median(runs))


def fmt_t(s):
    return f"{s * 1e6:9.1f} us" if s < 1e-3 else f"{s * 1e3:9.2f} ms"


def case(rng, n):
    pos = rng.uniform([0, 0, 0], [20, 20, 5], (n, 3))
    centre = rng.uniform([0, 0, 0], [20, 20, 5])
    th = 2 * np.pi * np.arange(n) / n + rng.uniform(0, 2 * np.pi)
    pts = centre + 1.5 * np.c_[np.cos(th), np.sin(th), np.zeros(n)]
    return pos, centre, pts


def bench_assign(quick):
    print("== capture-point assignment (ring r = 1.5 m, UAVs in 20 x 20 x 5 m) ==")
    print(f"{'N':>4} {'rule':<18} {'worst (mean)':>12} {'worst (max)':>12} "
          f"{'mean dist':>10} {'time/call':>12}")
    rng = np.random.default_rng(2025)
    for n in (4, 16, 64, 256):
        trials = {4: 500, 16: 300, 64: 100, 256: 20}[n] // (5 if quick else 1)
        res = {k: [] for k in ("greedy", "cyclic", "optimal bottleneck", "optimal sum")}
        out = np.empty(n, np.int64)
        for _ in range(trials):
            pos, centre, pts = case(rng, n)
            greedy_assign_kernel(pos, pts, out)
            res["greedy"].append(assignment_cost(pos, pts, out))
            cyclic_assign_kernel(pos, centre, pts, out)
            res["cyclic"].append(assignment_cost(pos, pts, out))
            res["optimal bottleneck"].append(assignment_cost(pos, pts, optimal_assign(pos, pts)))
            res["optimal sum"].append(
                assignment_cost(pos, pts, optimal_assign(pos, pts, "sum")))
        pos, centre, pts = case(rng, n)
        timers = {
            "greedy": lambda a=(pos, pts, out): greedy_assign_kernel(*a),
            "cyclic": lambda a=(pos, centre, pts, out): cyclic_assign_kernel(*a),
            "optimal bottleneck": lambda a=(pos, pts, "bottleneck"): optimal_assign(*a),
            "optimal sum": lambda a=(pos, pts, "sum"): optimal_assign(*a),
        }
        for name, r in res.items():
            r = np.array(r)
            print(f"{n:4d} {name:<18} {r[:, 0].mean():12.2f} {r[:, 0].max():12.2f} "
                  f"{r[:, 1].mean():10.2f} {fmt_t(per_call(timers[name])):>12}")
    print("(greedy, cyclic: njit kernels into a preallocated output; optimal: Python + scipy)")


def closed_loop(n, seconds, rng):
    """Drive n vehicles into one point through the filter; time every filter call."""
    box = 2.0 * n ** (1 / 3)  # start spread in a box that grows with N
    p = rng.uniform(-box, box, (n, 3)) * [1, 1, 0.4]
    for _ in range(100):
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + 9 * np.eye(n)
        bad = np.argwhere(d < 0.5)
        if not bad.size:
            break
        p[bad[:, 0]] += 0.3 * rng.normal(size=(len(bad), 3))
    v = np.zeros((n, 3))
    out = np.empty((n, 3))
    active = np.ones(n, np.bool_)
    times, fixed, resid = [], [], 0
    dmin = np.inf
    h = DT / 3
    for _ in range(int(seconds / DT)):
        w = -p
        cmd = w * (V_MAX / np.maximum(np.linalg.norm(w, axis=1), 1e-9))[:, None]
        t = time.perf_counter()
        k = separation_filter(p, v, cmd, active, R_MIN, A_MAX, V_MAX, TAU, out, DT, MARGIN)
        times.append(time.perf_counter() - t)
        fixed.append(k)
        resid += constraint_violations(p, v, out, active, R_MIN, A_MAX, TAU, 0.1, DT, MARGIN)
        for _ in range(3):
            a = (out - v) / TAU
            an = np.linalg.norm(a, axis=1, keepdims=True)
            a *= np.minimum(1.0, A_MAX / np.maximum(an, 1e-12))
            v += h * a
            p += h * v
        if n <= 64 or len(times) % 10 == 0:
            d = np.linalg.norm(p[:, None] - p[None], axis=2) + 9 * np.eye(n)
            dmin = min(dmin, d.min())
    times = np.array(times[5:])  # after JIT warm-up
    return times, np.array(fixed), resid, dmin


def snapshot(rng, n, box, kind):
    pos = rng.uniform(0, box, (n, 3)) * [1, 1, 0.5]
    if kind == "flow":  # common velocity 5 m/s, 0.3 m/s jitter
        vel = np.array([V_MAX, 0, 0]) + 0.3 * rng.normal(size=(n, 3))
    else:  # random directions at up to 5 m/s: many pairs cannot be saved
        vel = rng.normal(size=(n, 3))
        vel *= rng.uniform(0, V_MAX, (n, 1)) / np.linalg.norm(vel, axis=1, keepdims=True)
    cmd = pos.mean(0) - pos
    cmd *= V_MAX / np.linalg.norm(cmd, axis=1, keepdims=True)
    return pos, vel, cmd


def bench_safety(quick):
    print()
    print(f"== separation filter (r_min {R_MIN} m + margin {MARGIN}, a_max {A_MAX}, "
          f"tau {TAU} s, v_max {V_MAX}) ==")
    print("(a) closed loop, N vehicles commanded at 5 m/s into one point")
    print(f"{'N':>4} {'mean':>11} {'p95':>11} {'max':>11} {'pairs fixed/call':>17} "
          f"{'unmet>0.1':>9} {'min dist':>9}")
    rng = np.random.default_rng(7)
    for n in (4, 16, 64, 256):
        seconds = {4: 6, 16: 6, 64: 6, 256: 6}[n] / (3 if quick else 1)
        t, k, resid, dmin = closed_loop(n, seconds, rng)
        print(f"{n:4d} {fmt_t(t.mean()):>11} {fmt_t(np.percentile(t, 95)):>11} "
              f"{fmt_t(t.max()):>11} {k.mean():17.1f} {resid:9d} {dmin:9.3f}")
    print("(b) snapshots: flow = clustered swarm cruising together, random = random")
    print("    velocities in a dense cluster (many pairs already past saving: worst case)")
    print(f"{'N':>4} {'box m':>6} {'kind':>7} {'time/call':>12} {'fixed':>7} {'unmet':>6}")
    for n, box in ((4, 3.0), (16, 4.0), (64, 6.0), (256, 10.0), (256, 20.0)):
        for kind in ("flow", "random"):
            pos, vel, cmd = snapshot(rng, n, box, kind)
            act = np.ones(n, np.bool_)
            out = np.empty_like(cmd)
            args = (pos, vel, cmd, act, R_MIN, A_MAX, V_MAX, TAU, out, DT, MARGIN)
            tt = per_call(lambda args=args: separation_filter(*args))
            k = separation_filter(*args)
            un = constraint_violations(pos, vel, out, act, R_MIN, A_MAX, TAU, 1e-6, DT, MARGIN)
            print(f"{n:4d} {box:6.0f} {kind:>7} {fmt_t(tt):>12} {k:7d} {un:6d}")
    far = np.random.default_rng(1).uniform(0, 200, (256, 3))
    z = np.zeros((256, 3))
    out = np.empty_like(z)
    act = np.ones(256, np.bool_)
    args = (far, z, z, act, R_MIN, A_MAX, V_MAX, TAU, out, DT, MARGIN)
    tt = per_call(lambda: separation_filter(*args))
    print(f" 256 spread over 200 m, at rest (screen only): {fmt_t(tt)}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer trials")
    a = ap.parse_args()
    bench_assign(a.quick)
    bench_safety(a.quick)
