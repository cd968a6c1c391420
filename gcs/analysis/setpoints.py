"""PX4's offboard setpoint kinds, flown by the vehicle model side by side (issue 15).

A ground station can hand PX4 a velocity (`set_velocity_ned`, what swarmcap sends) or a
position with a velocity, and an acceleration, feed-forward
(`set_position_velocity[_acceleration]_ned`, which PX4's onboard position loop tracks,
as Crazyswarm2's full-state setpoints do). `fly_circle` flies the reference circles of
the px4-sih-possetpoint flight through `mission.vehicle`'s model in each way:

- `pv`: (p_ref, v_ref) to PX4; onboard, every PX4 cycle, v_sp = v_ref + MPC_XY_P
  (p_ref - p) (MPC_Z_P vertically) on PX4's own state, without the ground link;
- `pva`: the same and a_ref, which PX4 adds to its velocity PID's output;
- `v`: a velocity, the position loop closed on the ground on telemetry TELEMETRY_AGE
  old, v = v_ref + GROUND_KP (p_ref - p), held over the 30 ms tick;
- `v+lead`: `v` with the acceleration fed forward as the swarmcap ring did before its
  velocity tracker: v_ref + accel_ff a_ref + GROUND_KP (p_ref - p);
- `v+track`: as the swarmcap ring flies now: the state predicted over the telemetry's
  age and the dead time with the model (mission.predict), v_d = v_ref + accel_ff a_ref +
  GROUND_KP (p_ref - p) at that time, sent through the velocity tracker
  (mission.tracker, weight `track_q`).

PX4 runs its position loop at POSITION_RATE on its own state; what it outputs (v_sp, and
a_ref with it) passes the model's dead time (delay_h) as a velocity setpoint does, so the
dead time is in every kind's loop. The figures are those of the flight's analysis (after
the first turn): the radius of a circle fitted to the path in the moving centre's frame,
the mean radial error and the along-track lag (angle behind the reference / omega).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mission.methods import UNTRACKED_RING
from mission.params import PipelineParams
from mission.predict import N_PRED, predict_each, predictor_params, record_commands
from mission.step import I_SPAN
from mission.tracker import track_horizontal, tracker_gains
from mission.vehicle import VehicleModel, VehicleParams

MODES = ("pv", "pva", "v", "v+lead", "v+track")
MPC_XY_P = 0.95  # 1/s, PX4's default (read back in the flight)
MPC_Z_P = 1.0  # 1/s
GROUND_KP = 1.0  # 1/s, the flight's ground P loop
TICK = 0.03  # s, the ground station's setpoint period
POSITION_RATE = 100.0  # Hz, PX4's position loop on the EKF's output in the model
TELEMETRY_AGE = 0.01  # s, the state the ground loop used (the flight: ~10 ms)


@dataclass(frozen=True)
class CircleFlight:
    """What a circle flown one way measured (after the first turn)."""

    mode: str
    radius: float  # m, algebraic circle fit in the moving centre's frame
    radial_mean: float  # m, |p - c| - R
    lag_s: float  # s, along-track lag, + behind the reference


def fit_radius(xy: np.ndarray) -> float:
    """Radius of the least-squares (Kasa) circle through the points xy (K, 2)."""
    x, y = xy[:, 0], xy[:, 1]
    a = np.column_stack([x, y, np.ones_like(x)])
    sol, *_ = np.linalg.lstsq(a, x * x + y * y, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    return float(math.sqrt(sol[2] + cx * cx + cy * cy))


def fly_circle(mode: str, radius: float = 1.5, speed: float = 1.5,
               centre_speed: float = 0.0, duration: float = 25.0,
               params: VehicleParams | None = None, accel_ff: float | None = None,
               track_q: float | None = None) -> CircleFlight:
    """Fly a horizontal circle of `radius` at `speed` (m/s) around a centre moving along
    +x at `centre_speed` with setpoints of kind `mode`; measured after the first turn.

    The vehicle starts in hover on the circle's start point, as in the flight. accel_ff
    (s): the acceleration lead of `v+lead` (default 0.7, the ring's before its tracker)
    and `v+track` (default the ring's, PipelineParams); track_q: `v+track`'s weight
    (default the ring's)."""
    if mode not in MODES:
        raise ValueError(f"mode {mode!r}: must be one of {', '.join(MODES)}")
    if radius <= 0 or speed <= 0 or duration <= 0:
        raise ValueError("radius, speed and duration must be > 0")
    omega = speed / radius
    if duration <= 2 * math.pi / omega:
        raise ValueError(f"duration {duration} s: must exceed one turn "
                         f"({2 * math.pi / omega:.3g} s)")
    ring = PipelineParams()
    if accel_ff is None:
        accel_ff = ring.accel_ff if mode == "v+track" else UNTRACKED_RING["accel_ff"]
    if track_q is None:
        track_q = ring.track_q
    sub = max(1, round(TICK * POSITION_RATE))
    h = TICK / sub
    lag_ticks = max(1, round(TELEMETRY_AGE / h))

    def ref(t):
        th = omega * t
        c = np.array([centre_speed * t, 0.0, 0.0])
        p = c + radius * np.array([math.cos(th), math.sin(th), 0.0])
        v = np.array([centre_speed - speed * math.sin(th), speed * math.cos(th), 0.0])
        a = -speed * omega * np.array([math.cos(th), math.sin(th), 0.0])
        return c, p, v, a

    model = VehicleModel(params)
    model.reset(ref(0.0)[1])
    # a_ref reaches PX4's controller when the v_sp computed with it does (delay_h later)
    acc_lag = round(model.params.delay_h / h)
    acc_line = [np.zeros(3)] * (acc_lag + 1)
    history = [model.pos[0].copy()] * (lag_ticks + 1)
    vhistory = [model.vel[0].copy()] * (lag_ticks + 1)
    # v+track: the mission's predictor and tracker for this one vehicle
    vp = model.params.packed()
    gains = tracker_gains(model.params, TICK, track_q)
    qp = predictor_params(vp, TELEMETRY_AGE)
    horizon = np.array([TELEMETRY_AGE + model.params.delay_h])
    pstate = np.zeros((1, N_PRED))
    one = np.ones(1, np.bool_)
    fp, fv, fi, ffr = np.empty((1, 3)), np.empty((1, 3)), np.empty((1, 3)), np.empty((1, 4))
    t = 0.0
    rows = []
    sp_p = sp_v = sp_a = np.zeros(3)
    cmd = np.zeros(3)
    for _ in range(int(round(duration / TICK))):
        _, p_ref, v_ref, a_ref = ref(t)
        if mode in ("pv", "pva"):
            sp_p, sp_v, sp_a = p_ref, v_ref, (a_ref if mode == "pva" else np.zeros(3))
        elif mode == "v+track":
            seen_p, seen_v = history[-1 - lag_ticks][None], vhistory[-1 - lag_ticks][None]
            stamp = np.array([t - lag_ticks * h])
            predict_each(pstate, seen_p, seen_v, one, qp, stamp, horizon, fp, fv, fi, ffr)
            _, p_h, v_h, a_h = ref(t + model.params.delay_h)  # when the command acts
            cmd = v_h + accel_ff * a_h + GROUND_KP * (p_h - fp[0])
            track_horizontal(gains, vp, cmd, fv[0], fi[0], ffr[0], I_SPAN)
            record_commands(pstate, one, cmd[None], qp, t, TELEMETRY_AGE)
        else:
            seen = history[-1 - lag_ticks]
            lead = accel_ff * a_ref if mode == "v+lead" else 0.0
            cmd = v_ref + lead + GROUND_KP * (p_ref - seen)
        for _ in range(sub):
            if mode in ("pv", "pva"):
                e = sp_p - model.pos[0]
                cmd = sp_v + np.array([MPC_XY_P * e[0], MPC_XY_P * e[1], MPC_Z_P * e[2]])
                acc_line.append(sp_a)
                del acc_line[:-(acc_lag + 1)]
                model.step(cmd, h, acc=acc_line[0])
            else:
                model.step(cmd, h)
            t += h
            history.append(model.pos[0].copy())
            vhistory.append(model.vel[0].copy())
            del history[:-(lag_ticks + 2)]
            del vhistory[:-(lag_ticks + 2)]
            rows.append((t, *model.pos[0]))
    rows = np.array(rows)
    tt = rows[:, 0]
    keep = tt >= 2 * math.pi / omega
    tt, xy = tt[keep], rows[keep, 1:3]
    rel = xy - np.column_stack([centre_speed * tt, np.zeros_like(tt)])
    rho = np.hypot(rel[:, 0], rel[:, 1])
    th_veh = np.arctan2(rel[:, 1], rel[:, 0])
    behind = np.angle(np.exp(1j * (omega * tt - th_veh)))
    return CircleFlight(mode=mode, radius=fit_radius(rel), radial_mean=float(np.mean(rho) - radius),
                        lag_s=float(np.mean(behind) / omega))
