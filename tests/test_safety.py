"""Separation filter: closed-loop separation, pass-through, edge cases, bounds."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from mission.predict import N_PRED, predict_states, predictor_params, record_commands
from mission.safety import (
    MARGIN,
    braking_speed,
    constraint_violations,
    filter_commands,
    predict_state,
    required_opening_accel,
    separation_filter,
)
from mission.vehicle import N_STATE, VehicleParams, vehicle_init_state, vehicle_step

R_MIN, A_MAX, V_MAX, DT = 0.3, 6.0, 5.0, 0.03


# Not cached: numba's cache does not notice when the kernels it calls change.
@njit
def _aim(p, goals, chase, active, icmd, cmd):
    """Full-speed commands at each vehicle's goal or chased vehicle (inactive: icmd)."""
    for i in range(p.shape[0]):
        if active[i]:
            g = p[chase[i]] if chase[i] >= 0 else goals[i]
            w = g - p[i]
            cmd[i] = w * (V_MAX / max(np.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2), 1e-9))
        else:
            cmd[i] = icmd[i]


@njit
def _simulate(p0, goals, chase, active, icmd, steps, tau_v, delay, a_max, tau_f, a_f, gain, t_s):
    """Closed loop: commands at v_max aimed at goals / at vehicle chase[i], through the
    filter, flown by vdot = sat((gain u + w - v_f) / tau_v, a_max) + a slow part w
    ((1 - gain) u, time constant t_s), with `delay` periods of latency; the filter sees
    the state predicted over the delay. Returns (min distance, max |out|, residual)."""
    n = p0.shape[0]
    p = p0.copy()
    v = np.zeros((n, 3))
    for i in range(n):
        if not active[i]:
            v[i] = icmd[i]
    vf = v.copy()
    vs = np.zeros((n, 3))
    cmd = np.zeros((n, 3))
    out = np.zeros((n, 3))
    pp = np.zeros((n, 3))
    pv = np.zeros((n, 3))
    buf = np.zeros((delay + 1, n, 3))
    for q in range(delay + 1):
        buf[q] = v
    sub = 6
    h = DT / sub
    dmin = 1e9
    umax = 0.0
    resid = 0
    for _ in range(steps):
        _aim(p, goals, chase, active, icmd, cmd)
        predict_state(p, v, buf[1:], tau_f, a_f, DT, pp, pv)
        separation_filter(pp, pv, cmd, active, R_MIN, a_f, V_MAX, tau_f, out, DT, MARGIN)
        resid += constraint_violations(pp, pv, out, active, R_MIN, a_f, tau_f, 1e-6, DT, MARGIN)
        for i in range(n):
            if active[i]:
                umax = max(umax, np.sqrt(out[i, 0] ** 2 + out[i, 1] ** 2 + out[i, 2] ** 2))
        for q in range(delay):
            buf[q] = buf[q + 1]
        buf[delay] = out
        u = buf[0]
        for _ in range(sub):
            for i in range(n):
                if active[i]:
                    a = (gain * u[i] - vf[i]) / tau_v
                    am = np.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2)
                    if am > a_max:
                        a *= a_max / am
                    vf[i] += h * a
                    vs[i] += h * ((1.0 - gain) * u[i] - vs[i]) / t_s
                    v[i] = vf[i] + vs[i]
                p[i] += h * v[i]
            for i in range(n):
                for j in range(i + 1, n):
                    dx = p[i] - p[j]
                    dmin = min(dmin, np.sqrt(dx[0] ** 2 + dx[1] ** 2 + dx[2] ** 2))
    return dmin, umax, resid


