"""The embedded swarm simulator: whole episodes in one compiled loop.

Every tick: measure (the state `telemetry_delay` s old, as the ground station gets it;
optional position noise and estimator wander) -> the mission step (the same
`step_kernel` the ground station runs) -> the target's strategy -> the PX4 vehicle model
(mission.vehicle, the same one the simulated MAVLink vehicles fly, with its transport
delay) for every capture UAV and the target, with optional wind gusts -> metrics.

A scenario (SPEC.md / paper Sec. 5.2): N capture UAVs and one target at random
positions in the arena, at rest, dt 0.03 s; fully determined by its seed.

Metrics per episode (`EpisodeResult`): success (SPEC.md's rule), capture time (s from the
start of pursuit), path length per capture UAV until capture or the end, minimum
pairwise separation (capture UAVs and target), collisions (pairs closer than 2 r_s: the
episode fails there), time of the first entry into the pipeline, the final gap error,
why a failed episode failed, the target's mean and top speed; with `hold` > 0 the ring
is flown on after the capture and the episode also measures the ring's wobble (worst
UAV's RMS of its distance to the target minus its mean, over the last `wobble_window`
s of the flight but after the capture; for an episode not captured, its last
`wobble_window` s), and the separation filter's corrections and the closest pair after
the capture.

Long because an episode is one compiled loop (measure, decide, fly, score) whose parts
share two dozen arrays; split, each would pass them all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from mission.capture import PIPELINE, gap_error
from mission.evader import evader_command, initial_state, target_kernel, waypoint_array
from mission.geofence import target_box
from mission.params import MissionParams
from mission.step import new_outputs, new_state, step_kernel
from mission.tracking import cv_filter_step
from mission.vehicle import (
    EKF_POS_WANDER_TAU,
    EKF_WANDER_TAU,
    N_STATE,
    P_A_H_MAX,
    P_V_H_MAX,
    VehicleParams,
    gust_step_noise,
    vehicle_init_state,
    vehicle_step,
)

FAIL_NONE, FAIL_TIMEOUT, FAIL_COLLISION, FAIL_GEOFENCE = range(4)
KF_Q = 1.0  # m^2/s^3: the motion-capture filter's process noise (gcs mocap target_q)
FAIL_NAMES = ("", "timeout", "collision", "geofence")

# Metric slots of the kernel's output.
(M_SUCCESS, M_CAPTURE_TIME, M_MIN_SEP, M_COLLISIONS, M_FIRST_PIPE, M_GAP_ERR, M_FAIL,
 M_T_END, M_FILTERED, M_GAME_ITERS, M_WOBBLE, M_HOLD_FILTERED, M_HOLD_MIN_SEP,
 M_TSPEED_MEAN, M_TSPEED_MAX) = range(15)
N_METRICS = 15


@dataclass(frozen=True)
class SimOptions:
    """What the simulated world adds on top of the mission parameters."""

    timeout: float | None = None  # s; None: the mission's capture.timeout
    noise_std: float = 0.0  # m, motion-capture fix noise; > 0: the mission sees a
    # Kalman filter's estimates (mission.tracking) of the fixes
    gust_std: float = 0.0  # m/s, wind gust intensity per axis (0: still air)
    gust_tau: float = 2.0  # s, gust correlation time
    record_every: int = 0  # ticks between recorded samples (0: no trajectories)
    vehicle: VehicleParams = field(default_factory=VehicleParams)  # what the UAVs fly
    min_spacing: float = 1.0  # m, between initial positions
    # s: age of the state the mission sees (PX4 SIH over MAVLink: ~15 ms link + 5 ms)
    telemetry_delay: float = 0.02
    # Hz: the telemetry is a stream at this rate, sampled by the ticks (our simulated PX4
    # vehicles stream LOCAL_POSITION_NED at 50 Hz, the mission ticks at 33 Hz: ages
    # telemetry_delay + 0..20 ms, as the ground station's loop sees them); 0: a fresh
    # sample every tick.
    telemetry_rate: float = 50.0
    # Estimator wander: each vehicle's velocity estimate is off by an Ornstein-Uhlenbeck
    # error (std per axis m/s, correlation time s) that PX4 regulates and the mission
    # sees; positions stay true (EKF2 follows GNSS). Off by default; EKF_WANDER_* is
    # what PX4 SIH showed.
    ekf_std: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ekf_tau: tuple[float, float, float] = EKF_WANDER_TAU
    # Position estimate error: each body is measured off its true position by an
    # Ornstein-Uhlenbeck error (std per axis m, correlation time s), as PX4 SIH's EKF2
    # places it (EKF_POS_WANDER_*); the vehicles fly on as commanded. Off by default.
    ekf_pos_std: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ekf_pos_tau: tuple[float, float, float] = EKF_POS_WANDER_TAU
    hold: float = 0.0  # s flown on after the capture (to measure the ring held)
    wobble_window: float = 30.0  # s at the end over which the ring's wobble is measured


@dataclass
class EpisodeResult:
    """One episode's metrics (and, if recorded, its trajectories)."""

    seed: int
    success: bool
    capture_time: float  # s, nan unless success
    path_lengths: np.ndarray  # (N,) m, until capture (or the end)
    min_separation: float  # m, over the whole flight (the hold included)
    collisions: int
    first_pipeline_time: float  # s, nan if never
    gap_error: float  # max |gap - even| / even at the capture (or the end)
    fail_reason: str  # "", "timeout", "collision", "geofence"
    duration: float  # s simulated
    filtered: int  # ticks x pairs the separation filter corrected (the hold included)
    game_iterations: float  # mean solver iterations per pursuer-tick
    ring_wobble: float = math.nan  # m, worst UAV, last wobble_window s (nan if hold = 0)
    hold_filtered: int = 0  # separation-filter corrections after the capture
    hold_min_separation: float = math.nan  # m, closest pair after the capture
    target_speed_mean: float = math.nan  # m/s, until capture (or the end)
    target_speed_max: float = math.nan  # m/s
    times: np.ndarray | None = None  # (T,)
    positions: np.ndarray | None = None  # (T, N, 3)
    target: np.ndarray | None = None  # (T, 3)
    centres: np.ndarray | None = None  # (T, 3)
    phases: np.ndarray | None = None  # (T, N)

    @property
    def path_length(self) -> float:
        return float(self.path_lengths.sum())


