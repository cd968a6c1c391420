"""The embedded swarm simulator: whole episodes in one compiled loop.

Every tick: measure (optional position noise) -> the mission step (the same
`step_kernel` the ground station runs) -> the target's strategy -> the PX4-like
vehicle model (mission.vehicle, the same one the simulated MAVLink vehicles fly) for
every capture UAV and the target, with optional wind gusts -> metrics.

A scenario (SPEC.md / paper Sec. 5.2): N capture UAVs and one target at random
positions in the arena, at rest, dt 0.03 s; fully determined by its seed.

Metrics per episode (`EpisodeResult`): success (SPEC.md's rule), capture time (s from the
start of pursuit), path length per capture UAV until capture or the end, minimum
pairwise separation (capture UAVs and target), collisions (pairs closer than 2 r_s: the
episode fails there), time of the first entry into the pipeline, the final gap error,
and why a failed episode failed.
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
from mission.vehicle import (
    N_STATE,
    P_A_MAX,
    P_V_MAX,
    VehicleParams,
    gust_step_noise,
    vehicle_init_state,
    vehicle_step,
)

FAIL_NONE, FAIL_TIMEOUT, FAIL_COLLISION, FAIL_GEOFENCE = range(4)
FAIL_NAMES = ("", "timeout", "collision", "geofence")

# Metric slots of the kernel's output.
(M_SUCCESS, M_CAPTURE_TIME, M_MIN_SEP, M_COLLISIONS, M_FIRST_PIPE, M_GAP_ERR, M_FAIL,
 M_T_END, M_FILTERED, M_GAME_ITERS) = range(10)
N_METRICS = 10


@dataclass(frozen=True)
class SimOptions:
    """What the simulated world adds on top of the mission parameters."""

    timeout: float | None = None  # s; None: the mission's capture.timeout
    noise_std: float = 0.0  # m, position measurement noise (capture UAVs and target)
    gust_std: float = 0.0  # m/s, wind gust intensity per axis (0: still air)
    gust_tau: float = 2.0  # s, gust correlation time
    record_every: int = 0  # ticks between recorded samples (0: no trajectories)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    min_spacing: float = 1.0  # m, between initial positions


@dataclass
class EpisodeResult:
    """One episode's metrics (and, if recorded, its trajectories)."""

    seed: int
    success: bool
    capture_time: float  # s, nan unless success
    path_lengths: np.ndarray  # (N,) m
    min_separation: float  # m
    collisions: int
    first_pipeline_time: float  # s, nan if never
    gap_error: float  # final max |gap - even| / even
    fail_reason: str  # "", "timeout", "collision", "geofence"
    duration: float  # s simulated
    filtered: int  # ticks x pairs the separation filter corrected
    game_iterations: float  # mean solver iterations per pursuer-tick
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
def run_episode_kernel(kp, tk, vp, tvp, waypoints, pos0, tpos0, seed, t_max, noise_std,
                       gust_std, gust_tau, record_every, path, metrics, rec_t, rec_pos,
                       rec_target, rec_centre, rec_phase):
    """One episode from pos0 / tpos0 at rest; returns the number of recorded samples."""
    np.random.seed(seed)
    n = pos0.shape[0]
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
    active = np.ones(n, np.bool_)
    phase, assigned, fstate, ap_grid, ae_grid = new_state(n, kp.steps)
    cmd, centre, pred, a_p, conv, iters, sub, info = new_outputs(n)
    tcmd = np.zeros((1, 3))
    tst = initial_state(tk)
    mpos = np.empty((n, 3))
    mtpos = np.empty(3)
    lo = np.array([kp.lo_x, kp.lo_y, kp.lo_z])
    hi = np.array([kp.hi_x, kp.hi_y, kp.hi_z])
    r_min = 2 * kp.r_s
    path[:] = 0.0
    metrics[:] = 0.0
    metrics[M_CAPTURE_TIME] = math.nan
    metrics[M_FIRST_PIPE] = math.nan
    min_sep = math.inf
    fail = FAIL_TIMEOUT
    iter_sum = 0.0
    n_rec = 0
    ticks = int(round(t_max / kp.dt))
    t = 0.0
    for tick in range(ticks + 1):
        t = tick * kp.dt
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
                if d < r_min:
                    metrics[M_COLLISIONS] += 1
                    collided = True
        if collided:
            fail = FAIL_COLLISION
            break
        breach = False
        for i in range(n):
            for a in range(3):
                if pos[i, a] < lo[a] or pos[i, a] > hi[a]:
                    breach = True
        if breach:
            fail = FAIL_GEOFENCE
            break
        if tick == ticks:
            break
        # Measure.
        for i in range(n):
            for a in range(3):
                mpos[i, a] = pos[i, a] + (noise_std * np.random.standard_normal()
                                          if noise_std > 0 else 0.0)
        for a in range(3):
            mtpos[a] = tpos[0, a] + (noise_std * np.random.standard_normal()
                                     if noise_std > 0 else 0.0)
        # Decide.
        captured = step_kernel(kp, t, mpos, vel, active, mtpos, tvel[0], True, phase,
                               assigned, fstate, ap_grid, ae_grid, cmd, centre, pred, a_p,
                               conv, iters, sub, info)
        metrics[M_FILTERED] += info[0]
        for i in range(n):
            iter_sum += iters[i]
            if phase[i] == PIPELINE and math.isnan(metrics[M_FIRST_PIPE]):
                metrics[M_FIRST_PIPE] = t
        if record_every > 0 and tick % record_every == 0:
            n_rec = _record(n_rec, t, pos, tpos[0], centre, phase, rec_t, rec_pos, rec_target,
                            rec_centre, rec_phase)
        if captured:
            fail = FAIL_NONE
            metrics[M_SUCCESS] = 1.0
            metrics[M_CAPTURE_TIME] = t
            break
        evader_command(kp, tk, tpos[0], tvel[0], pos, vel, active, waypoints, tst, tcmd[0])
        # Fly.
        if gust_std > 0:
            gust_step_noise(wind, kp.dt, sig, gtau, np.random.standard_normal((n, 3)))
            gust_step_noise(twind, kp.dt, sig, gtau, np.random.standard_normal((1, 3)))
        prev = pos.copy()
        vehicle_step(pos, vel, vstate, cmd, wind, kp.dt, vp)
        vehicle_step(tpos, tvel, tstate, tcmd, twind, kp.dt, tvp)
        for i in range(n):
            dx = pos[i, 0] - prev[i, 0]
            dy = pos[i, 1] - prev[i, 1]
            dz = pos[i, 2] - prev[i, 2]
            path[i] += math.sqrt(dx * dx + dy * dy + dz * dz)
    metrics[M_MIN_SEP] = min_sep
    metrics[M_GAP_ERR] = gap_error(pos, active, tpos[0])
    metrics[M_FAIL] = fail
    metrics[M_T_END] = t
    metrics[M_GAME_ITERS] = iter_sum / max(1.0, n * t / kp.dt)
    if record_every > 0:
        n_rec = _record(n_rec, t, pos, tpos[0], centre, phase, rec_t, rec_pos, rec_target,
                        rec_centre, rec_phase)
    return n_rec


