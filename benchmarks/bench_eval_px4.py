"""The paper's Table 2 on PX4 SITL beside the embedded simulator, on the same seeds.

    PX4_DIR=../shared/px4-sitl .venv/bin/python benchmarks/bench_eval_px4.py \\
        [--episodes 50] [--seed 1] [--hold 3] [--methods swarmcap paper] \\
        [--targets game flee] [--px4-json DIR] [--out benchmarks/results/eval_px4.json]

For each target: `swarmcap eval --backend px4 --json` (one PX4 swarm a Dask worker; the
recordings into --recordings) and `swarmcap eval --json` (the embedded simulator) with
the same methods, episodes, seed and hold, with and without `--ekf-position` (the
positions the mission sees off as PX4 SIH's EKF2 placed them); `--px4-json DIR` reads the PX4 runs'
eval_px4_<target>.json from DIR instead of flying them. Prints, per method and target,
both backends' success, capture time, path per UAV, collisions, closest pair, ring wobble
(PX4: on SIH's truth and on the ground station's view) and target speed, with `*` where
the 95 % intervals do not overlap; writes all of it, with the commit and the machine, to
--out. About 20 s a swarmcap episode and 35 s a paper one on PX4 (a 2-core machine, one
swarm).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SWARMCAP = [sys.executable, "-m", "gcs.cli"]


def _eval(args: list[str]) -> dict:
    out = subprocess.run([*SWARMCAP, "eval", *args, "--json"], cwd=ROOT, check=True,
                         stdout=subprocess.PIPE, text=True).stdout
    return json.loads(out)


def _mean(rows: list[dict], key: str) -> float:
    x = [r[key] for r in rows if r.get(key) is not None and math.isfinite(r[key])]
    return sum(x) / len(x) if x else math.nan


def _apart(a: list[float], b: list[float]) -> bool:
    ok = all(math.isfinite(v) for v in (*a, *b))
    return ok and (a[1] < b[0] or b[1] < a[0])


def _fmt(x: float, digits: int = 2) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def compare(px4: dict, emb: dict, target: str, emb_pos: dict) -> list[dict]:
    rows = []
    for m, s in px4["methods"].items():
        e = emb["methods"][m]
        ep = emb_pos["methods"][m]
        eps = px4["px4"]["episodes"][f"{m} n{px4['pursuers'][0]}"]
        rows.append({
            "method": m, "target": target, "episodes": s["episodes"],
            "px4": s, "embedded": e, "embedded_ekf_position": ep,
            "px4_wobble_gcs_m": _mean([r for r in eps if r["success"]], "ring_wobble_gcs"),
            "px4_episode_wall_s": _mean(eps, "wall_s"),
            "differs": [k for k, ci in (("success", "success_rate_ci95"),
                                        ("capture time", "capture_time_ci95_s"),
                                        ("path per UAV", "path_length_ci95_m"))
                        if _apart(s[ci], e[ci])],
            "differs_ekf_position": [
                k for k, ci in (("success", "success_rate_ci95"),
                                ("capture time", "capture_time_ci95_s"),
                                ("path per UAV", "path_length_ci95_m"))
                if _apart(s[ci], ep[ci])],
        })
    return rows


def table(rows: list[dict]) -> str:
    head = ("| method | target | backend | success (95 % CI) | capture s (95 % CI) | path per "
            "UAV m | collisions | closest m | wobble m | target v mean / max m/s |")
    out = [head, "|" + "---|" * 10]
    for r in rows:
        for name, s in (("PX4 SITL", r["px4"]), ("embedded", r["embedded"]),
                        ("embedded, --ekf-position", r["embedded_ekf_position"])):
            differs = r["differs"] if name == "embedded" else r["differs_ekf_position"]
            mark = lambda k, d=differs, x=name: " *" if k in d and x != "PX4 SITL" else ""  # noqa: E731
            ci = s["capture_time_ci95_s"]
            wob = _fmt(s["ring_wobble_rms_m"], 3)
            if name == "PX4 SITL":
                wob += f" (seen {_fmt(r['px4_wobble_gcs_m'], 3)})"
            out.append(
                f"| {r['method']} | {r['target']} | {name} | {s['success_rate']:.2f} "
                f"[{s['success_rate_ci95'][0]:.2f}, {s['success_rate_ci95'][1]:.2f}]"
                f"{mark('success')} | {_fmt(s['capture_time_mean_s'], 1)} [{_fmt(ci[0], 1)}, "
                f"{_fmt(ci[1], 1)}]{mark('capture time')} | {_fmt(s['path_length_mean_m'], 1)}"
                f"{mark('path per UAV')} | {s['collisions']} | {_fmt(s['min_separation_m'])} "
                f"| {wob} | {_fmt(s['target_speed_mean_mps'])} / "
                f"{_fmt(s['target_speed_max_mps'])} |")
    return "\n".join(out)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--hold", type=float, default=3.0)
    p.add_argument("--methods", nargs="+", default=["swarmcap", "paper"])
    p.add_argument("--targets", nargs="+", default=["game", "flee"])
    p.add_argument("--px4-json", metavar="DIR", help="read eval_px4_<target>.json from DIR")
    p.add_argument("--recordings", metavar="DIR", default="eval-px4-recordings")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "eval_px4.json"))
    args = p.parse_args()
    common = ["--method", *args.methods, "--episodes", str(args.episodes), "--seed",
              str(args.seed), "--hold", f"{args.hold:g}"]
    rows = []
    for target in args.targets:
        t0 = time.monotonic()
        if args.px4_json:
            px4 = json.loads((Path(args.px4_json) / f"eval_px4_{target}.json").read_text())
        else:
            px4 = _eval(["--backend", "px4", *common, "--target", target, "--recordings",
                         str(Path(args.recordings) / target)])
        print(f"{target}: PX4 in {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
        emb = _eval([*common, "--target", target])
        emb_pos = _eval([*common, "--target", target, "--ekf-position"])
        rows += compare(px4, emb, target, emb_pos)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE).stdout.strip()
    result = {"commit": commit, "date": time.strftime("%Y-%m-%d"),
              "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}",
              "episodes": args.episodes, "seed": args.seed, "hold_s": args.hold,
              "rows": rows}
    Path(args.out).write_text(json.dumps(result, indent=1, allow_nan=True) + "\n")
    print(table(rows))
    print(f"\n* the 95 % intervals do not overlap with PX4's; wobble: worst UAV's RMS over the "
          f"{args.hold:g} s hold, PX4 on SIH's truth (seen: on the ground station's view). "
          f"Commit {commit}, {result['machine']}; written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