def scenario(seed: int, n: int, params: MissionParams, min_spacing: float = 1.0):
    """Initial positions (N, 3) of the capture UAVs and (3,) of the target, from the seed.

    Uniform in the held geofence (the arena less the fence margin), the target in its
    own box (`geofence.target_box`), at least `min_spacing` apart (redrawn if not).
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5CA9]))
    m = params.safety.fence_margin
    lo = np.asarray(params.arena.lo) + m
    hi = np.asarray(params.arena.hi) - m
    tlo, thi = target_box(params.kernel())
    for _ in range(1000):
        pts = np.vstack([rng.uniform(lo, hi, size=(n, 3)), rng.uniform(tlo, thi, (1, 3))])
        d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
        np.fill_diagonal(d, np.inf)
        if d.min() >= min_spacing:
            return pts[:n].copy(), pts[n].copy()
    raise ValueError(f"cannot place {n + 1} vehicles {min_spacing} m apart in the arena")


@njit(cache=True)
def _record(k, t, pos, tpos, centre, phase, rec_t, rec_pos, rec_target, rec_centre,
            rec_phase):
    """Store sample k if there is room; returns the new count."""
    if k >= rec_t.shape[0]:
        return k
    rec_t[k] = t
    rec_pos[k] = pos
    rec_target[k] = tpos
    rec_centre[k] = centre
    rec_phase[k] = phase
    return k + 1


@njit(cache=True)
def _delayed(hist, head, back, out):
    """Each body m's history (L, M, 3) sample back[m] ticks (fractional) before slot
    `head`, linearly interpolated, into out (M, 3)."""
    L = hist.shape[0]
    for i in range(out.shape[0]):
        lag = int(math.floor(back[i] + 1e-9))
        frac = back[i] - lag
        a = (head - lag) % L
        b = (head - lag - 1) % L
        for k in range(3):
            out[i, k] = (1.0 - frac) * hist[a, i, k] + frac * hist[b, i, k]


@njit(cache=True)
def run_episode_kernel(kp, tk, vp, tvp, mvp, waypoints, pos0, tpos0, seed, t_max, noise_std,
                       gust_std, gust_tau, ekf_std, ekf_tau, ekfp_std, ekfp_tau, delay, rate,
                       hold, window, record_every, path, metrics, rec_t, rec_pos, rec_target,
                       rec_centre, rec_phase):
    """One episode from pos0 / tpos0 at rest; returns the number of recorded samples.
    vp / tvp: what the capture UAVs / the target fly; mvp: the mission's model of them."""
    np.random.seed(seed)
    n = pos0.shape[0]
    # The flown state: capture UAVs 0..n-1 and the target (index n in the histories).
    pos = pos0.copy()
    vel = np.zeros((n, 3))
    vstate = np.zeros((n, N_STATE))
    tpos = np.empty((1, 3))
    tpos[0] = tpos0
    tvel = np.zeros((1, 3))
    tstate = np.zeros((1, N_STATE))
    vehicle_init_state(vel, vstate, vp)
    vehicle_init_state(tvel, tstate, tvp)
    wind = np.zeros((n, 3))
    twind = np.zeros((1, 3))
    sig = np.full(3, gust_std)
    gtau = np.full(3, gust_tau)
    if gust_std > 0:
        wind[:] = gust_std * np.random.standard_normal((n, 3))
        twind[:] = gust_std * np.random.standard_normal((1, 3))
    # Estimator wander (n + 1, 3), from its stationary distribution.
    wander = (ekf_std[0] > 0) or (ekf_std[1] > 0) or (ekf_std[2] > 0)
    ekf = np.zeros((n + 1, 3))
    if wander:
        for i in range(n + 1):
            for k in range(3):
                ekf[i, k] = ekf_std[k] * np.random.standard_normal()
    # Position estimate error (n + 1, 3), likewise (drawn after the velocity's: runs without
    # it keep their random streams).
    pwander = (ekfp_std[0] > 0) or (ekfp_std[1] > 0) or (ekfp_std[2] > 0)
    ekfp = np.zeros((n + 1, 3))
    if pwander:
        for i in range(n + 1):
            for k in range(3):
                ekfp[i, k] = ekfp_std[k] * np.random.standard_normal()
    # Telemetry: the state `delay` old, or with a stream rate the stream's latest sample
    # at least `delay` old (each body's stream at its own phase): the last L ticks'
    # states (positions, estimated velocities).
    period = 1.0 / rate if rate > 0 else 0.0
    stream_phase = np.zeros(n + 1)
    if rate > 0:
        for m in range(n + 1):
            stream_phase[m] = period * np.random.random()
    L = int(math.floor((delay + period) / kp.dt + 1e-9)) + 2
    back = np.full(n + 1, delay / kp.dt)
    hpos = np.empty((L, n + 1, 3))
    hvel = np.empty((L, n + 1, 3))
    for q in range(L):
        hpos[q, :n] = pos
        hpos[q, n] = tpos[0]
        hvel[q] = 0.0
    head = 0
    active = np.ones(n, np.bool_)
    phase, assigned, fstate, ap_grid, ae_grid, pstate = new_state(n, kp.steps)
    cmd, centre, pred, a_p, conv, iters, sub, info = new_outputs(n)
    # what the ground station would measure: the telemetry `delay` old
    ages = np.full(n + 1, delay)
    tcmd = np.zeros((1, 3))
    fcmd = np.zeros((n, 3))
    ftcmd = np.zeros((1, 3))
    tst = initial_state(tk)
    mp = np.empty((n + 1, 3))
    mv = np.empty((n + 1, 3))
    mpos = np.empty((n, 3))
    mvel = np.empty((n, 3))
    mtpos = np.empty(3)
    mtvel = np.empty(3)
    z = np.empty(3)
    kf_x = np.zeros((n + 1, 3, 2))
    kf_p = np.zeros((n + 1, 3, 3))
    lo = np.array([kp.lo_x, kp.lo_y, kp.lo_z])
    hi = np.array([kp.hi_x, kp.hi_y, kp.hi_z])
    r_min = 2 * kp.r_s
    path[:] = 0.0
    metrics[:] = 0.0
    metrics[M_CAPTURE_TIME] = math.nan
    metrics[M_FIRST_PIPE] = math.nan
    metrics[M_WOBBLE] = math.nan
    metrics[M_HOLD_MIN_SEP] = math.nan
    min_sep = math.inf
    hold_sep = math.inf
    fail = FAIL_TIMEOUT
    iter_sum = 0.0
    iter_ticks = 0
    n_rec = 0
    ticks = int(round(t_max / kp.dt))
    hold_ticks = int(round(hold / kp.dt))
    dist = np.zeros((ticks + hold_ticks + 2, n))
    n_dist = 0
    end_tick = ticks
    captured_at = -1
    speed_sum = 0.0
    speed_max = 0.0
    speed_n = 0
    t = 0.0
    tick = 0
    while True:
        t = tick * kp.dt
        holding = captured_at >= 0
        # Separation and geofence, on the true state.
        collided = False
        for i in range(n):
            for j in range(i + 1, n + 1):
                if j < n:
                    dx = pos[i, 0] - pos[j, 0]
                    dy = pos[i, 1] - pos[j, 1]
                    dz = pos[i, 2] - pos[j, 2]
                else:
                    dx = pos[i, 0] - tpos[0, 0]
                    dy = pos[i, 1] - tpos[0, 1]
                    dz = pos[i, 2] - tpos[0, 2]
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                if d < min_sep:
                    min_sep = d
                if holding and d < hold_sep:
                    hold_sep = d
                if d < r_min:
                    metrics[M_COLLISIONS] += 1
                    collided = True
        for i in range(n):
            dist[n_dist, i] = math.sqrt((pos[i, 0] - tpos[0, 0]) ** 2
                                        + (pos[i, 1] - tpos[0, 1]) ** 2
                                        + (pos[i, 2] - tpos[0, 2]) ** 2)
        n_dist += 1
        if not holding:
            sp = math.sqrt(tvel[0, 0] ** 2 + tvel[0, 1] ** 2 + tvel[0, 2] ** 2)
            speed_sum += sp
            speed_n += 1
            speed_max = max(speed_max, sp)
        if collided:
            if not holding:
                fail = FAIL_COLLISION
            break
        breach = False
        for i in range(n):
            for a in range(3):
                if pos[i, a] < lo[a] or pos[i, a] > hi[a]:
                    breach = True
        if breach:
            if not holding:
                fail = FAIL_GEOFENCE
            break
        if tick >= end_tick:
            break
        # Measure: the state `delay` old, the velocity as the estimator has it.
        hpos[head, :n] = pos
        hpos[head, n] = tpos[0]
        if pwander:
            for m in range(n + 1):
                for a in range(3):
                    hpos[head, m, a] += ekfp[m, a]
        for i in range(n):
            for a in range(3):
                hvel[head, i, a] = vel[i, a] + ekf[i, a]
        for a in range(3):
            hvel[head, n, a] = tvel[0, a] + ekf[n, a]
        if rate > 0:
            for m in range(n + 1):
                s_m = t - delay - stream_phase[m]
                ages[m] = delay + s_m - period * math.floor(s_m / period + 1e-9)
                back[m] = ages[m] / kp.dt
        _delayed(hpos, head, back, mp)
        _delayed(hvel, head, back, mv)
        head = (head + 1) % L
        for i in range(n):
            for a in range(3):
                mpos[i, a] = mp[i, a]
                mvel[i, a] = mv[i, a]
        for a in range(3):
            mtpos[a] = mp[n, a]
            mtvel[a] = mv[n, a]
        if noise_std > 0:
            # Motion capture: noisy fixes of every body through a Kalman filter (the
            # ground station's, mission.tracking); the target's velocity is the filter's,
            # the capture UAVs' their own estimators' (PX4 fuses an IMU).
            for i in range(n + 1):
                for a in range(3):
                    z[a] = mp[i, a] + noise_std * np.random.standard_normal()
                cv_filter_step(kf_x[i], kf_p[i], z, kp.dt, KF_Q, noise_std)
                for a in range(3):
                    if i < n:
                        mpos[i, a] = kf_x[i, a, 0]
                    else:
                        mtpos[a] = kf_x[i, a, 0]
                        mtvel[a] = kf_x[i, a, 1]
        # Decide.
        captured = step_kernel(kp, mvp, t, mpos, mvel, active, mtpos, mtvel, True, phase,
                               assigned, fstate, ap_grid, ae_grid, pstate, cmd, centre, pred,
                               a_p, conv, iters, sub, info, ages)
        metrics[M_FILTERED] += info[0]
        if holding:
            metrics[M_HOLD_FILTERED] += info[0]
        else:
            iter_ticks += 1
            for i in range(n):
                iter_sum += iters[i]
                if phase[i] == PIPELINE and math.isnan(metrics[M_FIRST_PIPE]):
                    metrics[M_FIRST_PIPE] = t
        if record_every > 0 and tick % record_every == 0:
            n_rec = _record(n_rec, t, pos, tpos[0], centre, phase, rec_t, rec_pos, rec_target,
                            rec_centre, rec_phase)
        if captured and not holding:
            fail = FAIL_NONE
            metrics[M_SUCCESS] = 1.0
            metrics[M_CAPTURE_TIME] = t
            metrics[M_GAP_ERR] = gap_error(pos, active, tpos[0])

            captured_at = tick
            end_tick = tick + hold_ticks
            if hold_ticks == 0:
                break
        evader_command(kp, tk, mtpos, mtvel, mpos, mvel, active, waypoints, tst, tcmd[0])
        # Fly: PX4 regulates its estimated velocity, so the estimator's error shifts it.
        if gust_std > 0:
            gust_step_noise(wind, kp.dt, sig, gtau, np.random.standard_normal((n, 3)))
            gust_step_noise(twind, kp.dt, sig, gtau, np.random.standard_normal((1, 3)))
        if wander:
            gust_step_noise(ekf, kp.dt, ekf_std, ekf_tau, np.random.standard_normal((n + 1, 3)))
        if pwander:
            gust_step_noise(ekfp, kp.dt, ekfp_std, ekfp_tau,
                            np.random.standard_normal((n + 1, 3)))
        for i in range(n):
            for a in range(3):
                fcmd[i, a] = cmd[i, a] - ekf[i, a]
        for a in range(3):
            ftcmd[0, a] = tcmd[0, a] - ekf[n, a]
        prev = pos.copy()
        vehicle_step(pos, vel, vstate, fcmd, wind, kp.dt, vp)
        vehicle_step(tpos, tvel, tstate, ftcmd, twind, kp.dt, tvp)
        if not holding and not (captured_at >= 0):
            for i in range(n):
                dx = pos[i, 0] - prev[i, 0]
                dy = pos[i, 1] - prev[i, 1]
                dz = pos[i, 2] - prev[i, 2]
                path[i] += math.sqrt(dx * dx + dy * dy + dz * dz)
        tick += 1
    metrics[M_MIN_SEP] = min_sep
    if captured_at < 0:
        metrics[M_GAP_ERR] = gap_error(pos, active, tpos[0])
    else:
        metrics[M_HOLD_MIN_SEP] = hold_sep
    metrics[M_FAIL] = fail
    metrics[M_T_END] = t
    metrics[M_GAME_ITERS] = iter_sum / max(1.0, n * iter_ticks)
    metrics[M_TSPEED_MEAN] = speed_sum / max(1, speed_n)
    metrics[M_TSPEED_MAX] = speed_max
    # Ring wobble over the last `window` s (after the capture when it is held).
    k0 = max(0, n_dist - int(round(window / kp.dt)) - 1)
    if hold_ticks > 0 and captured_at >= 0:
        k0 = max(k0, captured_at)
    if hold_ticks > 0 and n_dist - k0 >= 2:
        worst = 0.0
        for i in range(n):
            s1 = 0.0
            for q in range(k0, n_dist):
                s1 += dist[q, i]
            mean = s1 / (n_dist - k0)
            s2 = 0.0
            for q in range(k0, n_dist):
                s2 += (dist[q, i] - mean) ** 2
            worst = max(worst, math.sqrt(s2 / (n_dist - k0)))
        metrics[M_WOBBLE] = worst
    if record_every > 0:
        n_rec = _record(n_rec, t, pos, tpos[0], centre, phase, rec_t, rec_pos, rec_target,
                        rec_centre, rec_phase)
    return n_rec


