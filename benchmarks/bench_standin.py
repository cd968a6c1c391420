"""The stand-in held to PX4: one scenario (4 + 1, the harness's start places, the game
target, `--set-params`, recording on) flown K times on fresh real PX4 SITL swarms and K
times on our simulated vehicles (`swarmcap sitl`), the figures side by side
(gcs.analysis.standin): capture time, ring wobble, closest pair, telemetry age p99 and the
fitted vehicle's step response. PX4 against itself (its spread over flights) is what the
tolerances the PX4 tier holds the stand-in to (`sitl_tolerances`) are judged by.

    PX4_DIR=../shared/px4-sitl .venv/bin/python benchmarks/bench_standin.py [--flights 3]
        [--duration 20] [--target game] [--json]

Exit code 1 when a simulated flight's mean is outside the tolerance of PX4's mean.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_px4 import flight as px4_flight  # noqa: E402

from gcs.analysis.standin import FIGURES, flight_figures, sitl_tolerances  # noqa: E402

SWARMCAP = [sys.executable, "-m", "gcs.cli"]


def sim_flight(n: int, duration: float, work: Path, target: str) -> None:
    cfg = work / "swarm.toml"
    sitl = subprocess.Popen([*SWARMCAP, "sitl", "--vehicles", str(n + 1), "--config-out",
                             str(cfg)], stdout=(work / "sitl.log").open("w"),
                            stderr=subprocess.STDOUT, cwd=work)
    try:
        deadline = time.monotonic() + 60
        while not cfg.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        if target != "game":
            cfg.write_text(cfg.read_text() + f'\n[mission.target]\nstrategy = "{target}"\n')
        subprocess.run([*SWARMCAP, "fly", str(cfg), "--set-params", "--headless", "--json",
                        "--duration", str(duration), "--record", str(work / "flight.mcap")],
                       capture_output=True, text=True, timeout=duration + 180, cwd=work,
                       check=True)
    finally:
        sitl.send_signal(signal.SIGINT)
        sitl.wait(30)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--flights", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--target", default="game", choices=["game", "flee"])
    ap.add_argument("--px4-dir", default=os.environ.get("PX4_DIR"))
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--keep", metavar="DIR", default=None,
                    help="keep each flight's folder (recording, PX4 logs) under DIR")
    a = ap.parse_args()
    if not a.px4_dir:
        print("bench_standin: set PX4_DIR (or --px4-dir) to a PX4 SITL build",
              file=sys.stderr)
        return 2
    rows: dict[str, list[dict]] = {"px4": [], "sim": []}
    for k in range(a.flights):
        for kind in ("px4", "sim"):
            with tempfile.TemporaryDirectory(prefix=f"standin-{kind}-") as d:
                work = Path(a.keep) / f"{kind}-{k + 1}" if a.keep else Path(d)
                work.mkdir(parents=True, exist_ok=True)
                if kind == "px4":
                    px4_flight(4, a.duration, work, None, a.target, a.px4_dir)
                else:
                    sim_flight(4, a.duration, work, a.target)
                fig = flight_figures(work / "flight.mcap")
            rows[kind].append(fig)
            if not a.json:
                print(f"{kind} flight {k + 1}: " + ", ".join(f"{f} {fig[f]:.3g}"
                                                             for f in FIGURES), flush=True)
    tol = sitl_tolerances()
    table, bad = [], 0
    for f in FIGURES:
        p = np.array([r[f] for r in rows["px4"]], float)
        s = np.array([r[f] for r in rows["sim"]], float)
        pm, sm = float(np.nanmean(p)), float(np.nanmean(s))
        ok = abs(pm - sm) <= tol[f].allowed(pm)
        bad += not ok
        table.append({"figure": f, "px4_mean": pm, "px4_min": float(np.nanmin(p)),
                      "px4_max": float(np.nanmax(p)), "sim_mean": sm,
                      "sim_min": float(np.nanmin(s)), "sim_max": float(np.nanmax(s)),
                      "allowed": tol[f].allowed(pm), "ok": bool(ok), "why": tol[f].why})
    if a.json:
        print(json.dumps({"flights": rows, "table": table}, indent=1))
    else:
        print(f"\n{'figure':<22} {'PX4 mean [min, max]':>26} {'simulated mean [min, max]':>28}"
              f" {'allowed':>8}  ok")
        for r in table:
            print(f"{r['figure']:<22} {r['px4_mean']:>9.3f} [{r['px4_min']:.3f}, "
                  f"{r['px4_max']:.3f}] {r['sim_mean']:>11.3f} [{r['sim_min']:.3f}, "
                  f"{r['sim_max']:.3f}] {r['allowed']:>8.3f}  {'yes' if r['ok'] else 'NO'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
