"""The ground station on real PX4 SITL swarms: N + 1 SIH instances, one flight each, with
recording on (the default), as a user flies them.

    PX4_DIR=../shared/px4-sitl .venv/bin/python benchmarks/bench_px4.py [--n 4 8 12]
        [--duration 40] [--flights 1] [--speed-factor F] [--target flee] [--json]

For each N: `swarmcap px4 --vehicles N+1 --fresh` in a temporary folder, then `swarmcap fly
--set-params --headless --json --duration D`; prints, per flight: captured (and when),
the loop's p99 period jitter, overruns, telemetry age p99, the closest pair, the ground
station's CPU (the fly process, its link processes and its recorder, per vehicle, over the
mission's middle 20 s), PX4's CPU, MAVSDK's dropped callbacks (its "Dropping subscription
callbacks" count) and the holds (watchdog, starved loop, vehicles held for late
telemetry). Goals (issue 27): 8 + 1 and 12 + 1 capture with jitter p99 < 5 ms, telemetry
age p99 < 60 ms, no pair under 0.5 m, no drops. A flight that fails, or leaves a vehicle
off the ground, is reported and the exit code is 1.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SWARMCAP = [sys.executable, "-m", "gcs.cli"]


def _cpu_ticks(pid: int) -> int:
    try:
        stat = open(f"/proc/{pid}/stat").read()
    except OSError:
        return 0
    f = stat[stat.rindex(")") + 2:].split()
    return int(f[11]) + int(f[12])


def _tree(pid: int) -> list[int]:
    """pid and its children (the link processes, the recorder)."""
    out = [pid]
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                stat = open(f"/proc/{p}/stat").read()
                if int(stat[stat.rindex(")") + 2:].split()[1]) == pid:
                    out.append(int(p))
            except (OSError, ValueError):
                continue
    return out


def _px4_pids() -> list[int]:
    out = []
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                if "(px4)" in open(f"/proc/{p}/stat").read():
                    out.append(int(p))
            except OSError:
                continue
    return out


def _measure(pid: int, start: float, span: float, out: dict) -> None:
    """CPU (% of a core) of the ground station's process tree and of PX4, from `start`
    s for `span` s."""
    time.sleep(start)
    tree, px4 = _tree(pid), _px4_pids()
    g0, p0, t0 = (sum(map(_cpu_ticks, tree)), sum(map(_cpu_ticks, px4)), time.monotonic())
    time.sleep(span)
    g1, p1, t1 = (sum(map(_cpu_ticks, tree)), sum(map(_cpu_ticks, px4)), time.monotonic())
    hz = os.sysconf("SC_CLK_TCK")
    out["gcs_cpu"] = 100 * (g1 - g0) / hz / (t1 - t0)
    out["px4_cpu"] = 100 * (p1 - p0) / hz / (t1 - t0)


def _closest(path: Path) -> str:
    """When the closest pair of the recording came closest: mission time and mode."""
    import numpy as np

    from gcs.log.reader import read_recording

    try:
        r = read_recording(path)
    except Exception as e:  # noqa: BLE001 (a figure of the table, not the table)
        return f"unread: {e}"
    if not len(r.t):
        return ""
    p = r.position
    i, j = np.triu_indices(p.shape[1], 1)
    d = np.linalg.norm(p[:, i] - p[:, j], axis=2)
    k, q = np.unravel_index(np.nanargmin(d), d.shape)
    return (f"{d[k, q]:.2f} m, {r.names[i[q]]}-{r.names[j[q]]} at t {r.t[k]:.1f} s "
            f"({r.mode[k]})")


def flight(n: int, duration: float, work: Path, speed: float | None, target: str,
           px4_dir: str) -> dict:
    cfg = work / "swarm.toml"
    px4 = subprocess.Popen(
        [*SWARMCAP, "px4", "--vehicles", str(n + 1), "--fresh", "--work", str(work / "px4"),
         "--config-out", str(cfg), "--px4-dir", px4_dir]
        + (["--speed-factor", str(speed)] if speed else []),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=work)
    try:
        for line in px4.stdout:  # the instances are up and quieted
            if "Ctrl-C stops" in line:
                break
        else:
            raise RuntimeError("swarmcap px4 did not start")
        if target != "game":
            cfg.write_text(cfg.read_text() + f'\n[mission.target]\nstrategy = "{target}"\n')
        err = work / "fly.err"
        t0 = time.monotonic()
        fly = subprocess.Popen(
            [*SWARMCAP, "fly", str(cfg), "--set-params", "--headless", "--json",
             "--duration", str(duration), "--record", str(work / "flight.mcap")],
            stdout=subprocess.PIPE, stderr=err.open("w"), text=True, cwd=work)
        cpu: dict = {}
        # the mission starts ~10 s in (pre-flight, take-off); its middle 20 s
        meter = threading.Thread(target=_measure, args=(fly.pid, 10 + max(0.0, duration / 2
                                                                          - 10), 20.0, cpu))
        meter.start()
        out, _ = fly.communicate(timeout=duration + 300)
        meter.join()
        summary = json.loads(out)
        summary["wall_s"] = time.monotonic() - t0
        drops = [int(x) for x in re.findall(r"Dropping subscription callbacks \((\d+)",
                                            err.read_text())]
        summary["mavsdk_drops"] = max(drops, default=0)
        summary.update(cpu)
        summary["n"] = n
        summary["_closest_when"] = _closest(work / "flight.mcap")
        return summary
    finally:
        px4.send_signal(signal.SIGINT)
        try:
            px4.wait(30)
        except subprocess.TimeoutExpired:
            px4.kill()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[4, 8, 12])
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--flights", type=int, default=1)
    ap.add_argument("--speed-factor", type=float, default=None)
    ap.add_argument("--target", default="game", choices=["game", "flee", "straight"])
    ap.add_argument("--px4-dir", default=os.environ.get("PX4_DIR"))
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--keep", metavar="DIR", default=None,
                    help="keep each flight's folder (recording, PX4 logs) under DIR")
    a = ap.parse_args()
    if not a.px4_dir:
        print("bench_px4: set PX4_DIR (or --px4-dir) to a PX4 SITL build", file=sys.stderr)
        return 2
    rows, bad = [], 0
    head = (f"{'vehicles':>9} {'captured s':>10} {'p99 jitter ms':>13} {'overruns':>8} "
            f"{'age p99 ms':>10} {'closest m':>9} {'GCS %/veh':>9} {'GCS %':>6} "
            f"{'PX4 %':>6} {'drops':>5} {'holds w/s/b':>11}")
    if not a.json:
        print(head, flush=True)
    for k, n in enumerate([n for n in a.n for _ in range(a.flights)]):
        if a.keep:
            d = Path(a.keep) / f"flight-{k}-{n}+1"
            d.mkdir(parents=True, exist_ok=True)
            s = flight(n, a.duration, d, a.speed_factor, a.target, a.px4_dir)
        else:
            with tempfile.TemporaryDirectory(prefix="bench-px4-") as d:
                s = flight(n, a.duration, Path(d), a.speed_factor, a.target, a.px4_dir)
        s["closest_when"] = s.pop("_closest_when", "")
        rows.append(s)
        if s.get("loop_p99_jitter_ms") is None:  # did not fly: say why
            print(f"{n:>6} + 1 did not fly: {s.get('failure') or s.get('error')}", flush=True)
            bad += 1
            continue
        cap = f"{s['capture_time_s']:.1f}" if s["captured"] else "no"
        if not a.json:
            print(f"{n:>6} + 1 {cap:>10} {s['loop_p99_jitter_ms']:>13.2f} {s['overruns']:>8} "
                  f"{s['telemetry_age_p99_ms']:>10.1f} {s['min_separation_m'] or 0:>9.2f} "
                  f"{s.get('gcs_cpu', 0) / (n + 1):>9.2f} {s.get('gcs_cpu', 0):>6.1f} "
                  f"{s.get('px4_cpu', 0):>6.1f} {s['mavsdk_drops']:>5} "
                  f"{s['watchdog_holds']}/{s['starved_holds']}/{s['blind_holds']:>7}",
                  flush=True)
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from bench_gcs import report_problems

        if not a.json:
            print(f"           closest: {s['closest_when']}", flush=True)
        bad += report_problems(s)
    if a.json:
        keep = ("n", "captured", "capture_time_s", "loop_p99_jitter_ms", "overruns",
                "telemetry_age_p99_ms", "min_separation_m", "gcs_cpu", "px4_cpu",
                "mavsdk_drops", "watchdog_holds", "starved_holds", "blind_holds",
                "recording_bytes", "wall_s", "closest_when")
        print(json.dumps([{k: r.get(k) for k in keep} for r in rows], indent=1))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
