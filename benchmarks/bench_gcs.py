"""Ground-station loop timing and CPU with simulated vehicles in a separate process.

    .venv/bin/python benchmarks/bench_gcs.py [--n 4 16] [--duration 30] [--quick]
    .venv/bin/python benchmarks/bench_gcs.py --n 32 --duration 60 --flights 5

For each N: N capture + 1 target simulated PX4 vehicles (sitl.SimSwarm) run in a child
process; this process is the ground station alone (MAVSDK links, the 33 Hz loop, the
mission step, the watchdog) flying the whole mission (take-off, `--duration` s of
mission, landing). Prints the loop's period jitter, overruns, telemetry age at control
time and this process's CPU (the goals: 4 + 1 p99 jitter < 3 ms, no overruns, age < 50 ms;
16 + 1 jitter < 5 ms). `--quick`: 4 + 1 vehicles, 5 s of mission (a smoke run). A flight
that fails, or leaves a vehicle off the ground, is reported and the exit code is 1.
`--flights K`: K flights per N, a row each, with the closest pair (2 r_s = 0.3 m), for
issue 15's 32 + 1 (on 2 cores: 7 of 8 captured, closest under 0.3 m in 2 of 8).
`--latency S --loss P`: every vehicle's link delays each datagram S s and drops it with
probability P, each way (sitl.faults.Faults: telemetry older than the ground station can
tell, commands late), as `swarmcap sitl --latency --loss` does.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import resource
import sys
import time
from pathlib import Path

from gcs.cli.run import FlyOptions, fly, sim_layout
from sitl.faults import Faults


@contextlib.contextmanager
def swarm_process(n: int, faults: Faults = Faults()):  # noqa: B008 (frozen)
    """N + 1 simulated vehicles in a process of their own (sitl.swarm.SwarmProcess, as
    `swarmcap sim` runs a large swarm) on free loopback ports; yields the ground
    station's configuration for them."""
    sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
    from conftest_sitl import free_udp_ports

    from sitl.swarm import SwarmProcess

    cfg, specs = sim_layout(n, ports=free_udp_ports(n + 1), faults=faults)
    with SwarmProcess(specs):
        yield cfg


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[4, 16])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--quick", action="store_true", help="4 + 1 vehicles, 5 s of mission")
    ap.add_argument("--flights", type=int, default=1, help="flights per N (default 1)")
    ap.add_argument("--latency", type=float, default=0.0, help="s added to every datagram")
    ap.add_argument("--loss", type=float, default=0.0, help="datagram loss probability")
    a = ap.parse_args()
    faults = Faults(latency=a.latency, loss=a.loss)  # Faults(): none
    if a.quick:
        a.n, a.duration = [4], 5.0
    bad = 0
    print(f"{'vehicles':>9} {'p99 jitter ms':>13} {'max jitter ms':>13} {'overruns':>8} "
          f"{'age p99 ms':>10} {'step p99 ms':>11} {'GCS CPU %':>9} {'captured':>8} "
          f"{'closest m':>9}")
    for n in [n for n in a.n for _ in range(a.flights)]:
        with swarm_process(n, faults) as cfg:
            cpu0, wall0 = _cpu(), time.monotonic()
            s = asyncio.run(fly(cfg, FlyOptions(duration=a.duration), log=None))
            cpu = 100 * (_cpu() - cpu0) / (time.monotonic() - wall0)
        print(f"{n:>6} + 1 {s['loop_p99_jitter_ms']:>13.2f} {s['loop_max_jitter_ms']:>13.2f} "
              f"{s['overruns']:>8} {s['telemetry_age_p99_ms']:>10.1f} {s['compute_p99_ms']:>11.2f} "
              f"{cpu:>9.1f} {str(s['captured']):>8} {s['min_separation_m'] or math.nan:>9.2f}",
              flush=True)
        bad += report_problems(s)
    return 1 if bad else 0


def _cpu() -> float:
    """CPU s of this process and its ended children: the ground station's link processes
    and recorder (joined when the flight closes), not the running vehicles' process."""
    me, kids = (resource.getrusage(w) for w in (resource.RUSAGE_SELF,
                                                resource.RUSAGE_CHILDREN))
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def report_problems(s: dict) -> int:
    """Print what went wrong in a flight's summary (not started, a failure, a vehicle not
    on the ground); the number of problems."""
    problems = [] if s["started"] else ["the mission did not start"]
    if s["failure"]:
        problems.append(f"failure: {s['failure']}")
    problems += [f"{o['name']} {o['state']}: {o['what']}" for o in s["outcomes"]
                 if o["state"] not in ("landed", "disarmed")]
    for p in problems:
        print(f"    {p}", flush=True)
    return len(problems)


if __name__ == "__main__":
    sys.exit(main())
