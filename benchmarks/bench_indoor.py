"""The indoor lab on real PX4 SITL: 4 + 1 SIH instances without GPS, EKF2 on motion capture
(`swarmcap px4 --indoor`: SIH's true poses as the mocap), flown by `swarmcap fly`.

    PX4_DIR=../shared/px4-sitl .venv/bin/python benchmarks/bench_indoor.py
        [--scenarios game flee ...] [--duration 20] [--json FILE] [--readme README.md]
    .venv/bin/python benchmarks/bench_indoor.py --from FILE.json --readme README.md

Each scenario on a fresh swarm (EKF2_EV_DELAY is read at boot): the game target, the
fleeing one; mocap latency 20 and 50 ms with EKF2_EV_DELAY matched and left at 0; 50 Hz
frames instead of 100; OptiTrack's y-up axes; a capture UAV's body lost 8 s into the
mission for 10 s (PX4 loses its position); the target's body lost for 2 s. Printed per
scenario: captured (when), ring wobble (RMS of each capture UAV's distance to the target
about its mean over the mission's last 10 s, the median UAV), EKF2's position error
against SIH's truth (the capture UAVs' median and worst p95), the closest pair, north in
PX4's frame against SIH's (slope of the estimate's northward steps on the truth's), the
mocap's latency to the send, and for the faults what PX4 did (the vehicle's modes from
the fault on), what the ground station said, and whether every vehicle ended disarmed on
the ground. Exit 1 when a scenario that should capture does not, or a vehicle is left up.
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SWARMCAP = [sys.executable, "-m", "gcs.cli"]

from gcs.analysis.truth import estimate_error, north_check  # noqa: E402
from gcs.log.reader import read_recording  # noqa: E402

SCENARIOS: dict[str, dict] = {
    "game": {},
    "flee": {"target": "flee"},
    "latency-20": {"latency": 0.02},
    "latency-20-no-delay": {"latency": 0.02, "ev_delay": 0.0},
    "latency-50": {"latency": 0.05},
    "latency-50-no-delay": {"latency": 0.05, "ev_delay": 0.0},
    "rate-50": {"rate": 50.0},
    "yup": {"axes": "yup"},
    "capture-lost": {"fault": "1:unseen@0-10", "at": 8.0},
    "capture-lost-for-good": {"fault": "1:unseen@0-600", "at": 8.0},
    "target-lost": {"fault": "5:unseen@0-2", "at": 8.0},
}
N = 4


def _states(path: Path) -> list[dict]:
    out = []
    try:
        for line in path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                pass  # the line being written
    except OSError:
        pass
    return out


def _wait(pred, timeout: float, every: float = 0.25) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(every)
    return bool(pred())


def _airborne(states: Path) -> bool:
    s = _states(states)[-1:]
    return bool(s) and all(v["armed"] and v["mode"] == "OFFBOARD" and v["position_enu"][2] > 0.5
                           for v in s[0]["vehicles"])


def _grounded(states: Path) -> bool:
    s = _states(states)[-1:]
    return bool(s) and all(not v["armed"] and v["position_enu"][2] < 0.3
                           for v in s[0]["vehicles"])


def scenario(name: str, spec: dict, duration: float, work: Path) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    states, cfg, rec = work / "states.jsonl", work / "swarm.toml", work / "flight.mcap"
    harness = [*SWARMCAP, "px4", "--vehicles", str(N + 1), "--fresh", "--indoor",
               "--work", str(work / "px4"), "--config-out", str(cfg), "--states",
               str(states), "--faults-from-stdin",
               "--mocap-rate", str(spec.get("rate", 100.0)),
               "--mocap-latency", str(spec.get("latency", 0.0)),
               "--mocap-axes", spec.get("axes", "zup")]
    if "ev_delay" in spec:
        harness += ["--ev-delay", str(spec["ev_delay"])]
    log = (work / "px4.out").open("w")
    px4 = subprocess.Popen(harness, stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT,
                           text=True, cwd=work)
    row: dict = {"scenario": name, **{k: v for k, v in spec.items() if k != "at"}}
    try:
        if not _wait(lambda: "Ctrl-C stops" in (work / "px4.out").read_text(), 90):
            row["error"] = "PX4 did not start: " + (work / "px4.out").read_text()[-500:]
            return row
        if "target" in spec:
            cfg.write_text(cfg.read_text() + f'\n[mission.target]\nstrategy = "{spec["target"]}"\n')
        out = (work / "fly.json").open("w")
        fly = subprocess.Popen([*SWARMCAP, "fly", str(cfg), "--set-params", "--headless",
                                "--json", "--record", str(rec), "--duration", str(duration)],
                               stdout=out, stderr=(work / "fly.err").open("w"),
                               stdin=subprocess.DEVNULL, cwd=work)
        up = None
        if _wait(lambda: _airborne(states) or fly.poll() is not None, 90) and _airborne(states):
            up = time.time()
            if "fault" in spec:
                time.sleep(spec["at"])
                row["fault_wall"] = time.time()
                px4.stdin.write(spec["fault"] + "\n")
                px4.stdin.flush()
        fly.wait(duration + 150)
        row["grounded"] = _wait(lambda: _grounded(states), 60)
        summary = json.loads((work / "fly.json").read_text() or "null") or {}
        row.update({k: summary.get(k) for k in ("captured", "capture_time_s",
                                                 "min_separation_m", "failure",
                                                 "mocap_latency_p50_ms",
                                                 "mocap_latency_p99_ms")})
        row["outcomes"] = {o["name"]: o["state"] for o in summary.get("outcomes", [])}
        lines = _states(states)
        if up is not None and rec.exists():
            r = read_recording(rec)
            err = estimate_error(r, lines, up, up + duration)
            caps = [err[c] for c in r.captures if c in err]
            row["ekf_error_median_m"] = round(float(sorted(e["median"] for e in caps)
                                                    [len(caps) // 2]), 3) if caps else None
            row["ekf_error_p95_max_m"] = max((e["p95"] for e in caps), default=None)
            row["ekf_vertical_median_m"] = round(float(sorted(e["vertical_median"] for e in caps)
                                                       [len(caps) // 2]), 3) if caps else None
            north = north_check(r, lines, up, up + duration)
            row["north_slope"] = [v["slope"] for v in north.values()]
            row["north_turn_deg"] = [v["turn_deg"] for v in north.values()]
            row["north_correlation_min"] = min((v["correlation"] for v in north.values()),
                                               default=None)
            row["wobble_m"] = _wobble(r, up + duration - 10.0, up + duration - 0.5)
        if up is not None:
            row["up_wall"] = up
        if "fault" in spec and "fault_wall" in row:
            sid = int(spec["fault"].split(":")[0])
            modes = []  # until the mission's end (then the landing of all)
            for s in lines:
                if row["fault_wall"] <= s["wall"] < up + duration - 2.0:
                    m = s["vehicles"][sid - 1]["mode"]
                    if not modes or modes[-1] != m:
                        modes.append(m)
            row["px4_modes_after_fault"] = modes
            who = "target" if sid == N + 1 else f"c{sid}"
            row["gcs_said"] = [e for e in summary.get("events", [])
                               if who in e and "set-params" not in e and "phase" not in e
                               and float(e.split()[0]) > 10.0][:8]
        return row
    finally:
        px4.send_signal(signal.SIGTERM)
        try:
            px4.wait(60)
        except subprocess.TimeoutExpired:
            px4.kill()
        log.close()


def _wobble(r, t0: float, t1: float) -> float | None:
    import numpy as np

    wall = r.wall * 1e-9
    k = (wall >= t0) & (wall <= t1)
    if k.sum() < 10:
        return None
    w = []
    for i in range(len(r.captures)):
        d = np.linalg.norm(r.position[k, i] - r.position[k, -1], axis=1)
        d = d[np.isfinite(d)]
        if len(d) > 10:
            w.append(float(np.sqrt(np.mean((d - d.mean()) ** 2))))
    return round(float(np.median(w)), 3) if w else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", nargs="+", choices=list(SCENARIOS), default=list(SCENARIOS))
    ap.add_argument("--duration", type=float, default=20.0, help="s of mission per flight")
    ap.add_argument("--json", metavar="FILE", default=None, help="also write the rows here")
    ap.add_argument("--keep", metavar="DIR", default=None, help="keep each flight's folder")
    ap.add_argument("--readme", metavar="README.md", default=None,
                    help="write the table between its indoor-results markers")
    ap.add_argument("--from", dest="source", metavar="FILE.json", default=None,
                    help="no flights: the table of an earlier run's --json")
    args = ap.parse_args()
    if args.source:
        saved = json.loads(Path(args.source).read_text())
        text = table(saved["rows"], saved["meta"])
        print(text)
        if args.readme:
            write_readme(Path(args.readme), text)
        return 0
    meta = _meta()
    if not os.environ.get("PX4_DIR"):
        print("PX4_DIR is not set: point it at a PX4 SITL build", file=sys.stderr)
        return 2
    rows, bad = [], False
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench-indoor-"))
    for name in args.scenarios:
        row = scenario(name, SCENARIOS[name], args.duration, base / name)
        rows.append(row)
        print(json.dumps(row), flush=True)
        should_capture = not name.startswith("capture-lost")
        if (should_capture and not row.get("captured")) or not row.get("grounded"):
            bad = True
    print()
    print(table(rows, meta))
    if args.json:
        Path(args.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    if args.readme:
        write_readme(Path(args.readme), table(rows, meta))
    return 1 if bad else 0


def _meta() -> dict:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True, cwd=ROOT).stdout.strip()
    return {"date": time.strftime("%Y-%m-%d"), "commit": commit or "?",
            "machine": f"{os.cpu_count()} cores, {os.uname().machine}",
            "px4": "PX4 SITL (SIH) from $PX4_DIR"}


def table(rows: list[dict], meta: dict) -> str:
    """The Markdown the README shows: one row per scenario, then what the faults did."""
    out = [f"Made by `benchmarks/bench_indoor.py --json benchmarks/results/indoor.json "
           f"--readme README.md` ({meta['date']}, commit {meta['commit']}, {meta['machine']}, "
           f"{meta['px4']}); 4 + 1, 20 s of mission; a lost body's vehicle dead-reckons, so its "
           "estimate's p95 is meters:",
           "",
           "| scenario | captured | ring wobble | EKF2 error median / p95 (worst UAV) | "
           "EKF2 height error | closest pair | north slope | mocap to send p50 | ended |",
           "|---|---|---|---|---|---|---|---|---|"]

    def m(x, unit="m", digits=3):
        return "-" if x is None else f"{x:.{digits}f} {unit}"

    for r in rows:
        cap = f"{r['capture_time_s']:.1f} s" if r.get("captured") else "no"
        slope = r.get("north_slope") or []
        north = f"{min(slope):.2f}-{max(slope):.2f}" if slope else "-"
        out.append(f"| {r['scenario']} | {cap} | {m(r.get('wobble_m'))} | "
                   f"{m(r.get('ekf_error_median_m'))} / {m(r.get('ekf_error_p95_max_m'))} | "
                   f"{m(r.get('ekf_vertical_median_m'))} | {m(r.get('min_separation_m'), digits=2)}"
                   f" | {north} | {m(r.get('mocap_latency_p50_ms'), 'ms', 1)} | "
                   f"{'all on the ground' if r.get('grounded') else 'NOT on the ground'} |")
    for r in rows:
        if "px4_modes_after_fault" in r:
            said = "; ".join(e.split(" ", 1)[1] for e in r.get("gcs_said", [])[:6])
            out += ["", f"- **{r['scenario']}** (`{r['fault']}` 8 s into the mission): PX4's "
                    f"modes until the mission's end {' -> '.join(r['px4_modes_after_fault'])};"
                    f" the ground station: {said}"]
    return "\n".join(out) + "\n"


def write_readme(path: Path, text: str) -> None:
    s = path.read_text()
    a = s.index(README_START) + len(README_START)
    b = s.index(README_END)
    path.write_text(s[:a] + "\n" + text + s[b:])


README_START, README_END = "<!-- indoor results -->", "<!-- end of the indoor results -->"


if __name__ == "__main__":
    sys.exit(main())