def target_vehicle(vp: np.ndarray, target) -> np.ndarray:
    """The packed vehicle the target flies: the same response, within its own capability
    (TargetParams a_max and v_max)."""
    tvp = vp.copy()
    tvp[P_A_H_MAX] = min(vp[P_A_H_MAX], target.a_max)
    tvp[P_V_H_MAX] = target.v_max
    return tvp


def run_episode(params: MissionParams, n: int, seed: int,
                options: SimOptions | None = None) -> EpisodeResult:
    """Simulate one episode of `n` capture UAVs against one target."""
    if n < 1:
        raise ValueError(f"n = {n}: need at least one capture UAV")
    opt = options or SimOptions()
    if not (0.0 <= opt.telemetry_delay <= 1.0):
        raise ValueError(f"telemetry_delay = {opt.telemetry_delay}: must be in [0, 1] s")
    if not (opt.telemetry_rate == 0.0 or 1.0 <= opt.telemetry_rate <= 1000.0):
        raise ValueError(f"telemetry_rate = {opt.telemetry_rate}: must be 0 (every tick) "
                         "or in [1, 1000] Hz")
    if opt.hold < 0 or opt.wobble_window <= 0:
        raise ValueError("hold must be >= 0 and wobble_window > 0")
    params = params.sized_for(n)
    kp = params.kernel()
    tk = target_kernel(params.target)
    vp = opt.vehicle.packed()
    tvp = target_vehicle(vp, params.target)
    mvp = params.vehicle.packed()
    pos0, tpos0 = scenario(seed, n, params, opt.min_spacing)
    t_max = opt.timeout if opt.timeout is not None else params.capture.timeout
    cap = 0
    if opt.record_every > 0:
        cap = int((t_max + opt.hold) / params.dt) // opt.record_every + 3
    path = np.zeros(n)
    metrics = np.zeros(N_METRICS)
    rec_t = np.zeros(cap)
    rec_pos = np.zeros((cap, n, 3))
    rec_target = np.zeros((cap, 3))
    rec_centre = np.zeros((cap, 3))
    rec_phase = np.zeros((cap, n), np.int64)
    k = run_episode_kernel(kp, tk, vp, tvp, mvp, waypoint_array(params.target), pos0, tpos0,
                           int(seed) % (2**32), float(t_max), float(opt.noise_std),
                           float(opt.gust_std), float(opt.gust_tau),
                           np.asarray(opt.ekf_std, float), np.asarray(opt.ekf_tau, float),
                           np.asarray(opt.ekf_pos_std, float),
                           np.asarray(opt.ekf_pos_tau, float),
                           float(opt.telemetry_delay), float(opt.telemetry_rate),
                           float(opt.hold),
                           float(opt.wobble_window), int(opt.record_every), path, metrics,
                           rec_t, rec_pos, rec_target, rec_centre, rec_phase)
    rec = opt.record_every > 0
    return EpisodeResult(
        seed=int(seed), success=bool(metrics[M_SUCCESS]),
        capture_time=float(metrics[M_CAPTURE_TIME]), path_lengths=path,
        min_separation=float(metrics[M_MIN_SEP]), collisions=int(metrics[M_COLLISIONS]),
        first_pipeline_time=float(metrics[M_FIRST_PIPE]), gap_error=float(metrics[M_GAP_ERR]),
        fail_reason=FAIL_NAMES[int(metrics[M_FAIL])], duration=float(metrics[M_T_END]),
        filtered=int(metrics[M_FILTERED]), game_iterations=float(metrics[M_GAME_ITERS]),
        ring_wobble=float(metrics[M_WOBBLE]), hold_filtered=int(metrics[M_HOLD_FILTERED]),
        hold_min_separation=float(metrics[M_HOLD_MIN_SEP]),
        target_speed_mean=float(metrics[M_TSPEED_MEAN]),
        target_speed_max=float(metrics[M_TSPEED_MAX]),
        times=rec_t[:k] if rec else None, positions=rec_pos[:k] if rec else None,
        target=rec_target[:k] if rec else None, centres=rec_centre[:k] if rec else None,
        phases=rec_phase[:k] if rec else None,
    )