def run_episode(params: MissionParams, n: int, seed: int,
                options: SimOptions | None = None) -> EpisodeResult:
    """Simulate one episode of `n` capture UAVs against one target."""
    if n < 1:
        raise ValueError(f"n = {n}: need at least one capture UAV")
    opt = options or SimOptions()
    params = params.sized_for(n)
    kp = params.kernel()
    tk = target_kernel(params.target)
    vp = opt.vehicle.packed()
    tvp = vp.copy()
    tvp[P_A_MAX] = min(vp[P_A_MAX], params.target.a_max)
    tvp[P_V_MAX] = params.target.v_max
    pos0, tpos0 = scenario(seed, n, params, opt.min_spacing)
    t_max = opt.timeout if opt.timeout is not None else params.capture.timeout
    cap = 0
    if opt.record_every > 0:
        cap = int(t_max / params.dt) // opt.record_every + 3
    path = np.zeros(n)
    metrics = np.zeros(N_METRICS)
    rec_t = np.zeros(cap)
    rec_pos = np.zeros((cap, n, 3))
    rec_target = np.zeros((cap, 3))
    rec_centre = np.zeros((cap, 3))
    rec_phase = np.zeros((cap, n), np.int64)
    k = run_episode_kernel(kp, tk, vp, tvp, waypoint_array(params.target), pos0, tpos0,
                           int(seed) % (2**32), float(t_max), opt.noise_std, opt.gust_std,
                           opt.gust_tau, int(opt.record_every), path, metrics, rec_t,
                           rec_pos, rec_target, rec_centre, rec_phase)
    rec = opt.record_every > 0
    return EpisodeResult(
        seed=int(seed), success=bool(metrics[M_SUCCESS]),
        capture_time=float(metrics[M_CAPTURE_TIME]), path_lengths=path,
        min_separation=float(metrics[M_MIN_SEP]), collisions=int(metrics[M_COLLISIONS]),
        first_pipeline_time=float(metrics[M_FIRST_PIPE]), gap_error=float(metrics[M_GAP_ERR]),
        fail_reason=FAIL_NAMES[int(metrics[M_FAIL])], duration=float(metrics[M_T_END]),
        filtered=int(metrics[M_FILTERED]), game_iterations=float(metrics[M_GAME_ITERS]),
        times=rec_t[:k] if rec else None, positions=rec_pos[:k] if rec else None,
        target=rec_target[:k] if rec else None, centres=rec_centre[:k] if rec else None,
        phases=rec_phase[:k] if rec else None,
    )
