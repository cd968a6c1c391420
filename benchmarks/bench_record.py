"""What recording costs: the control tick's time with and without it, and the file size.

    .venv/bin/python benchmarks/bench_record.py [--n 4] [--duration 60]
    .venv/bin/python benchmarks/bench_record.py --rewrite FILE.mcap

Two flights of N capture + 1 target simulated vehicles (in a child process, as in
bench_gcs.py), one recorded and one not, in one run. Prints the tick's compute time
(median, p99) for both, the recorder's own share of the tick (its `on_tick` queues the
tick's record), and the bytes per tick, extrapolated to a 10-minute flight at the
mission's rate (goals: under 5 % of a tick; under 50 MB for 10 minutes of 5 vehicles). A
flight that fails, or leaves a vehicle off the ground, is reported and the exit code is 1.

--rewrite: the recorder thread's own cost per tick, every tick of a `swarmcap sim --record`
flight written again as fast as it goes. It runs beside the control loop but holds the GIL
the loop and MAVSDK's callbacks need (32 + 1: 16.8 ms a tick before its rewrite, 5.2 after).
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from bench_gcs import report_problems, swarm_process  # noqa: E402

from gcs.cli.run import FlyOptions, fly  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rewrite", metavar="FILE.mcap", default=None)
    a = ap.parse_args()
    if a.rewrite:
        return rewrite(a.rewrite)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, record in (("not recorded", None), ("recorded", Path(tmp) / "b.mcap")):
            with swarm_process(a.n) as cfg:
                out[label] = asyncio.run(fly(cfg, FlyOptions(duration=a.duration,
                                                             record=record), log=None))
    period_ms = 1e3 * cfg.mission.dt
    print(f"{a.n} + 1 vehicles, {a.duration:g} s of mission each")
    bad = 0
    for label, s in out.items():
        print(f"  {label:<13} tick compute median {s['compute_median_ms']:.3f} ms, "
              f"p99 {s['compute_p99_ms']:.3f} ms; loop p99 jitter "
              f"{s['loop_p99_jitter_ms']:.2f} ms, overruns {s['overruns']}")
        bad += report_problems(s)
    r = out["recorded"]
    base = out["not recorded"]["compute_median_ms"]
    cost = r["recording_tick_cost_p50_ms"]
    print(f"  recorder in the tick: median {cost * 1e3:.0f} us, p99 "
          f"{r['recording_tick_cost_p99_ms'] * 1e3:.0f} us = {100 * cost / base:.1f} % of the "
          f"tick's median compute, {100 * cost / period_ms:.2f} % of the {period_ms:.0f} ms "
          f"period")
    per_tick = r["recording_bytes"] / r["ticks"]
    ten = per_tick * 600 / cfg.mission.dt
    print(f"  file: {r['recording_bytes'] / 1e6:.2f} MB for {r['ticks']} ticks = "
          f"{per_tick / 1e3:.2f} kB per tick -> {ten / 1e6:.1f} MB for 10 minutes")
    return 1 if bad else 0


def rewrite(path: str) -> int:
    import time

    from gcs.cli.run import sim_layout
    from gcs.log.reader import read_recording
    from gcs.log.recorder import Recorder
    from gcs.log.replay import Replay

    rec = read_recording(path)
    rp = Replay(rec)
    ticks = [rp._record(i) for i in range(len(rec.t))]
    n = len(rec.captures)
    cfg, _ = sim_layout(n, ports=list(range(1, n + 2)))  # the sim's names: c1.., target
    with tempfile.TemporaryDirectory() as d:
        w = Recorder(Path(d) / "again.mcap", cfg, log=None)
        t0 = time.perf_counter()
        for r in ticks:  # the recorder's thread writes them as fast as it can
            w.on_tick(r)
        w.close()
        wall = time.perf_counter() - t0
    per = 1e3 * wall / len(ticks)
    print(f"{n} + 1 vehicles, {len(ticks)} ticks: {per:.2f} ms of writing per tick "
          f"({100 * per / (1e3 * rec.dt):.0f} % of a {1e3 * rec.dt:.0f} ms tick)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
