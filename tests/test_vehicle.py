"""Tests of mission.vehicle: the PX4-calibrated velocity response, its bounds, its two
call paths (njit kernel, Python class), the fit and the gust generator."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from mission.vehicle import (
    N_STATE,
    VehicleModel,
    VehicleParams,
    fit,
    gust_init,
    gust_step,
    gust_step_noise,
    load_log,
    replay,
    vehicle_init_state,
    vehicle_step,
)

LOG = Path(__file__).parent / "data" / "px4-sih-velocity-steps.csv"
DT = 0.03  # the mission's control period
# Command changes in the log (s) and what held before each.
STOP_3N, STOP_1N, STOP_2E, STOP_5N = 8.018, 20.001, 31.011, 42.026
START_3N, START_1N, START_2E, START_5N = 0.0, 14.006, 25.026, 36.029


@pytest.fixture(scope="module")
def log():
    return load_log(LOG)


@pytest.fixture(scope="module")
def replayed(log):
    t, cmd, vel = log
    return replay(VehicleParams(), t, cmd, vel[0])


def step_response(cmd, hold, total, params=None, dt=DT):
    """Times and velocities of one vehicle from rest: cmd for `hold` s, then zero."""
    m = VehicleModel(params or VehicleParams())
    m.reset(np.zeros(3))
    n = int(round(total / dt))
    ts = (np.arange(n) + 1) * dt
    vs = np.empty((n, 3))
    for k in range(n):
        m.step(cmd if k * dt < hold - 1e-9 else np.zeros(3), dt)
        vs[k] = m.vel[0]
    return ts, vs


def at(t, series, when):
    return float(np.interp(when, t, series))


# ------------------------------------------------------------------ data reproduction


def test_replay_rms_error(log, replayed):
    # Thresholds: the log's own unexplained wander bounds any deterministic model (east
    # velocity 0.097 m/s rms while commanded 0 for 24 s, vertical 0.040 m/s). The fitted
    # model scores 0.071 overall (0.092 east, 0.058 north, 0.056 up); a lag without the
    # integrator scores 0.13 (north 0.18), a plain first-order lag 0.22. The limits leave
    # about 10 % margin for library drift and fail both simpler structures.
    _, _, vel = log
    err = replayed - vel
    assert np.sqrt(np.mean(err**2)) < 0.08
    per_axis = np.sqrt(np.mean(err**2, axis=0))
    assert np.all(per_axis < [0.10, 0.07, 0.065]), per_axis


def test_step_reaches_two_thirds_in_one_second(log, replayed):
    t, _, vel = log
    ts, vs = step_response(np.array([0.0, 3.0, 0.0]), 8.0, 8.0)
    assert at(ts, vs[:, 1], 1.0) == pytest.approx(1.9, abs=0.25)
    assert at(t, replayed[:, 1], START_3N + 1.0) == pytest.approx(1.9, abs=0.25)
    assert at(t, vel[:, 1], START_3N + 1.0) == pytest.approx(1.9, abs=0.25)  # the fact


@pytest.mark.parametrize("speed", [1.0, 3.0, 5.0])
def test_mid_step_deficit(speed):
    ts, vs = step_response(np.array([speed, 0.0, 0.0]), 8.0, 8.0)
    for when in (3.0, 4.0, 5.0, 6.0):  # the middle of the hold
        short = 1.0 - at(ts, vs[:, 0], when) / speed
        assert 0.05 <= short <= 0.25, (when, short)


def test_mid_step_deficit_in_replay(log, replayed):
    t, _, vel = log
    for start, axis, speed in [(START_3N, 1, 3.0), (START_2E, 0, 2.0), (START_5N, 1, 5.0)]:
        short = 1.0 - at(t, replayed[:, axis], start + 3.0) / speed
        data = 1.0 - at(t, vel[:, axis], start + 3.0) / speed
        assert 0.05 <= short <= 0.25
        assert short == pytest.approx(data, abs=0.05)


def test_tail_after_stop(log, replayed):
    t, _, vel = log
    # 1 s after the stops of the 1 and 2 m/s holds (data 0.35, 0.54 m/s).
    for stop, axis in [(STOP_1N, 1), (STOP_2E, 0)]:
        assert 0.2 <= at(t, replayed[:, axis], stop + 1.0) <= 0.6
    # After the 3 m/s hold the log has 0.69 m/s at 1 s, then 0.2-0.6 m/s for seconds.
    for when in (1.5, 2.0, 3.0, 4.0, 5.0):
        assert 0.2 <= at(t, replayed[:, 1], STOP_3N + when) <= 0.6
    # And the model's tail follows the data at every stop.
    for stop, axis in [(STOP_3N, 1), (STOP_1N, 1), (STOP_2E, 0), (STOP_5N, 1)]:
        for when in (1.0, 2.0, 4.0):
            model, data = at(t, replayed[:, axis], stop + when), at(t, vel[:, axis], stop + when)
            assert model == pytest.approx(data, abs=0.15), (stop, when)


def test_clean_step_tail():
    ts, vs = step_response(np.array([0.0, 2.0, 0.0]), 6.0, 12.0)
    assert 0.2 <= at(ts, vs[:, 1], 7.0) <= 0.6
    assert at(ts, vs[:, 1], 12.0) > 0.1  # still creeping 6 s later


def test_vertical_tracks_without_deficit():
    ts, vs = step_response(np.array([0.0, 0.0, 1.0]), 6.0, 6.0)
    assert at(ts, vs[:, 2], 1.0) == pytest.approx(1.0, abs=0.05)
    assert at(ts, vs[:, 2], 0.3) > 0.5  # faster than the horizontal response


# ---------------------------------------------------------------------------- bounds


@st.composite
def flights(draw):
    a_max = draw(st.floats(0.5, 12.0))
    v_max = draw(st.floats(0.5, 8.0))
    params = replace(VehicleParams(), a_max=a_max, v_max=v_max)
    legs = draw(
        st.lists(
            st.tuples(
                st.lists(st.floats(-2.0 * v_max, 2.0 * v_max), min_size=3, max_size=3),
                st.lists(st.floats(-6.0, 6.0), min_size=3, max_size=3),
                st.sampled_from([0.005, 0.03, 0.1, 0.4]),
                st.integers(1, 40),
            ),
            min_size=1,
            max_size=8,
        )
    )
    return params, legs


@settings(max_examples=60, deadline=None)
@given(flights())
def test_acceleration_and_speed_bounds(flight):
    params, legs = flight
    m = VehicleModel(params, n=1)
    m.reset(np.zeros(3))
    for cmd, wind, dt, n in legs:
        for _ in range(n):
            v0 = m.vel[0].copy()
            m.step(cmd, dt, wind=wind)
            v1 = m.vel[0]
            assert np.linalg.norm(v1 - v0) / dt <= params.a_max * (1 + 1e-9)
            assert np.linalg.norm(v1) <= params.v_max * (1 + 1e-12)
            assert np.linalg.norm(m.acc[0]) <= params.a_max * (1 + 1e-9)


# --------------------------------------------------------------------- two call paths


@njit
def _fly(pos, vel, state, cmds, winds, dt, p):
    # Another njit caller: proves the kernel composes inside numba loops.
    for k in range(cmds.shape[0]):
        vehicle_step(pos, vel, state, cmds[k], winds[k], dt, p)


def test_kernel_and_class_identical():
    rng = np.random.default_rng(7)
    n, steps = 5, 300
    cmds = rng.uniform(-6, 6, (steps, n, 3))
    winds = rng.normal(0, 2, (steps, n, 3))
    pos0 = rng.uniform(-10, 10, (n, 3))
    vel0 = rng.uniform(-2, 2, (n, 3))
    p = VehicleParams()

    pos, vel, state = pos0.copy(), vel0.copy(), np.zeros((n, N_STATE))
    vehicle_init_state(vel, state, p.packed())
    _fly(pos, vel, state, cmds, winds, DT, p.packed())

    together = VehicleModel(p, n=n)
    together.reset(pos0, vel0)
    singles = [VehicleModel(p) for _ in range(n)]
    for i, s in enumerate(singles):
        s.reset(pos0[i], vel0[i])
    for k in range(steps):
        together.step(cmds[k], DT, wind=winds[k])
        for i, s in enumerate(singles):
            s.step(cmds[k, i], DT, wind=winds[k, i])

    assert np.array_equal(together.pos, pos) and np.array_equal(together.vel, vel)
    assert np.array_equal(together.state, state)
    assert np.array_equal(np.vstack([s.pos for s in singles]), pos)
    assert np.array_equal(np.vstack([s.vel for s in singles]), vel)


def test_substeps_are_accurate():
    cmd = np.array([3.0, 0.0, 1.0])
    tf, vf = step_response(cmd, 6.0, 9.0, dt=0.001)
    for dt in (0.03, 0.3):
        tc, vc = step_response(cmd, 6.0, 9.0, dt=dt)
        idx = np.searchsorted(tf, tc - 1e-9)
        assert np.abs(vc - vf[idx]).max() < 0.02 * 3.0, dt


def test_reset_holds_steady_flight():
    m = VehicleModel()
    m.reset([1.0, 2.0, 3.0], vel=[2.0, -1.0, 0.5])
    for _ in range(100):
        m.step([2.0, -1.0, 0.5], DT)
    assert np.allclose(m.vel[0], [2.0, -1.0, 0.5], atol=1e-9)
    assert np.allclose(m.pos[0], np.array([1.0, 2.0, 3.0]) + 3.0 * np.array([2.0, -1.0, 0.5]))


def test_steady_wind_is_integrated_out():
    p = VehicleParams()
    m = VehicleModel(p)
    m.reset(np.zeros(3))
    peak = 0.0
    for _ in range(int(60 / DT)):
        m.step(np.zeros(3), DT, wind=[2.0, 0.0, 2.0])
        peak = max(peak, m.vel[0, 0])
    assert peak == pytest.approx(p.deficit_h * 2.0, rel=0.3)  # blown downwind...
    assert abs(m.vel[0, 0]) < 0.05  # ...then held by the integrator
    assert m.pos[0, 0] > 0.5
    assert m.vel[0, 2] == 0.0  # no vertical drag fitted: vertical wind has no effect


# ---------------------------------------------------------------- params, fit, gusts


@pytest.mark.parametrize(
    "field, value",
    [
        ("tau_h", 0.0),
        ("deficit_v", -0.1),
        ("deficit_h", 1.0),
        ("lag_h", float("nan")),
        ("a_max", -1.0),
        ("v_max", float("inf")),
        ("t_int_h", 0.0),
        ("tau_v", "1"),
    ],
)
def test_params_validation(field, value):
    with pytest.raises(ValueError, match=rf"{field} = .*must be .*in \["):
        replace(VehicleParams(), **{field: value})


def test_params_pack_roundtrip():
    p = replace(VehicleParams(), t_int_v=float("inf"))
    assert VehicleParams.from_packed(p.packed()) == p


def test_fit_returns_defaults():
    got, want = fit(LOG), VehicleParams()
    for name in ("tau_h", "lag_h", "tau_v", "lag_v", "t_int_h"):
        assert getattr(got, name) == pytest.approx(getattr(want, name), rel=0.03), name
    for name in ("deficit_h", "deficit_v"):
        assert getattr(got, name) == pytest.approx(getattr(want, name), abs=0.01), name
    # Weakly identified (flat cost valleys): t_int_v 5-20 s, a_max 4.6-5.0 m/s^2.
    assert got.t_int_v == pytest.approx(want.t_int_v, rel=0.15)
    assert got.a_max == pytest.approx(want.a_max, rel=0.05)
    assert got.v_max == want.v_max


def test_load_log_converts_ned_to_enu(log):
    t, cmd, vel = log
    i = np.searchsorted(t, START_2E + 3.0)
    assert cmd[i].tolist() == [2.0, 0.0, 1.0]  # 2 m/s east, 1 m/s up (cmd_vd = -1)
    assert vel[i, 2] > 0.8


@njit
def _gusts(w, steps, dt, sigma, tau, rng):
    out = np.empty((steps,) + w.shape)
    for k in range(steps):
        gust_step(w, dt, sigma, tau, rng)
        out[k] = w
    return out


def test_gust_statistics():
    sigma, tau = np.array([1.0, 1.0, 0.4]), np.array([2.0, 2.0, 0.5])
    rng = np.random.default_rng(11)
    w = np.zeros((64, 3))
    gust_init(w, sigma, rng)
    out = _gusts(w, 10000, DT, sigma, tau, rng)
    assert np.allclose(out.reshape(-1, 3).std(axis=0), sigma, rtol=0.05)
    x = out - out.mean(axis=0)
    rho = (x[1:] * x[:-1]).sum(axis=(0, 1)) / (x * x).sum(axis=(0, 1))
    assert np.allclose(-DT / np.log(rho), tau, rtol=0.05)  # correlation time
    lag = int(round(2.0 / DT))
    rho_tau = (x[lag:, :, 0] * x[:-lag, :, 0]).sum() / (x[:, :, 0] ** 2).sum()
    assert rho_tau == pytest.approx(np.exp(-1.0), abs=0.05)


def test_gusts_seeded_and_noise_form_agree():
    sigma, tau = np.array([1.0, 0.5, 0.2]), np.array([3.0, 1.0, 1.0])
    a = _gusts(np.zeros((4, 3)), 50, DT, sigma, tau, np.random.default_rng(5))
    b = _gusts(np.zeros((4, 3)), 50, DT, sigma, tau, np.random.default_rng(5))
    assert np.array_equal(a, b)
    rng = np.random.default_rng(5)
    w = np.zeros((4, 3))
    for k in range(50):
        xi = np.empty((4, 3))
        for j in range(3):  # gust_step draws axis-major
            xi[:, j] = rng.standard_normal(4)
        gust_step_noise(w, DT, sigma, tau, xi)
        assert np.allclose(w, a[k])
