"""Tests of mission.vehicle: PX4's velocity response with its delay, its bounds, the delay
line, its two call paths (njit kernel, Python class), replay and fit, the gust generator."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from mission.vehicle import (
    N_STATE,
    RING,
    S_NW,
    VehicleModel,
    VehicleParams,
    gust_init,
    gust_step,
    gust_step_noise,
    vehicle_init_state,
    vehicle_step,
)
from mission.vehicle_fit import Window, fit, load_log, replay, replay_window, window_errors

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
    return replay(VehicleParams(), t, cmd, t, vel[0])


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


def sine_response(freq, params=None, dt=DT, seconds=20.0):
    """Gain and phase (deg, in (-360, 0]) of the east velocity against a 1 m/s sine
    command sampled at each tick and held over it, in steady state."""
    m = VehicleModel(params or VehicleParams())
    m.reset(np.zeros(3))
    ts = np.arange(int(seconds / dt)) * dt
    vs = np.empty(len(ts))
    for k, t in enumerate(ts):
        m.step([np.sin(2 * np.pi * freq * t), 0.0, 0.0], dt)
        vs[k] = m.vel[0, 0]
    sel = ts > seconds / 2
    tt = ts[sel] + dt
    a = np.column_stack([np.sin(2 * np.pi * freq * tt), np.cos(2 * np.pi * freq * tt)])
    (s, c), *_ = np.linalg.lstsq(a, vs[sel], rcond=None)
    return float(np.hypot(s, c)), float(np.degrees(np.arctan2(c, s))) % -360.0


# ------------------------------------------------------------------ data reproduction


def test_replay_rms_error(log, replayed):
    # The log (a PX4 SIH step flight on the host clock, not used by the fit) holds
    # unexplained EKF wander of about 0.1 m/s east. The model scores 0.076 overall (0.092
    # east, 0.074 north, 0.058 up); the same model without its dead time and attitude
    # lag scores 0.114 (north 0.158), without PX4's integrator 0.285.
    _, _, vel = log
    err = replayed - vel
    assert np.sqrt(np.mean(err**2)) < 0.085
    assert np.all(np.sqrt(np.mean(err**2, axis=0)) < [0.10, 0.085, 0.065])
    for worse in (replace(VehicleParams(), delay_h=0.0, att_p=40.0, att_tau=0.005),
                  replace(VehicleParams(), ki_h=0.0, ki_v=0.0)):
        t, cmd, _ = log
        e = replay(worse, t, cmd, t, vel[0]) - vel
        assert np.sqrt(np.mean(e[:, 1] ** 2)) > 0.12


def test_step_shows_the_dead_time_then_two_thirds_in_one_second(log, replayed):
    t, _, vel = log
    ts, vs = step_response(np.array([0.0, 3.0, 0.0]), 8.0, 8.0)
    assert at(ts, vs[:, 1], 0.15) < 0.1  # nothing yet: delay + tilting
    assert at(ts, vs[:, 1], 1.0) == pytest.approx(1.9, abs=0.15)
    assert at(t, replayed[:, 1], START_3N + 1.0) == pytest.approx(1.9, abs=0.25)
    assert at(t, vel[:, 1], START_3N + 1.0) == pytest.approx(1.9, abs=0.25)  # the fact


def test_integrator_removes_the_drag_deficit_slowly():
    ts, vs = step_response(np.array([3.0, 0.0, 0.0]), 60.0, 60.0)
    assert 0.15 <= 1.0 - at(ts, vs[:, 0], 4.0) / 3.0 <= 0.25  # PX4 SIH: ~20 % short
    assert at(ts, vs[:, 0], 9.0) > at(ts, vs[:, 0], 4.0) + 0.15  # still creeping up
    assert at(ts, vs[:, 0], 60.0) == pytest.approx(3.0, abs=0.02)  # no steady deficit


def test_mid_step_deficit_in_replay(log, replayed):
    t, _, vel = log
    for start, axis, speed in [(START_3N, 1, 3.0), (START_2E, 0, 2.0), (START_5N, 1, 5.0)]:
        short = 1.0 - at(t, replayed[:, axis], start + 3.0) / speed
        data = 1.0 - at(t, vel[:, axis], start + 3.0) / speed
        assert short == pytest.approx(data, abs=0.06)


def test_tail_after_stop(log, replayed):
    t, _, vel = log
    for stop, axis in [(STOP_3N, 1), (STOP_1N, 1), (STOP_2E, 0), (STOP_5N, 1)]:
        for when in (1.0, 2.0, 4.0):
            model, data = at(t, replayed[:, axis], stop + when), at(t, vel[:, axis], stop + when)
            assert model == pytest.approx(data, abs=0.15), (stop, when)


@pytest.mark.parametrize("freq, gain, phase", [(0.5, 0.47, -93.0), (1.0, 0.24, -158.0)])
def test_frequency_response_has_px4s_phase_lag(freq, gain, phase):
    # PX4 SIH's chirps (against the held command, half a tick later than the sine): 0.48 /
    # -89 deg at 0.5 Hz, 0.26 / -152 deg at 1 Hz. Without the dead time the phase at
    # 1 Hz is about 20 deg short (the old model: -135 deg against the held command).
    g, p = sine_response(freq)
    assert g == pytest.approx(gain, abs=0.03)
    assert p == pytest.approx(phase, abs=6.0)
    _, p_fast = sine_response(freq, replace(VehicleParams(), delay_h=0.0, att_p=40.0,
                                            att_tau=0.005))
    assert p_fast > p + 20.0


def test_vertical_is_faster_than_horizontal():
    ts, vs = step_response(np.array([0.0, 0.0, 1.0]), 6.0, 6.0)
    assert at(ts, vs[:, 2], 0.3) > 0.5
    assert at(ts, vs[:, 2], 2.0) == pytest.approx(1.0, abs=0.08)


# ------------------------------------------------------------------- the delay line


def test_delay_is_a_pure_shift_of_the_command():
    """A vehicle with delay d flown by c_k acts as one without delay flown by c_{k - d/dt}."""
    rng = np.random.default_rng(3)
    cmds = rng.uniform(-4, 4, (200, 3))
    slow = replace(VehicleParams(), delay_h=2 * DT, delay_v=2 * DT)
    fast = replace(VehicleParams(), delay_h=0.0, delay_v=0.0)
    a, b = VehicleModel(slow), VehicleModel(fast)
    a.reset(np.zeros(3))
    b.reset(np.zeros(3))
    for k in range(200):
        a.step(cmds[k], DT)
        b.step(cmds[k - 2] if k >= 2 else np.zeros(3), DT)
    assert np.allclose(a.vel, b.vel, atol=1e-9) and np.allclose(a.pos, b.pos, atol=1e-9)


def test_a_command_inside_a_substep_is_weighted_by_its_time():
    # The same flight stepped at 0.03 s and at 0.01 s (commands held over 0.03 s) agree,
    # although the delay (0.0401 s) puts the changes inside the coarse sub-steps.
    rng = np.random.default_rng(4)
    cmds = rng.uniform(-3, 3, (150, 3))
    a, b = VehicleModel(), VehicleModel()
    a.reset(np.zeros(3))
    b.reset(np.zeros(3))
    for k in range(150):
        a.step(cmds[k], DT)
        for _ in range(3):
            b.step(cmds[k], DT / 3)
    assert np.allclose(a.vel, b.vel, atol=1e-9)


def test_repeated_commands_use_one_slot_and_overflow_is_harmless():
    m = VehicleModel()
    m.reset(np.zeros(3))
    for k in range(300):  # 100 Hz steps, a new command every third
        m.step([1.0 + (k // 3) % 7, 0.0, 0.0], 0.01)
    assert int(m.state[0, S_NW]) == 1 + 100
    long = VehicleModel(replace(VehicleParams(), delay_h=0.5, delay_v=0.5))
    long.reset(np.zeros(3))
    for k in range(400):  # 0.5 s is 100 changes at 200 Hz: more than the ring holds
        long.step([np.sin(k), np.cos(k), 0.0], 0.005)
    assert RING < 100 and np.isfinite(long.vel).all() and np.isfinite(long.state).all()


def test_all_zero_state_is_rest():
    m = VehicleModel()
    m.pos[:] = [1.0, 2.0, 3.0]
    for _ in range(50):
        m.step(np.zeros(3), DT)
    assert np.allclose(m.vel, 0.0) and np.allclose(m.pos, [1.0, 2.0, 3.0])
    m.state[:] = 0.0  # as the simulated autopilot resets it on the ground
    for _ in range(40):
        m.step([0.0, 1.0, 0.0], DT)
    assert 0.3 < m.vel[0, 1] < 1.0


def test_replay_history_fills_the_delay_line():
    # A replay starting 0.1 s after a step command (delay 0.2 s): with the commands before
    # the start in the delay line, the step acts 0.1 s into the replay; without, the
    # command is taken as sent at the start and acts 0.2 s in.
    p = replace(VehicleParams(), delay_h=0.2)
    t_cmd = np.arange(0, 2.0, DT)
    cmd = np.zeros((len(t_cmd), 3))
    cmd[t_cmd >= 0.99, 0] = 3.0
    t_out = np.arange(1.1, 1.6, 0.01)
    with_h = replay(p, t_cmd, cmd, t_out, np.zeros(3))
    without = replay(p, t_cmd, cmd, t_out, np.zeros(3), history=False)
    assert with_h[t_out < 1.19, 0].max() == 0.0 and with_h[t_out > 1.25, 0].min() > 0.0
    assert without[t_out < 1.29, 0].max() == 0.0
    assert without[t_out > 1.35, 0].min() > 0.0


# ---------------------------------------------------------------------------- bounds


@st.composite
def flights(draw):
    a_h = draw(st.floats(0.5, 12.0))
    v_h = draw(st.floats(0.5, 8.0))
    params = replace(VehicleParams(), a_h_max=a_h, v_h_max=v_h)
    legs = draw(st.lists(st.tuples(
        st.lists(st.floats(-2.0 * v_h, 2.0 * v_h), min_size=3, max_size=3),
        st.sampled_from([0.005, 0.03, 0.1, 0.4]),
        st.integers(1, 40)), min_size=1, max_size=8))
    return params, legs


@settings(max_examples=40, deadline=None)
@given(flights())
def test_tilt_bound_and_command_clamps(flight):
    params, legs = flight
    m = VehicleModel(params)
    clamped = VehicleModel(params)
    m.reset(np.zeros(3))
    clamped.reset(np.zeros(3))
    for cmd, dt, n in legs:
        c = np.asarray(cmd, float)
        h = np.hypot(c[0], c[1])
        cc = c.copy()
        if h > params.v_h_max:
            cc[:2] *= params.v_h_max / h
        cc[2] = min(max(cc[2], -params.v_dn_max), params.v_up_max)
        for _ in range(n):
            m.step(c, dt)
            clamped.step(cc, dt)
            # the thrust follows the bounded PID output through the attitude loop
            assert np.hypot(m.state[0, 6], m.state[0, 7]) <= params.a_h_max * 1.05 + 1e-9
    assert np.allclose(m.vel, clamped.vel, atol=1e-9)  # the clamp is PX4's, on the command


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
    vel0 = rng.uniform(-1.4, 1.4, (n, 3))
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
    with pytest.raises(ValueError, match="clamps"):
        m.reset(np.zeros(3), vel=[0.0, 0.0, 4.0])


def test_steady_wind_is_integrated_out():
    m = VehicleModel()
    m.reset(np.zeros(3))
    peak = 0.0
    for _ in range(int(60 / DT)):
        m.step(np.zeros(3), DT, wind=[2.0, 0.0, 1.0])
        peak = max(peak, m.vel[0, 0])
    assert 0.3 < peak < 1.0  # blown downwind (drag against the P gain)...
    assert abs(m.vel[0, 0]) < 0.05 and abs(m.vel[0, 2]) < 0.05  # ...then held
    assert m.pos[0, 0] > 0.5


# ---------------------------------------------------------------- params, fit, gusts


@pytest.mark.parametrize("field, value", [
    ("att_tau", 0.0), ("delay_h", -0.01), ("delay_v", 0.6), ("a_h_max", -1.0),
    ("att_p", float("nan")), ("v_h_max", float("inf")), ("gain", 0.0), ("drag_h", "1"),
])
def test_params_validation(field, value):
    with pytest.raises(ValueError, match=rf"{field} = .*must be"):
        replace(VehicleParams(), **{field: value})


def test_params_pack_roundtrip_and_variant():
    p = replace(VehicleParams(), delay_h=0.1, gain=0.9)
    assert VehicleParams.from_packed(p.packed()) == p
    q = p.variant(lag=1.5, delay=0.06, gain=0.8)
    assert q.att_p == pytest.approx(p.att_p / 1.5) and q.att_tau == pytest.approx(1.5 * p.att_tau)
    assert q.lag_v == pytest.approx(1.5 * p.lag_v) and q.delay_h == pytest.approx(0.16)
    assert q.gain == pytest.approx(0.72) and q.dead_time > p.dead_time + 0.06


def test_fit_recovers_the_model_from_px4_nominal(log):
    # From PX4's nominal values (SIH drag 1, MC_ROLL_P 4, MPC_Z_VEL_I_ACC 2, SIH_T_TAU
    # 0.05) on the step log: the data fix the dead time delay_h + 1/att_p (0.26 s here,
    # 0.24 s on the system-identification flight), not its split.
    t, cmd, vel = log
    start = replace(VehicleParams(), drag_h=1.0, att_p=4.0, att_tau=0.07, delay_h=0.05,
                    ki_v=2.0, lag_v=0.05, delay_v=0.03)
    got, groups = fit([Window(t, cmd, t, vel)], start)
    want = VehicleParams()
    assert got.drag_h == pytest.approx(want.drag_h, rel=0.05)
    assert got.dead_time == pytest.approx(want.dead_time, abs=0.04)
    assert got.lag_v == pytest.approx(want.lag_v, rel=0.1)
    assert got.ki_v == pytest.approx(want.ki_v, rel=0.15)
    assert all(g.rms_after < g.rms_before for g in groups)
    assert got.kp_h == want.kp_h and got.a_h_max == want.a_h_max  # not free


def test_window_warm_up_and_errors(log):
    t, cmd, vel = log
    i0, i1 = np.searchsorted(t, [START_2E - 3.0, START_2E + 3.0])
    cold = Window(t, cmd, t[i0:i1], vel[i0:i1])
    warm = Window(t, cmd, t[i0:i1], vel[i0:i1], n_warm=20)
    assert len(replay_window(VehicleParams(), warm)) == i1 - i0 - 20
    e = window_errors(VehicleParams(), [Window(t, cmd, t, vel, axes=(0, 1))])
    assert np.isnan(e[:, 2]).all() and np.isfinite(e[:, :2]).all()
    assert np.isfinite(replay_window(VehicleParams(), cold)).all()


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


# ------------------------------------------------------------ swarmcap fit (the tool)


def _flight_record(params, seconds=40.0, dt=DT, age=0.015, seed=0, link=0.0):
    """What a recording holds of one vehicle flown by `params`: every tick's command and
    the telemetry the tick used (`age` old), as gcs.log.reader.Recording arrays; over a
    link `link` s slow each way (commands arrive that late, telemetry is that much older
    than its age shows; link_rtt holds the round trip, as a flight measures it)."""
    from types import SimpleNamespace

    rng = np.random.default_rng(seed)
    m = VehicleModel(params)
    m.reset([0.0, 0.0, 3.0])
    k = int(seconds / dt)
    t = np.arange(k) * dt
    cmd = np.zeros((k, 1, 3))
    vel = np.zeros((k, 1, 3))
    fine = 0.005
    hist_t, hist_v = [0.0], [m.vel[0].copy()]
    c = np.zeros(3)
    for i in range(k):
        if i % 20 == 0:
            c = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-1, 1)])
        # the telemetry of this tick: the state `age` (+ the link) s ago
        vel[i, 0] = [np.interp(t[i] - age - link, hist_t, np.asarray(hist_v)[:, a])
                     for a in range(3)]
        cmd[i, 0] = c
        for _ in range(int(round(dt / fine))):
            sent = int(np.floor((hist_t[-1] - link) / dt + 1e-9))  # the tick whose command
            m.step(cmd[sent, 0] if sent >= 0 else np.zeros(3), fine)  # has arrived
            hist_t.append(hist_t[-1] + fine)
            hist_v.append(m.vel[0].copy())
    return SimpleNamespace(names=["c1"], captures=["c1"], dt=dt, t=t, command=cmd,
                           velocity=vel, link_age=np.full((k, 1), age - 0.005),
                           link_rtt=np.full((k, 1), 2 * link) if link else None,
                           flight_mode=[["OFFBOARD"]] * k, armed=np.ones((k, 1), bool))


def test_swarmcap_fit_recovers_a_vehicle_from_its_recording(tmp_path):
    from gcs.analysis.fit import recording_windows, vehicle_toml
    from gcs.config import load_vehicle

    truth = replace(VehicleParams(), drag_h=0.7, att_p=3.5, delay_h=0.08, lag_v=0.06)
    rec = _flight_record(truth)
    wins = recording_windows(rec, warm=2.0)
    assert len(wins) > 15 and all(w.n_warm > 0 for w in wins)
    got, groups = fit(wins, VehicleParams(), stride=2)
    assert got.drag_h == pytest.approx(0.7, rel=0.1)
    assert got.dead_time == pytest.approx(truth.dead_time, abs=0.02)
    assert got.lag_v == pytest.approx(0.06, rel=0.25)
    assert all(g.rms_after < 0.3 * g.rms_before for g in groups)
    f = tmp_path / "vehicle.toml"
    f.write_text(vehicle_toml(got, "test"))
    assert load_vehicle(f) == got  # what swarmcap sim --vehicle reads
    # windows skip what we did not fly (no command, or not offboard)
    rec.flight_mode = [["POSCTL"] if 300 <= i < 700 else ["OFFBOARD"] for i in range(len(rec.t))]
    fewer = recording_windows(rec, warm=2.0)
    assert 0 < len(fewer) < len(wins)
    assert all(not (300 * DT - 1.0 < w.t_out[-1] and w.t_out[0] < 700 * DT) for w in fewer)


def test_swarmcap_fit_takes_the_measured_link_out_of_the_vehicle():
    """A flight over a link 0.06 s slow each way: with its round trip recorded
    (link_rtt, what a flight measures with TIMESYNC) the fit finds the vehicle's own dead
    time; without it the link's 0.12 s is folded into the vehicle (and the ground
    station, which adds the round trip it measures to every age, would count it twice)."""
    from gcs.analysis.fit import recording_windows

    truth = replace(VehicleParams(), delay_h=0.08)
    rec = _flight_record(truth, seconds=30.0, link=0.06)
    got, _ = fit(recording_windows(rec, warm=2.0), VehicleParams(), stride=2)
    assert got.dead_time == pytest.approx(truth.dead_time, abs=0.02)
    rec.link_rtt = None
    folded, _ = fit(recording_windows(rec, warm=2.0), VehicleParams(), stride=2)
    assert folded.dead_time == pytest.approx(truth.dead_time + 0.12, abs=0.03)


def test_swarmcap_fit_report_names_every_axis():
    from gcs.analysis.fit import FitReport, format_report

    p = VehicleParams()
    q = replace(p, drag_h=0.8)
    from mission.vehicle_fit import GroupFit

    r = FitReport(["a.mcap"], p, q, [GroupFit(q, ("drag_h",), (0, 1), 0.2, 0.1, 100),
                                     GroupFit(q, ("ki_v",), (2,), 0.1, 0.1, 50, ("ki_v",))],
                  12, ["c1"], np.array([0.2, 0.2, 0.1]), np.array([0.1, 0.1, 0.1]), 3.0, 3.0)
    text = format_report(r)
    for word in ("east", "north", "up", "drag_h", "1.026 ->", "0.8", "not identified"):
        assert word in text


def test_the_reports_model_check_tells_the_flown_model_from_another():
    from dataclasses import asdict

    from gcs.analysis.model_check import check_model

    truth = replace(VehicleParams(), delay_h=0.12, drag_h=0.7)
    rec = _flight_record(truth, seconds=30.0)
    rec.config = {}
    good, bad = check_model(rec, truth), check_model(rec, VehicleParams())
    assert good.n_windows >= 4 and set(good.windows) == {"c1"}
    assert good.rms[:2].max() < 0.03 and bad.rms[:2].min() > 3 * good.rms[:2].max()
    assert check_model(rec).source.startswith("the default")
    rec.config = {"mission": {"vehicle": asdict(truth)}}  # what the mission predicted with
    c = check_model(rec)
    assert c.source == "the recording's own model" and c.params == truth