def _scenario(rng, kind, n):
    """Start positions (at rest, >= 0.5 m apart) and where each vehicle is sent."""
    active = np.ones(n, np.bool_)
    chase = -np.ones(n, np.int64)
    icmd = np.zeros((n, 3))
    c = rng.uniform(-5, 5, 3)
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    if kind == "head-on":  # pairs on opposite ends of random lines swap places
        half = rng.uniform(3, 15)
        k = np.arange(n)
        sign = np.where(k % 2 == 0, 1.0, -1.0)[:, None]
        p = c + dirs[k // 2] * sign * half + 0.05 * rng.normal(size=(n, 3))
        goals = c - dirs[k // 2] * sign * half
    elif kind == "crossing":  # everyone flies through the middle to the far side
        p = rng.uniform(-10, 10, (n, 3)) * [1, 1, 0.2]
        goals = -p + rng.normal(size=(n, 3))
    elif kind == "converging":  # everyone to one point, and keeps pushing into it
        p = c + dirs * rng.uniform(3, 15) * rng.uniform(0.5, 1, (n, 1))
        goals = np.tile(c, (n, 1))
    elif kind == "chasing":  # everyone aimed at another vehicle, all the time
        p = rng.uniform(-8, 8, (n, 3)) * [1, 1, 0.3]
        goals = p.copy()
        chase = (np.arange(n) + rng.integers(1, n)) % n
    elif kind == "obstacle":  # everyone aimed at an inactive vehicle, moving or not
        p = c + dirs * rng.uniform(3, 12) * rng.uniform(0.3, 1, (n, 1))
        p[0] = c
        goals = p.copy()
        chase[1:] = 0
        active[0] = False
        icmd[0] = dirs[0] * rng.uniform(0.0, 2.5)
    else:
        raise ValueError(kind)
    for _ in range(200):  # push apart any start closer than 0.5 m
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(n) * 9
        close = np.argwhere(d < 0.5)
        if close.size == 0:
            break
        p[close[:, 0]] += 0.3 * rng.normal(size=(len(close), 3))
    return p, goals, chase.astype(np.int64), active, icmd


KINDS = ["head-on", "crossing", "converging", "chasing", "obstacle"]


def _worst(kinds, sizes, seeds, *, tau_v=0.35, delay=0, a_max=A_MAX, tau_f=None, a_f=None,
           gain=1.0, t_s=1.0, seconds=8.0):
    worst, umax, resid = np.inf, 0.0, 0
    for kind in kinds:
        for n in sizes:
            for seed in range(seeds):
                rng = np.random.default_rng([n, seed, KINDS.index(kind)])
                p, goals, chase, active, icmd = _scenario(rng, kind, n)
                d, u, r = _simulate(p, goals, chase, active, icmd, int(seconds / DT), tau_v,
                                    delay, a_max, tau_f or tau_v, a_f or a_max, gain, t_s)
                worst, umax, resid = min(worst, d), max(umax, u), resid + r
    return worst, umax, resid


@pytest.mark.parametrize("kind", KINDS)
def test_aimed_at_each_other_never_closer_than_r_min(kind):
    """The filter's own model (lag 0.35 s, 6 m/s^2), 2..16 vehicles at up to 5 m/s."""
    worst, umax, resid = _worst([kind], [2, 3, 4, 6, 8, 12, 16], 6)
    assert worst >= R_MIN + MARGIN - A_MAX * DT**2  # the model-exact guarantee
    assert umax <= V_MAX * (1 + 1e-12)
    assert resid == 0  # every constraint met at every tick


def test_latency_handled_by_prediction():
    """150 ms latency and a 0.3 s lag: the filter sees the state predicted over it."""
    worst, _, _ = _worst(KINDS, [2, 5, 12], 4, tau_v=0.3, delay=5)
    assert worst >= R_MIN + MARGIN - A_MAX * DT**2


@pytest.mark.parametrize(
    "plant",
    [
        dict(tau_v=0.45, tau_f=0.35),  # vehicle slower than assumed
        dict(tau_v=0.3, tau_f=0.4),  # vehicle faster than assumed
        dict(a_max=5.0, a_f=6.0),  # weaker than assumed
        dict(gain=0.8, t_s=3.0, a_max=5.5),  # PX4-like: 20 % steady deficit, slow tail
    ],
    ids=["slower", "faster", "weaker", "px4-like"],
)
def test_model_error_stays_clear_of_r_min(plant):
    worst, _, _ = _worst(KINDS, [2, 4, 8, 16], 4, **plant)
    assert worst >= R_MIN


@njit
def _fly_fitted(p0, goals, chase, active, icmd, steps, vp, qp, horizon, age_ticks, a_f, tau_f):
    """The fitted PX4 SIH vehicle (mission.vehicle: PX4's PID behind a 0.24 s dead time)
    flown through the filter, with telemetry age_ticks old; with horizon > 0 the filter
    sees the state predicted over it (mission.predict, as the mission step does), with 0
    the telemetry as it is. Returns the closest distance."""
    n = p0.shape[0]
    p = p0.copy()
    v = np.zeros((n, 3))
    for i in range(n):
        if not active[i]:
            v[i] = icmd[i]
    state = np.zeros((n, N_STATE))
    vehicle_init_state(v, state, vp)
    pstate = np.zeros((n, N_PRED))
    hp = np.zeros((age_ticks + 1, n, 3))
    hv = np.zeros((age_ticks + 1, n, 3))
    for q in range(age_ticks + 1):
        hp[q] = p
        hv[q] = v
    cmd = np.zeros((n, 3))
    out = np.zeros((n, 3))
    wind = np.zeros((n, 3))
    pp = np.zeros((n, 3))
    pv = np.zeros((n, 3))
    pi = np.zeros((n, 3))
    dmin = 1e9
    for k in range(steps):
        mp, mv = hp[k % (age_ticks + 1)].copy(), hv[k % (age_ticks + 1)].copy()
        _aim(mp, goals, chase, active, icmd, cmd)
        if horizon > 0:
            predict_states(pstate, mp, mv, active, qp, (k - age_ticks) * DT, horizon, pp,
                           pv, pi)
            for i in range(n):
                if not active[i]:
                    pp[i] = mp[i] + horizon * mv[i]
        else:
            pp[:] = mp
            pv[:] = mv
        separation_filter(pp, pv, cmd, active, R_MIN, a_f, V_MAX, tau_f, out, DT, MARGIN)
        for i in range(n):
            if not active[i]:
                out[i] = icmd[i]
        if horizon > 0:
            record_commands(pstate, active, out, qp, k * DT, age_ticks * DT)
        for _ in range(3):
            p_old = p.copy()
            v_old = v.copy()
            vehicle_step(p, v, state, out, wind, DT / 3, vp)
            for i in range(n):
                if not active[i]:  # obstacles fly straight on
                    p[i] = p_old[i] + DT / 3 * v_old[i]
                    v[i] = v_old[i]
            for i in range(n):
                for j in range(i + 1, n):
                    dx = p[i] - p[j]
                    dmin = min(dmin, np.sqrt(dx[0] ** 2 + dx[1] ** 2 + dx[2] ** 2))
        hp[(k + 1) % (age_ticks + 1)] = p
        hv[(k + 1) % (age_ticks + 1)] = v
    return dmin


@pytest.mark.parametrize("predicted", [True, False])
def test_fitted_px4_vehicle_model(predicted):
    """The fitted PX4 SIH response behind its dead time, telemetry a tick old, the
    mission's filter settings (4.5 m/s^2, lag 0.75 s): with the state predicted over the
    delay (the mission step's default) no pair comes closer than r_min."""
    vp = VehicleParams().packed()
    age = 1
    qp = predictor_params(vp, age * DT)
    horizon = age * DT + VehicleParams().delay_h if predicted else 0.0
    worst = np.inf
    for kind in KINDS:
        for n in [2, 4, 8, 16]:
            for seed in range(4):
                p, goals, chase, active, icmd = _scenario(np.random.default_rng([seed, n]), kind, n)
                worst = min(worst, _fly_fitted(p, goals, chase, active, icmd, 270, vp, qp,
                                               horizon, age, 4.5, 0.75))
    print("closest", worst)
    if predicted:
        assert worst >= R_MIN
    else:
        assert worst >= 0.8 * R_MIN


def _random_state(rng, n, spread):
    pos = rng.uniform(-spread, spread, (n, 3))
    vel = rng.normal(size=(n, 3))
    cmd = rng.normal(size=(n, 3))
    vel *= rng.uniform(0, V_MAX, (n, 1)) / np.linalg.norm(vel, axis=1, keepdims=True)
    cmd *= rng.uniform(0, V_MAX, (n, 1)) / np.linalg.norm(cmd, axis=1, keepdims=True)
    return pos, vel, cmd


def test_far_apart_pass_unchanged():
    rng = np.random.default_rng(1)
    for n in [2, 5, 16]:
        for _ in range(20):
            pos, vel, cmd = _random_state(rng, n, 5.0)
            pos *= 40.0  # >= ~tens of metres apart
            d = np.linalg.norm(pos[:, None] - pos[None], axis=2) + np.eye(n) * 99
            if d.min() < 30.0:
                continue
            out, k = filter_commands(pos, vel, cmd)
            assert k == 0
            np.testing.assert_array_equal(out, cmd)


def test_separating_pass_unchanged():
    """Flying apart (radially out from a point, velocity = command) at any speed from
    beyond r_min + margin: nothing to correct."""
    rng = np.random.default_rng(2)
    for n in [2, 3, 8]:
        for _ in range(30):
            dirs = rng.normal(size=(n, 3))
            dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
            pos = rng.uniform(-5, 5, 3) + dirs * rng.uniform(0.6, 3.0)
            d = np.linalg.norm(pos[:, None] - pos[None], axis=2) + np.eye(n) * 99
            if d.min() < R_MIN + MARGIN + 0.01:
                continue
            vel = dirs * rng.uniform(0.1, V_MAX)  # every pair: s = -speed |d_i - d_j| < 0
            out, k = filter_commands(pos, vel, vel.copy())
            assert k == 0
            np.testing.assert_array_equal(out, vel)


def test_head_on_close_pair_is_corrected_and_counted():
    pos = np.array([[0.0, 0, 0], [2.0, 0, 0]])
    vel = np.array([[4.0, 0, 0], [-4.0, 0, 0]])
    out, k = filter_commands(pos, vel, vel.copy())
    assert k == 1
    # Too close to stop: both brake as hard as the lag model allows, equal shares.
    np.testing.assert_allclose(out[0], [4.0 - A_MAX * 0.4, 0, 0])
    np.testing.assert_allclose(out[0], -out[1])
    assert np.all(np.linalg.norm(out, axis=1) <= V_MAX)


def test_inactive_vehicle_is_obstacle_and_untouched():
    pos = np.array([[0.0, 0, 0], [1.5, 0, 0]])
    vel = np.array([[3.0, 0, 0], [0.0, 0, 0]])
    cmd = np.array([[5.0, 0, 0], [np.nan, np.nan, np.nan]])  # no command for the obstacle
    out, k = filter_commands(pos, vel, cmd, active=[True, False])
    assert k == 1
    np.testing.assert_allclose(out[0], [3.0 - A_MAX * 0.4, 0, 0])  # it brakes alone, hard
    assert np.isnan(out[1]).all()  # inactive command copied as given


def test_coincident_vehicles_finite_deterministic_push_apart():
    for n in [2, 3, 7]:
        pos = np.ones((n, 3))
        vel = np.zeros((n, 3))
        cmd = np.zeros((n, 3))
        out, k = filter_commands(pos, vel, cmd)
        out2, _ = filter_commands(pos, vel, cmd)
        assert np.isfinite(out).all()
        assert np.all(np.linalg.norm(out, axis=1) <= V_MAX * (1 + 1e-12))
        np.testing.assert_array_equal(out, out2)
        assert k == n * (n - 1) // 2
        assert out[0, 0] > 0 > out[-1, 0]  # lower index to +x


@settings(max_examples=300, deadline=None)
@given(
    n=st.integers(1, 12),
    seed=st.integers(0, 2**32 - 1),
    spread=st.sampled_from([0.0, 0.1, 0.5, 2.0, 20.0]),
    cmd_scale=st.sampled_from([0.0, 1.0, 3.0, 100.0]),
    tau=st.floats(0.01, 1.5),
    a_max=st.floats(0.5, 20.0),
)
def test_output_bounded_finite(n, seed, spread, cmd_scale, tau, a_max):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-spread, spread, (n, 3))
    if n > 2:
        pos[1] = pos[0]  # a coincident pair
    vel = rng.normal(scale=3.0, size=(n, 3))
    cmd = rng.normal(scale=cmd_scale, size=(n, 3))
    active = rng.random(n) < 0.8
    out, k = filter_commands(pos, vel, cmd, active, tau=tau, a_max=a_max)
    assert np.isfinite(out).all()
    assert np.all(np.linalg.norm(out[active], axis=1) <= V_MAX * (1 + 1e-12))
    np.testing.assert_array_equal(out[~active], cmd[~active])
    assert 0 <= k <= n * (n - 1) // 2


def test_braking_curve():
    a, dt = 3.0, DT
    for y in [0.0, 0.01, 1.0, 10.0]:
        s = braking_speed(y, a, dt)
        assert s * dt + s * s / (2 * a) == pytest.approx(y, abs=1e-12)
    assert braking_speed(-0.03, a, dt) == pytest.approx(-1.0)
    # Standing still far away needs nothing; closing fast near r_min needs braking.
    assert required_opening_accel(5.0, 0.0, 0.35, 6.0, 0.35, dt) < -12.0
    assert required_opening_accel(1.0, 5.0, 0.35, 6.0, 0.35, dt) > 0.0


def test_predict_state_is_the_lag_model():
    pos = np.zeros((2, 3))
    vel = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    pend = np.zeros((5, 2, 3))
    pend[:, 0, 0] = 0.2  # small step: unsaturated, v = 0.2 (1 - exp(-t / tau))
    pend[:, 1, 0] = 1.0  # already there: holds
    pp, pv = np.empty((2, 3)), np.empty((2, 3))
    predict_state(pos, vel, pend, 0.4, 6.0, DT, pp, pv)
    t = 5 * DT
    assert pv[0, 0] == pytest.approx(0.2 * (1 - np.exp(-t / 0.4)), rel=2e-2)
    assert pp[1, 0] == pytest.approx(t) and pv[1, 0] == pytest.approx(1.0)
    predict_state(pos, vel, pend[:0], 0.4, 6.0, DT, pp, pv)  # no latency: unchanged
    np.testing.assert_array_equal(pv, vel)


@pytest.mark.parametrize(
    "kwargs",
    [dict(active=[True]), dict(tau=0.0), dict(v_max=-1.0), dict(r_min=np.nan)],
)
def test_bad_input(kwargs):
    pos = np.zeros((2, 3))
    with pytest.raises(ValueError):
        filter_commands(pos, pos, pos, **kwargs)
    with pytest.raises(ValueError):
        filter_commands(np.zeros((2, 2)), pos, pos)
    with pytest.raises(ValueError):
        filter_commands(pos, np.full((2, 3), np.inf), pos)


def test_a_vehicle_closing_on_an_obstacle_allows_for_it_braking():
    """surge: an obstacle the filter cannot steer (the target) may brake or turn toward a
    vehicle by that much before the vehicle's command acts. A vehicle gaining on it is
    braked earlier; one keeping its place while the obstacle comes at it, or following
    it at its speed, is filtered as without the allowance."""
    from mission.safety import DT, MARGIN, constraint_violations, separation_filter

    def run(vel_uav, vel_obstacle, surge, d=1.6):
        pos = np.array([[0.0, 0.0, 3.0], [d, 0.0, 3.0]])
        vel = np.array([vel_uav, vel_obstacle], dtype=float)
        cmd = vel.copy()
        out = np.empty_like(cmd)
        active = np.array([True, False])
        k = separation_filter(pos, vel, cmd, active, 0.55, 4.5, 5.0, 0.75, out, DT, MARGIN,
                              surge)
        assert constraint_violations(pos, vel, out, active, 0.55, 4.5, 0.75, 1e-6, DT,
                                     MARGIN, surge) == 0
        if k:  # the unfiltered command misses the requirement the surge adds
            assert constraint_violations(pos, vel, cmd, active, 0.55, 4.5, 0.75, 1e-6, DT,
                                         MARGIN, surge) == 1
        return out[0, 0], k

    # Gaining on it at 1 m/s (3 against 2), 1.6 m apart: left alone without the surge.
    free, k0 = run([3.0, 0, 0], [2.0, 0, 0], 0.0)
    braked, k1 = run([3.0, 0, 0], [2.0, 0, 0], 1.0)
    assert k0 == 0 and free == 3.0 and k1 == 1 and braked < 2.9, (free, braked)
    for v_uav, v_obs in (([0.0, 0, 0], [-1.0, 0, 0]),  # it comes at a vehicle standing
                         ([2.0, 0, 0], [2.0, 0, 0])):  # followed at its own speed
        assert run(v_uav, v_obs, 0.0) == run(v_uav, v_obs, 1.0)
