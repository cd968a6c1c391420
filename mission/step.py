"""One mission step: world state in, every capture UAV's velocity command out.

`step_kernel` is the compiled step that the simulator (inside its own compiled loop), the
ground station and the evaluation all call; `Mission` wraps it for Python callers with
its persistent state (phases, assignment, ring rotation, dwell timer, solver warm start).

Order of work in a tick: (with `predict`) every capture UAV's state predicted over its
delay, to when the command computed now starts to act (mission.predict), the target
extrapolated as far -> the game for every active pursuer -> the ring centre (the target
predicted `lead` ahead by the game against its nearest pursuer, or the target itself)
-> phases -> assignment when due -> commands per phase (pursuit: v + a_p * accel_time;
approach: the assigned rotating point; pipeline: the four-term controller), in the ring
phases the target's acceleration fed forward and the velocity-error boost or PX4's
velocity deficit cancelled (with the tracker, on the vertical axis only) -> geofence ->
separation filter (the target counts as an obstacle) -> in the ring phases, the allowed
horizontal velocity through the model-based velocity tracker (mission.tracker), its
command held to the geofence again -> success test (on the measured state) -> the
predictor learns the commands.

Long because the tick is one compiled function in that order, each stage feeding the
next; the stages themselves live in their modules (game, pipeline, predict, safety).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from mission.assign import cyclic_assign_kernel, greedy_assign_kernel
from mission.capture import (
    APPROACH,
    CAPTURED,
    PIPELINE,
    PURSUIT,
    in_capture,
    success_condition,
    update_phases,
)
from mission.direct import Direct
from mission.game import KRYLOV, iterative_batch, riccati_batch, shift_grid_kernel
from mission.geofence import fence_clamp, hold_safe_clamp
from mission.params import MissionParams
from mission.pipeline import (
    approach_kernel,
    capture_points_kernel,
    field_ring_kernel,
    pipeline_kernel,
    pursuit_kernel,
    sat3,
    wrap_2pi,
)
from mission.predict import (
    N_PRED,
    bias_filter,
    predict_each,
    predictor_params,
    record_commands,
    velocity_bias,
)
from mission.safety import MARGIN, separation_filter
from mission.tracker import track_horizontal
from mission.vehicle import (
    P_DELAY_H,
    P_DRAG_H,
    P_DRAG_V,
    P_GAIN,
    P_KP_H,
    P_KP_V,
    dead_time_h,
)

SOLVER_RICCATI = 0
ASSIGN_GREEDY = 0
CENTRE_PREDICTED = 0
RING_FIELD = 1

# Float state slots: ..., the target's last velocity (3) and filtered acceleration (3).
F_RING_ANGLE, F_DWELL, F_CAPTURED, F_CAPTURE_TIME, F_STARTED, F_K = range(6)
F_TVEL, F_TACC, F_TSEEN = 6, 9, 12
F_TBIAS = 13  # the target's velocity-bias filter (7 slots, mission.predict.bias_filter)
F_LAST_T, F_HOLD, F_HOLD_T = 20, 21, 22  # the last tick's time; the hold the filter plans
F_TSTAMP = 23  # when the target's last measurement was taken (mission time, s)
F_TACC_S, F_TACC_M = 24, 27  # the means of its acceleration a |a| (3) and |a|^2 (1)
N_FSTATE = 28
# m/s^2: how far the predicted PX4 integrator may stray from holding the measured
# velocity (a 5 m/s step takes it about 2 m/s^2 away, briefly).
I_SPAN = 2.5
MAX_LATE = 0.5  # s: the most a measurement's age can add to the prediction horizon
BLIND_TICKS = 3  # blind_age is never under this many periods of lateness
# A tick that came late (the ground station missed ticks) held the last commands longer
# than dt: the separation filter plans for the longest hold of the last HOLD_MEMORY s,
# up to MAX_HOLD.
HOLD_MEMORY = 2.0  # s
MAX_HOLD = 0.25  # s
# Per-tick counters returned in `info`.
I_FILTERED, I_FENCED, I_ASSIGNED, I_GAME_FAIL = range(4)
N_INFO = 4


@njit(cache=True)
def new_state(n, steps):
    """Fresh mission state for n UAVs: (phase, assigned, fstate, ap_grid, ae_grid,
    pstate) (pstate: the predictor's model copies, mission.predict)."""
    fstate = np.zeros(N_FSTATE)
    fstate[F_CAPTURE_TIME] = math.nan
    return (np.zeros(n, np.int64), np.full(n, -1, np.int64), fstate,
            np.zeros((n, steps + 1, 3)), np.zeros((n, steps + 1, 3)), np.zeros((n, N_PRED)))


@njit(cache=True)
def new_outputs(n):
    """Buffers a tick writes: (cmd, centre, pred, a_p, conv, iters, sub, info)."""
    return (np.zeros((n, 3)), np.zeros(3), np.zeros((n, 3)), np.zeros((n, 3)),
            np.zeros(n, np.bool_), np.zeros(n, np.int64), np.zeros((4, n, 3)),
            np.zeros(N_INFO, np.int64))


@njit(cache=True)
def keep_apart(kp):
    """The distance the separation filter keeps: safety.separation, at least 2 r_s."""
    return max(2.0 * kp.r_s, kp.separation)


def blind_age(kp) -> float:
    """s: the oldest state the mission flies a vehicle on (the ground station holds one
    older: gcs.flight.control). Beyond telemetry_age + sqrt(reserve / a_max), what two
    vehicles can do unseen at a_max (a_max late^2, the margin the filter adds for late
    states) exceeds the separation's reserve over the collision distance (reserve =
    keep_apart - 2 r_s): the filter could no longer promise 2 r_s for that pair. At least
    BLIND_TICKS periods late, at most MAX_LATE. Defaults: 0.02 + sqrt(0.25 / 4.5) = 0.26 s."""
    reserve = max(keep_apart(kp) - 2.0 * kp.r_s, 0.0)
    late = min(max(math.sqrt(reserve / kp.a_max), BLIND_TICKS * kp.dt), MAX_LATE)
    return kp.telemetry_age + late


@njit(cache=True)
def filter_hold(kp, t, fstate):
    """How long the separation filter must expect this tick's commands to be held: dt,
    or the longest interval between ticks of the last HOLD_MEMORY s (whole ticks: a
    ground station that missed ticks held its commands that much longer)."""
    hold = kp.dt
    if fstate[F_STARTED] > 0:
        hold = max(1.0, round((t - fstate[F_LAST_T]) / kp.dt)) * kp.dt
        if hold < fstate[F_HOLD] and t - fstate[F_HOLD_T] < HOLD_MEMORY:
            hold = fstate[F_HOLD]
        else:
            fstate[F_HOLD] = hold
            fstate[F_HOLD_T] = t
    fstate[F_LAST_T] = t
    return min(hold, MAX_HOLD)


@njit(cache=True)
def step_kernel(kp, vp, t, pos, vel, active, tpos, tvel, target_known, phase, assigned,
                fstate, ap_grid, ae_grid, pstate, cmd, centre, pred, a_p, conv, iters, sub,
                info, ages):
    """Advance the mission one tick; writes cmd (N, 3) and the step's outputs in place.

    vp: the vehicle model the mission predicts with (VehicleParams.packed()). pos, vel
    (N, 3) world ENU of the capture UAVs, as measured; active (N,) bool; tpos, tvel (3,)
    the target estimate. State: phase, assigned (N,) int64, fstate (N_FSTATE,), ap_grid
    and ae_grid (N, steps + 1, 3) (iterative solver warm start), pstate (N, N_PRED) (the
    predictor). Outputs: centre (3,) the ring centre, pred (N, 3) the game's predicted
    target point (world) per pursuer, a_p (N, 3), conv (N,) bool, iters (N,) int64,
    sub (4, N, 3) the pipeline sub-commands, info (N_INFO,) int64 counters. ages (N + 1,)
    s: each vehicle's measurement's age, then the target's; what one is older than
    kp.telemetry_age (up to MAX_LATE; not finite: 0) is added to its prediction horizon.
    Returns True once captured.
    """
    n = pos.shape[0]
    cmd[:] = 0.0
    info[:] = 0
    late = np.empty(n + 1)
    for i in range(n + 1):
        x = ages[i] - kp.telemetry_age
        late[i] = min(max(x, 0.0), MAX_LATE) if math.isfinite(x) else 0.0
    held = filter_hold(kp, t, fstate)  # s the commands may stand
    n_active = 0
    for i in range(n):
        if active[i]:
            n_active += 1

    # With bias_tau, the target's velocity too is corrected by its estimate's bias (its
    # reported velocity feeds the ring forward).
    tvel_m = tvel
    tvel = np.empty(3)
    tbias = np.zeros(3)
    if kp.bias_tau > 0 and target_known:
        g = 1.0 - math.exp(-kp.dt / kp.bias_tau)
        bias_filter(fstate[F_TBIAS:F_TBIAS + 7], tpos, tvel_m, g, kp.dt, tbias)
    else:
        fstate[F_TBIAS + 6] = 0.0
    for a in range(3):
        tvel[a] = tvel_m[a] - tbias[a]

    # The target's acceleration, from its velocity estimates over the time between their
    # samples (a 50 Hz stream read at 33 Hz: 20 or 40 ms, or the same sample again),
    # first-order filtered, bounded by the braking the filter counts on.
    stamp = t - (ages[n] if math.isfinite(ages[n]) else kp.telemetry_age)
    fresh = True
    span = kp.dt
    if fstate[F_TSEEN] > 0 and target_known:
        span = stamp - fstate[F_TSTAMP]
        fresh = span > 0.25 * kp.dt
        if fresh:
            g = 1.0 - math.exp(-span / max(kp.accel_tau, 1e-6))
            for a in range(3):
                acc = (tvel[a] - fstate[F_TVEL + a]) / span
                fstate[F_TACC + a] += g * (acc - fstate[F_TACC + a])
    elif not target_known:
        for a in range(3):
            fstate[F_TACC + a] = 0.0
    if fresh:
        for a in range(3):
            fstate[F_TVEL + a] = tvel[a]
        fstate[F_TSTAMP] = stamp
    fstate[F_TSEEN] = 1.0 if target_known else 0.0
    tacc = fstate[F_TACC:F_TACC + 3]
    an = math.sqrt(tacc[0] ** 2 + tacc[1] ** 2 + tacc[2] ** 2)
    if an > kp.a_max:
        for a in range(3):
            tacc[a] *= kp.a_max / an
        an = kp.a_max
    # What of it persists: |mean a |a|| / mean |a|^2 over accel_coherence s (1 for a
    # turn or a braking, soon after it starts; near 0 for a target dithering or circling
    # at full speed, as one fleeing from the ring's centre does: fed forward, that sets
    # the ring into a limit cycle).
    coherence = 1.0
    if kp.accel_coherence > 0 and target_known:
        if fresh:
            g = 1.0 - math.exp(-span / kp.accel_coherence)
            for a in range(3):
                fstate[F_TACC_S + a] += g * (tacc[a] * an - fstate[F_TACC_S + a])
            fstate[F_TACC_M] += g * (an * an - fstate[F_TACC_M])
        sn = math.sqrt(fstate[F_TACC_S] ** 2 + fstate[F_TACC_S + 1] ** 2
                       + fstate[F_TACC_S + 2] ** 2)
        if fstate[F_TACC_M] > 1e-9:
            coherence = min(1.0, sn / fstate[F_TACC_M])
    else:
        for a in range(4):
            fstate[F_TACC_S + a] = 0.0

    # The state each command meets: predicted over the delay (for the control with
    # `predict`, for the geofence and the separation filter with `predicted`), or as
    # measured; with bias_tau, the velocities corrected by each vehicle's estimated
    # velocity bias (PX4 regulates its estimate: the bias is added to the commands).
    fpos = np.empty((n, 3))
    fvel = np.empty((n, 3))
    pint = np.zeros((n, 3))
    pfr = np.zeros((n, 4))
    bias = np.zeros((n, 3))
    ftpos = np.empty(3)
    qp = predictor_params(vp, kp.telemetry_age)
    velocity_bias(pstate, pos, vel, active, kp.bias_tau, kp.dt, bias)
    run_predictor = kp.predict or kp.predicted
    horizons = np.zeros(n + 1)  # each vehicle's, then the target's
    stamps = np.empty(n)  # when each measurement was taken
    if run_predictor:
        for i in range(n + 1):
            horizons[i] = kp.telemetry_age + late[i] + vp[P_DELAY_H] + kp.predict_ahead
        for i in range(n):
            stamps[i] = t - kp.telemetry_age - late[i]
        predict_each(pstate, pos, vel, active, qp, stamps, horizons[:n], fpos, fvel, pint,
                     pfr)
    else:
        fpos[:] = pos
        fvel[:] = vel
    for i in range(n):
        for a in range(3):
            fvel[i, a] -= bias[i, a]
            fpos[i, a] -= bias[i, a] * horizons[i]
    for a in range(3):
        ftpos[a] = tpos[a] + tvel[a] * horizons[n]
    if kp.predict:
        ppos, pvel, ptpos = fpos, fvel, ftpos
    else:
        ppos = pos.copy()
        pvel = vel - bias
        ptpos = tpos.copy()
    if kp.predicted:
        spos, svel, stpos = fpos, fvel, ftpos
    else:
        spos = pos.copy()
        svel = vel - bias
        stpos = tpos.copy()

    # The game, for every pursuer (inactive rows are computed but unused).
    d0 = np.empty((n, 3))
    w0 = np.empty((n, 3))
    for i in range(n):
        for a in range(3):
            d0[i, a] = ptpos[a] - ppos[i, a]
            w0[i, a] = tvel[a] - pvel[i, a]
    a_e = np.empty((n, 3))
    shift = np.empty((n, 3))
    if kp.solver == SOLVER_RICCATI:
        riccati_batch(d0, w0, kp.s1, kp.s2, kp.s3, kp.rp, kp.re, kp.horizon, kp.lead,
                      a_p, a_e, pred, shift)
        conv[:] = True
        iters[:] = 0
    else:
        if fstate[F_STARTED] > 0:
            shift_grid_kernel(ap_grid, kp.horizon, kp.dt)
            shift_grid_kernel(ae_grid, kp.horizon, kp.dt)
        iterative_batch(d0, w0, kp.s1, kp.s2, kp.s3, kp.rp, kp.re, kp.horizon, kp.lead,
                        ap_grid, ae_grid, kp.tol, kp.max_iter, KRYLOV, a_p, a_e, pred, shift,
                        conv, iters)
    fstate[F_STARTED] = 1.0

    # The ring centre: the target predicted over the lead by the nearest pursuer's game.
    nearest = -1
    best = math.inf
    for i in range(n):
        if active[i]:
            dd = d0[i, 0] ** 2 + d0[i, 1] ** 2 + d0[i, 2] ** 2
            if dd < best:
                best = dd
                nearest = i
    for a in range(3):
        centre[a] = ptpos[a]
        if kp.centre == CENTRE_PREDICTED and nearest >= 0 and conv[nearest]:
            centre[a] += tvel[a] * kp.lead + shift[nearest, a]
    for i in range(n):
        if not conv[i] and active[i]:
            info[I_GAME_FAIL] += 1
        for a in range(3):
            pred[i, a] += ppos[i, a]

    # Phases and assignment.
    fstate[F_RING_ANGLE] = wrap_2pi(fstate[F_RING_ANGLE] + kp.v_e / kp.r_l * kp.dt)
    k = int(fstate[F_K])
    need = update_phases(kp, ppos, active, phase, assigned, k, fstate[F_RING_ANGLE], centre,
                         ptpos, target_known)
    if need or k != n_active:
        k = n_active
        fstate[F_K] = k
        if k > 0:
            idx = np.empty(k, np.int64)
            q = 0
            for i in range(n):
                if active[i]:
                    idx[q] = i
                    q += 1
            points = np.empty((k, 3))
            capture_points_kernel(centre, kp.r_l, k, fstate[F_RING_ANGLE], points)
            sel = np.empty((k, 3))
            for q in range(k):
                sel[q] = ppos[idx[q]]
            out = np.empty(k, np.int64)
            if kp.assignment == ASSIGN_GREEDY:
                greedy_assign_kernel(sel, points, out)
            else:
                cyclic_assign_kernel(sel, centre, points, out)
            assigned[:] = -1
            for q in range(k):
                assigned[idx[q]] = out[q]
            info[I_ASSIGNED] = 1
        # Entering the pipeline is judged against the new points next tick.

    # Commands per phase.
    ring = np.zeros(n, np.bool_)
    ctrl = np.zeros(n, np.bool_)
    appr = np.zeros(n, np.bool_)
    purs = np.zeros(n, np.bool_)
    for i in range(n):
        if not active[i]:
            continue
        if kp.ring == RING_FIELD and phase[i] == APPROACH:
            phase[i] = PIPELINE  # the field ring has no approach to a point
        p = phase[i]
        ring[i] = in_capture(p)
        ctrl[i] = p == PIPELINE or p == CAPTURED
        appr[i] = p == APPROACH
        purs[i] = p == PURSUIT
    # The ring follows the target's velocity, and with accel_ff its acceleration: the
    # vehicles' velocity lags a change by about that long.
    ffv = np.empty(3)
    for a in range(3):
        ffv[a] = tvel[a] + kp.accel_ff * coherence * tacc[a]
    pursuit_kernel(kp, ppos, pvel, ptpos, tvel, a_p, purs, cmd)
    sub[:] = 0.0
    if kp.ring == RING_FIELD:
        field_ring_kernel(kp, ppos, active, ctrl, centre, ffv, cmd)
    else:
        pipeline_kernel(kp, ppos, active, ring, ctrl, centre, ffv, cmd, sub)
        if k > 0:
            approach_kernel(kp, ppos, active, appr, assigned, k, fstate[F_RING_ANGLE],
                            centre, ffv, cmd)

    # Ring phases: what the vehicle does with a velocity command. PX4's velocity PID
    # against the airframe's drag falls short of a new command by drag / (kp + drag)
    # (36 % on PX4 SIH) until its integrator catches up (~7 s). Either boost the
    # velocity error, cmd += k_vel (cmd - v) (fast, but a gain on a delayed loop), or,
    # with deficit_ff, add what the predicted integrator still lacks to hold the
    # commanded velocity against the drag: cmd += (drag cmd / gain - I) / kp (a
    # feed-forward through the model, no extra loop gain).
    # With track_q, the horizontal axes are left to the velocity tracker instead (no
    # deficit feed-forward, no boost there), after the safety filters (below).
    tracked = kp.predict and kp.track_q > 0 and kp.ring != RING_FIELD
    if kp.ring != RING_FIELD:
        for i in range(n):
            if not (active[i] and (ctrl[i] or appr[i])):
                continue
            if kp.deficit_ff and kp.predict:
                for a in range(2 if tracked else 0, 3):
                    dr = vp[P_DRAG_V] if a == 2 else vp[P_DRAG_H]
                    kpa = vp[P_KP_V] if a == 2 else vp[P_KP_H]
                    # The predicted integrator, kept within I_SPAN of what holds the
                    # measured velocity (a copy that ran on commands PX4 did not fly,
                    # while the ground station held, cannot push far).
                    hold = dr * pvel[i, a] / vp[P_GAIN]
                    ia = min(max(pint[i, a], hold - I_SPAN), hold + I_SPAN)
                    cmd[i, a] += (dr * cmd[i, a] / vp[P_GAIN] - ia) / kpa
            if kp.k_vel > 0:
                for a in range(2 if tracked else 0, 3):
                    cmd[i, a] += kp.k_vel * (cmd[i, a] - pvel[i, a])
            sat3(cmd[i], kp.v_max)

    # Safety: geofence, then separation with the target as one more obstacle.
    lo = np.array([kp.lo_x, kp.lo_y, kp.lo_z])
    hi = np.array([kp.hi_x, kp.hi_y, kp.hi_z])
    if kp.geofence:
        for i in range(n):
            if active[i] and (
                    fence_clamp(spos[i], cmd[i], lo, hi, kp.fence_margin, kp.a_max, kp.tau)
                    | hold_safe_clamp(spos[i], cmd[i], lo, hi, kp.fence_margin)):
                info[I_FENCED] += 1
    if kp.separation_filter and n_active > 0:
        allp = np.empty((n + 1, 3))
        allv = np.empty((n + 1, 3))
        allc = np.empty((n + 1, 3))
        alla = np.zeros(n + 1, np.bool_)
        allp[:n] = spos
        allv[:n] = svel
        allc[:n] = cmd
        alla[:n] = active
        allp[n] = stpos
        allv[n] = tvel
        allc[n] = tvel
        filtered = np.empty((n + 1, 3))
        # Late telemetry: each state is predicted over its age from the commands sent,
        # but what a vehicle did meanwhile beyond the model is unknown: up to
        # a_max late^2 / 2 each way, so the pairs keep that much more apart (the latest
        # measurement's lateness counts for every pair).
        worst = 0.0
        for i in range(n):
            if active[i]:
                worst = max(worst, late[i])
        if target_known:
            worst = max(worst, late[n])
        margin = MARGIN + kp.a_max * worst * worst
        # The target may brake or turn toward a UAV within the UAV's dead time.
        surge = kp.obstacle_accel * dead_time_h(vp)
        info[I_FILTERED] = separation_filter(allp, allv, allc, alla, keep_apart(kp), kp.a_max,
                                             kp.v_max, kp.tau, filtered, held, margin, surge)
        for i in range(n):
            if active[i]:
                for a in range(3):
                    cmd[i, a] = filtered[i, a]

    # Ring phases, with track_q: the velocity the law wants and the filters allow is
    # flown through the model-based tracker (mission.tracker, the LQR of PX4's velocity
    # and attitude loops on the predicted state): the vehicle reaches it sooner, with
    # little overshoot on the model. Its commands are not filtered again: on a vehicle
    # unlike the model (60 ms more delay) its overshoot can take a pair inside the
    # filter's separation (README, Robustness).
    if tracked:
        trk = (kp.track_kv, kp.track_ki, kp.track_kf, kp.track_kr)
        for i in range(n):
            if not (active[i] and (ctrl[i] or appr[i])):
                continue
            track_horizontal(trk, vp, cmd[i], pvel[i], pint[i], pfr[i], I_SPAN)
            sat3(cmd[i], kp.v_max)
            # the geofence again: the tracker's command (v_max at times) is what PX4
            # flies on for COM_OF_LOSS_T if the link goes now, then brakes gently (a
            # killed ground station left one 2.1 m beyond the fence's margin)
            if kp.geofence and (
                    fence_clamp(spos[i], cmd[i], lo, hi, kp.fence_margin, kp.a_max, kp.tau)
                    | hold_safe_clamp(spos[i], cmd[i], lo, hi, kp.fence_margin)):
                info[I_FENCED] += 1

    if kp.bias_tau > 0:
        for i in range(n):
            if active[i]:
                for a in range(3):
                    cmd[i, a] += bias[i, a]
                sat3(cmd[i], kp.v_max)

    # Success: Eq. 1 and even gaps, held for the dwell (on the measured state).
    if fstate[F_CAPTURED] == 0:
        if success_condition(kp, pos, active, tpos, kp.gap_tolerance):
            fstate[F_DWELL] += kp.dt
            if fstate[F_DWELL] >= kp.dwell - 1e-9:
                fstate[F_CAPTURED] = 1.0
                fstate[F_CAPTURE_TIME] = t
        else:
            fstate[F_DWELL] = 0.0
    if fstate[F_CAPTURED] > 0:
        for i in range(n):
            if active[i] and phase[i] == PIPELINE:
                phase[i] = CAPTURED
    # The predictor learns the commands sent.
    if run_predictor:
        record_commands(pstate, active, cmd, qp, t, kp.telemetry_age)
    return fstate[F_CAPTURED] > 0


@dataclass
class StepOutput:
    """What one tick decided, for the vehicles, the view and the recorder."""

    commands: np.ndarray  # (N, 3) world ENU velocity commands
    phase: np.ndarray  # (N,) phase codes (mission.capture.PHASE_NAMES)
    assigned: np.ndarray  # (N,) capture point index, -1 when none
    centre: np.ndarray  # (3,) ring centre
    predicted: np.ndarray  # (N, 3) the game's predicted target point per pursuer
    converged: np.ndarray  # (N,) game convergence
    iterations: np.ndarray  # (N,) game iterations
    sub: np.ndarray  # (4, N, 3) pipeline sub-commands u1..u4
    ring_angle: float
    captured: bool
    capture_time: float  # s, mission time of capture (nan before)
    filtered: int  # pairs the separation filter corrected this tick
    fenced: int  # vehicles the geofence held this tick
    reassigned: bool


class Mission:
    """The mission for N capture UAVs: holds the state between ticks, runs the step."""

    def __init__(self, params: MissionParams | None = None, n: int = 4):
        if n < 1:
            raise ValueError(f"n = {n}: need at least one capture UAV")
        self.n = n
        self.params = (params or MissionParams()).sized_for(n)
        self._kp = self.params.kernel()
        self._vp = self.params.vehicle.packed()
        self._kernel = Direct(step_kernel)  # the arrays it is given are normalised below
        self.reset()

    def reset(self) -> None:
        (self.phase, self.assigned, self.fstate, self.ap_grid, self.ae_grid,
         self.pstate) = new_state(self.n, self._kp.steps)

    def set_params(self, params: MissionParams) -> None:
        """Apply new (validated) parameters from the next tick on."""
        params = params.sized_for(self.n)
        if params.game.steps != self.params.game.steps:
            _, _, _, self.ap_grid, self.ae_grid, _ = new_state(self.n, params.game.steps)
            self.fstate[F_STARTED] = 0.0
        if params.vehicle != self.params.vehicle:
            self.pstate[:] = 0.0  # the predictor restarts on the new model
        self.params = params
        self._kp = params.kernel()
        self._vp = params.vehicle.packed()

    def step(self, t: float, pos, vel, tpos, tvel, active=None,
             target_known: bool = True, ages=None) -> StepOutput:
        """One tick. ages (N + 1,): each measurement's age, s (the vehicles', then the
        target's), when known: the predictor looks that much further ahead than the
        configured telemetry_age, up to MAX_LATE more (None: as configured)."""
        n = self.n
        pos = np.ascontiguousarray(pos, float)
        vel = np.ascontiguousarray(vel, float)
        if pos.shape != (n, 3) or vel.shape != (n, 3):
            raise ValueError(f"pos, vel: expected shape ({n}, 3), got {pos.shape}, {vel.shape}")
        active = (np.ones(n, np.bool_) if active is None
                  else np.ascontiguousarray(active, np.bool_).reshape(n))
        tpos = np.ascontiguousarray(tpos, float).reshape(3)
        tvel = np.ascontiguousarray(tvel, float).reshape(3)
        ages = (np.full(n + 1, self._kp.telemetry_age) if ages is None
                else np.ascontiguousarray(ages, float).reshape(n + 1))
        cmd, centre, pred, a_p = (np.zeros((n, 3)), np.zeros(3), np.zeros((n, 3)),
                                  np.zeros((n, 3)))
        conv, iters, sub, info = (np.zeros(n, np.bool_), np.zeros(n, np.int64),
                                  np.zeros((4, n, 3)), np.zeros(N_INFO, np.int64))
        captured = self._kernel(self._kp, self._vp, float(t), pos, vel, active, tpos, tvel,
                                bool(target_known), self.phase, self.assigned, self.fstate,
                                self.ap_grid, self.ae_grid, self.pstate, cmd, centre, pred,
                                a_p, conv, iters, sub, info, ages)
        return StepOutput(
            commands=cmd, phase=self.phase.copy(), assigned=self.assigned.copy(),
            centre=centre, predicted=pred, converged=conv, iterations=iters, sub=sub,
            ring_angle=float(self.fstate[F_RING_ANGLE]), captured=bool(captured),
            capture_time=float(self.fstate[F_CAPTURE_TIME]), filtered=int(info[I_FILTERED]),
            fenced=int(info[I_FENCED]), reassigned=bool(info[I_ASSIGNED]),
        )

    @property
    def blind_age(self) -> float:
        """s: a state older than this is not flown on (module function blind_age)."""
        return blind_age(self._kp)

    def forget_commands(self) -> None:
        """The commands of the last ticks were not flown (the ground station held): the
        predictor restarts from the next measurement, in steady flight."""
        self.pstate[:] = 0.0
