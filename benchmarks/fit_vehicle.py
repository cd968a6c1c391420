"""Fit the vehicle model (mission.vehicle) to PX4 SIH and compare it with the old one.

    .venv/bin/python benchmarks/fit_vehicle.py [--sysid DIR] [--flights DIR] [--quick]

Data (../shared/data): px4-sih-sysid (one PX4 SIH vehicle in offboard velocity mode:
steps, chirps, PRBS, circle; commands at their estimated PX4-clock send time, EKF
telemetry at its sample time) and px4-sih-flights (capture flights recorded by
`swarmcap fly`, commands and telemetry every tick). Prints, each reproducible from the
data alone:

1. the fit: the horizontal constants (drag_h, att_p, att_tau, delay_h) on the 16
   horizontal sysid windows, the vertical ones (ki_v, lag_v, delay_v) on the two
   vertical steps, both from PX4-nominal starting values, and a_h_max on the swarmcap
   capture flight (3 s windows after 3 s warm-up; the sysid flight never reaches it),
   beside mission.vehicle's defaults;
2. per sysid segment, the RMS velocity error of each model replaying the recorded
   commands open loop (each segment from steady flight at its recorded velocity, the
   commands of the second before it in the delay line): the old model
   (benchmarks/vehicle_v1.py) against the new one;
3. the capture flights in 3 s windows every 1.5 s, replayed from the recorded state
   (steady start; and after a 3 s warm-up), horizontal / vertical RMS;
4. the chirps' gain and phase against the held command, measured and both models;
5. the ring wobble the model gives the method as it was flown (`swarmcap-recorded`) in
   the embedded simulator, beside PX4's recorded one, and the current method's.
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import vehicle_v1 as v1

from gcs.analysis.fit import recording_windows
from gcs.log.metrics import ring_wobble
from gcs.log.reader import read_recording
from mission.vehicle import VehicleParams
from mission.vehicle_fit import Window, fit_group, replay_window

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
TICK = 0.03
# The sysid chirps: exponential sweep F0 -> F1 Hz over T_SWEEP s, amplitude AMP m/s.
F0, F1, T_SWEEP, AMP = 0.1, 2.0, 40.0, 1.5
FREQS = (0.2, 0.5, 1.0, 1.5)
# Sysid segment groups: members and the axes scored (0 east, 1 north, 2 up).
GROUPS = {
    "steps n": ([f"step_n{s}{a}" for a in (1, 2, 3) for s in "+-"], (1,)),
    "steps e": ([f"step_e{s}{a}" for a in (1, 2, 3) for s in "+-"], (0,)),
    "steps d": (["step_d-1", "step_d+1"], (2,)),
    "chirp_n": (["chirp_n"], (1,)),
    "chirp_e": (["chirp_e"], (0,)),
    "prbs_ne": (["prbs_ne"], (0, 1)),
    "circle": (["circle"], (0, 1)),
    "returns (not fitted)": ([f"ret{i}" for i in range(1, 13)], (0, 1, 2)),
}
TAILS = {"chirp_n": "chirp_n_tail", "chirp_e": "chirp_e_tail", "prbs_ne": "prbs_tail",
         "circle": "circle_stop"}
FLIGHTS = ("swarmcap-game", "paper-game", "swarmcap-flee", "sim-swarmcap-game")
PX4_NOMINAL = dict(drag_h=1.0, att_p=4.0, att_tau=0.07, delay_h=0.05, a_h_max=9.80665,
                   ki_v=2.0, lag_v=0.05, delay_v=0.03)


def rms(x) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if len(x) else math.nan


# ---------------------------------------------------------------- the sysid flight


def _col(rows, name):
    return np.array([float(r[name]) if r[name] != "" else np.nan for r in rows])


def load_sysid(folder: Path):
    """(t_cmd, cmd, segment per tick, t_sample, vel) on the PX4 clock, ENU."""
    with open(folder / "ticks.csv") as f:
        tk = list(csv.DictReader(f))
    with open(folder / "samples.csv") as f:
        sm = list(csv.DictReader(f))
    t_cmd = _col(tk, "px4_cmd_est_us") * 1e-6
    cmd = np.column_stack([_col(tk, "cmd_ve"), _col(tk, "cmd_vn"), -_col(tk, "cmd_vd")])
    ts = _col(sm, "px4_sample_us") * 1e-6
    vel = np.column_stack([_col(sm, "ve"), _col(sm, "vn"), -_col(sm, "vd")])
    ok = np.isfinite(ts)
    ts, vel = ts[ok], vel[ok]
    o = np.argsort(ts, kind="stable")
    ts, vel = ts[o], vel[o]
    keep = np.concatenate([[True], np.diff(ts) > 0])  # one EKF state seen twice
    return t_cmd, cmd, [r["seg"] for r in tk], ts[keep], vel[keep]


def sysid_segments(t_cmd, seg):
    """{segment: (t0, t1)}: the steps (with their zero phase), the excitations joined
    with the zero phase after them, and the P-controlled returns with their settle."""
    runs = []
    for i, s in enumerate(seg):
        if not runs or runs[-1][0] != s:
            runs.append([s, i, i])
        runs[-1][2] = i
    spans = []
    for j, (s, i0, i1) in enumerate(runs):
        t1 = t_cmd[runs[j + 1][1]] if j + 1 < len(runs) else t_cmd[i1] + TICK
        spans.append((s, float(t_cmd[i0]), float(t1)))
    out = {}
    for j, (s, t0, t1) in enumerate(spans):
        if s.startswith("step_") or s in TAILS:
            if s in TAILS:
                t1 = spans[j + 1][2]
            out[s] = (t0, t1)
        elif s == "ret" and t1 - t0 > 1.0:
            if j + 1 < len(spans) and spans[j + 1][0] == "settle":
                t1 = spans[j + 1][2]
            out[f"ret{sum(k.startswith('ret') for k in out) + 1}"] = (t0, t1)
    return out


def sysid_windows(data, names, axes, score_start=False):
    """One window per segment: from steady flight at the velocity interpolated at the
    segment's start (not scored unless score_start), the commands of the second before
    it in the delay line."""
    t_cmd, cmd, seg, ts, vel = data
    spans = sysid_segments(t_cmd, seg)
    out = []
    for n in names:
        t0, t1 = spans[n]
        ic = (t_cmd >= t0 - 1.0) & (t_cmd < t1)
        isel = (ts >= t0) & (ts <= t1)
        v0 = np.array([np.interp(t0, ts, vel[:, k]) for k in range(3)])
        tt = np.concatenate([[t0], ts[isel]])
        vv = np.vstack([v0, vel[isel]])
        out.append(Window(t_cmd[ic], cmd[ic], tt, vv, axes, n, 0 if score_start else 1))
    return out


def window_rms(windows, predict) -> float:
    errs = [(predict(w) - w.vel[w.n_warm:])[:, list(w.axes)].ravel() for w in windows]
    return rms(np.concatenate(errs))


# ------------------------------------------------------------------------ the chirps


def _sweep_phase(tseg):
    k = F1 / F0
    return 2 * np.pi * F0 * T_SWEEP / np.log(k) * (k ** (tseg / T_SWEEP) - 1.0)


def chirp_response(t_tick, ts, y, freqs):
    """Gain and phase (deg, unwrapped over a dense grid) of y(ts) against the sweep
    AMP sin(phase) at the chirp's ticks t_tick, by a local sine fit at the sweep's phase."""
    jt = np.arange(len(t_tick)) * TICK
    phi_t = _sweep_phase(jt)
    allf = np.unique(np.concatenate([np.geomspace(0.12, 1.9, 200), freqs]))
    gains, phases = [], []
    for f in allf:
        tf = T_SWEEP * np.log(f / F0) / np.log(F1 / F0)
        lo, hi = np.interp([tf - 1 / f, tf + 1 / f], jt, t_tick)
        sel = (ts >= lo) & (ts <= hi)
        tt = ts[sel]
        ph = np.interp(tt, t_tick, phi_t)
        tm = np.interp(tf, jt, t_tick)
        a = np.column_stack([np.cos(ph), np.sin(ph), np.ones_like(tt), tt - tm])
        coef, *_ = np.linalg.lstsq(a, y[sel], rcond=None)
        gains.append(np.hypot(coef[0], coef[1]) / AMP)
        phases.append(np.arctan2(coef[0], coef[1]))
    phases = np.degrees(np.unwrap(np.array(phases)))
    while phases[0] > 0:
        phases -= 360
    while phases[0] < -180:
        phases += 360
    pick = [int(np.argmin(np.abs(allf - f))) for f in freqs]
    return np.array(gains)[pick], phases[pick]


def bode_table(data, models):
    t_cmd, cmd, seg, ts, vel = data
    rows = []
    for name, ax in (("chirp_n", 1), ("chirp_e", 0)):
        w = sysid_windows(data, [name], (ax,), score_start=True)[0]
        tt = t_cmd[[i for i, s in enumerate(seg) if s == name]]
        idx = np.clip(np.searchsorted(w.t_cmd, w.t_out, "right") - 1, 0, None)
        g0, p0 = chirp_response(tt, w.t_out, w.cmd[idx, ax], FREQS)
        series = {"measured": w.vel[:, ax]}
        series.update({m: f(w)[:, ax] for m, f in models.items()})
        res = {}
        for m, y in series.items():
            g, p = chirp_response(tt, w.t_out, y, FREQS)
            res[m] = (g / g0, p - p0)
        rows.append((name, res))
    return rows


# ----------------------------------------------------------------------- main


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sysid", type=Path, default=DATA / "px4-sih-sysid")
    ap.add_argument("--flights", type=Path, default=DATA / "px4-sih-flights")
    ap.add_argument("--quick", action="store_true",
                    help="skip the refit (score the module's defaults only)")
    args = ap.parse_args()
    t_start = time.time()
    data = load_sysid(args.sysid)
    new = VehicleParams()
    old = v1.VehicleParamsV1()
    h_names = GROUPS["steps n"][0] + GROUPS["steps e"][0] + ["chirp_n", "chirp_e", "prbs_ne",
                                                            "circle"]
    h_axes = {n: ax for g in GROUPS.values() for n in g[0] for ax in [g[1]]}

    # 1. The fit.
    if not args.quick:
        print("1. fit (from PX4-nominal values; module defaults beside)")
        wh = [w for n in h_names for w in sysid_windows(data, [n], h_axes[n])]
        wv = sysid_windows(data, GROUPS["steps d"][0], (2,))
        start = replace(new, **PX4_NOMINAL)
        gh = fit_group(wh, start, ("drag_h", "att_p", "att_tau", "delay_h"), (0, 1),
                       stride=2)
        gv = fit_group(wv, gh.params, ("ki_v", "lag_v", "delay_v"), (2,))
        game = read_recording(args.flights / "swarmcap-game.mcap")
        wa = recording_windows(game, warm=3.0, vehicles=game.captures)
        ga = fit_group(wa, gv.params, ("a_h_max",), (0, 1))
        for label, g in (("horizontal, sysid", gh), ("vertical, sysid", gv),
                         ("a_h_max, swarmcap-game", ga)):
            print(f"  {label}: RMS {g.rms_before:.4f} -> {g.rms_after:.4f} m/s")
            for f in g.free:
                print(f"    {f:9s} {getattr(g.params, f):9.4f}   default {getattr(new, f):9.4f}")
        print(f"  ({time.time() - t_start:.0f} s)")

    # 2. The sysid segments.
    print("\n2. sysid segments: RMS velocity error on the commanded axes (m/s)")
    print(f"  {'segment':22s} {'old':>8s} {'new':>8s}")
    for g, (members, axes) in GROUPS.items():
        ws = sysid_windows(data, members, axes)
        e_old = window_rms(ws, lambda w: v1.replay_window(old, w))
        e_new = window_rms(ws, lambda w: replay_window(new, w))
        print(f"  {g:22s} {e_old:8.4f} {e_new:8.4f}")

    # 3. The capture flights.
    print("\n3. capture flights, 3 s windows every 1.5 s (4 capture UAVs), horizontal / "
          "vertical RMS (m/s)")
    print(f"  {'flight':18s} {'start':9s} {'windows':>7s} {'old':>15s} {'new':>15s}")
    recs = {}
    for name in FLIGHTS:
        rec = recs[name] = read_recording(args.flights / f"{name}.mcap")
        for warm, label in ((0.0, "steady"), (3.0, "warm 3 s")):
            ws = recording_windows(rec, warm=warm, vehicles=rec.captures)
            row = []
            for f in (lambda w: v1.replay_window(old, w), lambda w: replay_window(new, w)):
                e = np.concatenate([f(w) - w.vel[w.n_warm:] for w in ws])
                row.append(f"{rms(e[:, :2]):.3f} / {rms(e[:, 2]):.3f}")
            print(f"  {name:18s} {label:9s} {len(ws):7d} {row[0]:>15s} {row[1]:>15s}")

    # 4. The chirps.
    print("\n4. chirp gain / phase (deg) against the held command")
    models = {"old": lambda w: v1.replay_window(old, w),
              "new": lambda w: replay_window(new, w)}
    for name, res in bode_table(data, models):
        print(f"  {name}: " + "  ".join(f"{f:g} Hz" .rjust(24) for f in FREQS))
        for m, (g, p) in res.items():
            print(f"    {m:9s}" + "".join(f"{gi:11.3f} / {pi:6.0f}   " for gi, pi in
                                         zip(g, p, strict=True)))

    # 5. The wobble, PX4 against the embedded simulator on the new model.
    from mission.methods import variant_params
    from mission.sim import SimOptions, run_episode

    print("\n5. ring wobble, worst capture UAV, RMS of (distance to target - mean) (m)")
    for name in ("swarmcap-game", "paper-game", "swarmcap-flee"):
        w = ring_wobble(recs[name])
        print(f"  PX4 SIH {name:15s} (recorded, last 30 s): {np.nanmax(w):.3f}")
    for method in ("swarmcap-recorded", "paper", "swarmcap"):
        p = variant_params(method)
        res = [run_episode(p, 4, s, SimOptions(hold=40.0)) for s in range(8)]
        wob = [r.ring_wobble for r in res if r.success]
        print(f"  embedded simulator, {method:17s} game target, 8 episodes, last 30 s of "
              f"40 s after capture: mean {np.mean(wob):.3f}, max {np.max(wob):.3f} "
              f"({len(wob)}/8 captured)")
    print(f"\n({time.time() - t_start:.0f} s)")


if __name__ == "__main__":
    main()
