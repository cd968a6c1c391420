"""Simulator throughput: simulated seconds per wall second on one core, per method and N.

    .venv/bin/python benchmarks/bench_sim.py [--episodes 50] [--n 4 16] [--method swarmcap paper]

Runs whole episodes (the paper's scenario, game-playing target) in this process after a
warm-up episode (JIT), and prints the rate; the issue's goal is >= 1000 at N = 4.
"""

from __future__ import annotations

import argparse
import time

from mission.methods import variant_params
from mission.sim import run_episode


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--n", type=int, nargs="+", default=[4, 16])
    ap.add_argument("--method", nargs="+", default=["swarmcap", "paper"])
    a = ap.parse_args()
    head = ("method", "N", "episodes", "sim s", "wall s", "sim s/wall s")
    print("{:<12} {:>4} {:>8} {:>8} {:>7} {:>12}".format(*head))
    for m in a.method:
        p = variant_params(m)
        for n in a.n:
            run_episode(p, n, 0)
            t0 = time.perf_counter()
            sim = sum(run_episode(p, n, s).duration for s in range(1, a.episodes + 1))
            wall = time.perf_counter() - t0
            print(f"{m:<12} {n:>4} {a.episodes:>8} {sim:>8.0f} {wall:>7.2f} {sim / wall:>12.0f}",
                  flush=True)


if __name__ == "__main__":
    main()
