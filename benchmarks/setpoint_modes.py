"""PX4's setpoint kinds side by side: the vehicle model against PX4 SIH (issue 15 item 2).

    .venv/bin/python benchmarks/setpoint_modes.py [--data DIR]

Flies the circles of the px4-sih-possetpoint flight (R = 1.5 m at 1.5 and 2.5 m/s, and
at 1.5 m/s around a centre moving 1 m/s) through mission.vehicle's fitted model with
each setpoint kind of gcs.analysis.setpoints: position + velocity (`pv`, PX4's onboard
position loop), + acceleration (`pva`), velocity with a ground position loop (`v`),
`v` with the acceleration lead swarmcap's ring sent before its velocity tracker (`v+lead`,
0.7 s), and `v` as the ring flies now (`v+track`: predicted over the delay, the mission's
accel_ff, through mission.tracker with its track_q). Beside each, PX4
SIH's own figures from the flight's analysis.json (EKF, after the first turn; the model
was fitted to the velocity-setpoint sysid flight only, never to this one): fitted radius
and along-track lag.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from gcs.analysis.setpoints import MODES, fly_circle
from mission.methods import UNTRACKED_RING
from mission.params import PipelineParams

CIRCLES = (("circ1.5", 1.5, 0.0, 25.0), ("circ2.5", 2.5, 0.0, 20.0), ("ring", 1.5, 1.0, 20.0))
FLOWN = {"pv": "A", "pva": "B", "v": "C"}  # the flight's segment letter of each kind


def px4_figures(data: Path) -> dict[str, tuple[float, float]]:
    """Segment name -> (fitted radius m, lag s) of PX4 SIH (EKF, after the first turn)."""
    path = data / "analysis.json"
    if not path.exists():
        return {}
    out = {}
    for s in json.loads(path.read_text())["circles"]["ekf"]:
        out[s["seg"]] = (s["circle_fit_after_first_turn"]["radius"],
                         s["after_first_turn"]["lag_mean_s"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    here = Path(__file__).resolve().parent
    ap.add_argument("--data", type=Path,
                    default=here.parent.parent / "shared" / "data" / "px4-sih-possetpoint")
    args = ap.parse_args()
    px4 = px4_figures(args.data)
    if not px4:
        print(f"(no {args.data / 'analysis.json'}: the model's figures only)")
    ring = PipelineParams()
    lead_ff = UNTRACKED_RING["accel_ff"]  # the ring's lead before the velocity tracker
    t0 = time.perf_counter()
    print(f"{'circle':8s} {'kind':7s} {'model radius':>13s} {'lag':>7s} {'PX4 radius':>11s} "
          f"{'lag':>7s}")
    for name, speed, cs, dur in CIRCLES:
        for mode in MODES:
            ff = ring.accel_ff if mode == "v+track" else lead_ff
            r = fly_circle(mode, 1.5, speed, cs, dur, accel_ff=ff)
            seg = f"{FLOWN[mode]}_{name}" if mode in FLOWN else ""
            theirs = px4.get(seg)
            px = f"{theirs[0]:9.2f} m {theirs[1]:5.2f} s" if theirs else f"{'-':>11s} {'-':>7s}"
            print(f"{name:8s} {mode:7s} {r.radius:11.2f} m {r.lag_s:5.2f} s {px}")
    print(f"({time.perf_counter() - t0:.1f} s; v+lead: accel_ff {lead_ff} s; v+track: "
          f"accel_ff {ring.accel_ff} s, track_q {ring.track_q:g})")


if __name__ == "__main__":
    main()
