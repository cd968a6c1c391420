"""The mission step: bounded commands, phases, re-assignment, and the numpy yardstick."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.analysis.bench import bench_state
from mission.capture import LOST, PIPELINE, PURSUIT
from mission.params import MissionParams
from mission.predict import (
    N_PRED,
    predict_states,
    predictor_params,
    record_commands,
    velocity_bias,
)
from mission.step import F_K, Mission
from mission.step_reference import ReferenceStep
from mission.vehicle import VehicleModel, VehicleParams

coord = st.floats(-9, 9, allow_nan=False)
vec = st.tuples(coord, coord, st.floats(0.6, 5.4))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(vec, st.tuples(coord, coord, coord)), min_size=1, max_size=8),
       vec, st.sampled_from(["paper", "swarmcap"]), st.integers(1, 5))
def test_commands_finite_and_within_v_max(uavs, target, method, ticks):
    p = MissionParams.for_method(method)
    pos = np.array([u[0] for u in uavs])
    vel = np.clip(np.array([u[1] for u in uavs]), -5, 5)
    m = Mission(p, len(pos))
    for k in range(ticks):
        out = m.step(k * p.dt, pos, vel, np.array(target), np.array([1.0, 0.0, 0.0]))
        assert np.isfinite(out.commands).all()
        assert (np.linalg.norm(out.commands, axis=1) <= p.pipeline.v_max + 1e-9).all()
        assert np.isfinite(out.centre).all() and np.isfinite(out.predicted).all()


def test_phases_start_in_pursuit_and_the_ring_centre_leads_the_target():
    m = Mission(MissionParams(), 3)
    pos = np.array([[9.0, 0, 3], [-9.0, 0, 3], [0, 9.0, 3]])
    tvel = np.array([2.0, 0.0, 0.0])
    out = m.step(0.0, pos, np.zeros((3, 3)), np.array([0.0, 0, 3]), tvel)
    assert (out.phase == PURSUIT).all() and out.converged.all()
    # ahead of the target by its velocity over the delay the commands meet
    assert out.centre[0] == pytest.approx(2.0 * (0.02 + VehicleParams().delay_h))
    # Pursuit commands head for the target.
    assert (np.einsum("ij,ij->i", out.commands, np.array([0, 0, 3]) - pos) > 0).all()


def test_dropout_reassigns_the_rest():
    p = MissionParams()
    m = Mission(p, 4)
    a = np.arange(4) * np.pi / 2
    tpos = np.array([0.0, 0.0, 3.0])
    pos = np.stack([3 * np.cos(a), 3 * np.sin(a), np.full(4, 3.0)], 1)
    out = m.step(0.0, pos, np.zeros((4, 3)), tpos, np.zeros(3))
    assert sorted(out.assigned) == [0, 1, 2, 3]
    active = np.array([True, False, True, True])
    out = m.step(p.dt, pos, np.zeros((4, 3)), tpos, np.zeros(3), active=active)
    assert out.phase[1] == LOST and out.reassigned
    assert out.assigned[1] == -1 and sorted(out.assigned[active]) == [0, 1, 2]
    assert np.allclose(out.commands[1], 0)


@pytest.mark.parametrize("solver", ["riccati", "iterative"])
@pytest.mark.parametrize("spacing", ["paper", "equalise", "slots"])
@pytest.mark.parametrize("n", [1, 4, 16])
def test_numpy_reference_gives_the_same_commands(n, solver, spacing):
    # The reference (mission/step_reference.py) is the step without the delay
    # compensation: no prediction (for the control or the filter), no bias estimate, the
    # paper's tube term, the
    # velocity-error boost, no feed-forward through the model, half-slot spacing band.
    base = MissionParams().replace(
        game={"solver": solver}, predict=False, bias_tau=0.0, safety={"predicted": False},
        pipeline={"spacing": spacing, "tube": "paper", "k3": 2.0, "k_vel": 1.5,
                  "deficit_ff": False, "accel_ff": 0.0, "spacing_arc": 0.0})
    p, pos, vel, phase, tpos, tvel = bench_state(n, base, seed=n)
    mission = Mission(p, n)
    mission.phase[:] = phase
    mission.fstate[F_K] = n
    ref = ReferenceStep(p, n)
    for k in range(3):
        out = mission.step(k * p.dt, pos, vel, tpos, tvel)
        want = ref.step(pos, vel, phase, tpos, tvel)
        assert np.allclose(out.commands, want, atol=1e-7), np.abs(out.commands - want).max()
        pos = pos + out.commands * p.dt


def test_prediction_over_the_delay_is_exact_for_the_true_model():
    """The predictor sees each state `age` late and knows the commands sent: over age +
    delay_h it predicts what the same model flies (the commands after now cannot act
    before then), to its integration error."""
    dt, age = 0.03, 0.03
    vp = VehicleParams()
    n = 3
    rng = np.random.default_rng(2)
    truth = VehicleModel(vp, n=n)
    truth.reset(rng.uniform(-3, 3, (n, 3)))
    qp = predictor_params(vp.packed(), age)
    pstate = np.zeros((n, N_PRED))
    active = np.ones(n, bool)
    horizon = age + vp.delay_h
    hist = [(truth.pos.copy(), truth.vel.copy())]  # the state at each tick
    pending = []
    worst = naive = 0.0
    for k in range(200):
        mpos, mvel = hist[max(0, len(hist) - 2)]  # one tick (= age) old
        ppos, pvel, pint = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        predict_states(pstate, mpos, mvel, active, qp, (k - 1) * dt, horizon, ppos, pvel,
                       pint)
        if k >= 2:
            # compare with the truth at t + delay_h, stepping a copy of it forward
            fut = VehicleModel(vp, n=n)
            fut.pos, fut.vel, fut.state = truth.pos.copy(), truth.vel.copy(), truth.state.copy()
            fut.step(pending[-1], vp.delay_h)  # the last command: held, not yet acting
            worst = max(worst, np.abs(ppos - fut.pos).max(), np.abs(pvel - fut.vel).max())
            naive = max(naive, np.abs(mvel - fut.vel).max())
        cmd = rng.uniform(-3, 3, (n, 3)) if k % 10 == 0 else pending[-1]
        record_commands(pstate, active, cmd, qp, k * dt, age)
        truth.step(cmd, dt)
        pending.append(cmd)
        hist.append((truth.pos.copy(), truth.vel.copy()))
    assert worst < 1e-3  # the sub-step grids differ; the measurement is 0.67 m/s off
    assert naive > 0.5


def test_velocity_bias_is_the_estimate_minus_the_position_rate():
    dt, tau = 0.03, 0.5
    n = 2
    pstate = np.zeros((n, N_PRED))
    bias = np.array([[0.3, -0.2, 0.1], [0.0, 0.0, 0.0]])
    v = np.array([[1.0, 0.5, 0.0], [-2.0, 0.0, 0.3]])
    out = np.zeros((n, 3))
    active = np.ones(n, bool)
    for k in range(200):
        pos = v * k * dt
        velocity_bias(pstate, pos, v + bias, active, tau, dt, out)
    assert np.allclose(out, bias, atol=1e-6)
    velocity_bias(pstate, pos, v, np.array([True, False]), 0.0, dt, out)
    assert np.all(out == 0.0)


def test_the_delay_compensated_step_flies_a_delayed_vehicle_without_ringing():
    """Closed loop through the Python `Mission` (as the ground station runs it) with the
    vehicle model, telemetry a tick old: the ring around a still target settles to within
    a few cm with the compensation, and rings by a dozen cm without it."""
    def fly(params):
        n = 4
        m = Mission(params, n)
        v = VehicleModel(VehicleParams(), n=n)
        a = np.arange(n) * np.pi / 2 + 0.3
        v.reset(np.stack([2.5 * np.cos(a), 2.5 * np.sin(a), np.full(n, 3.0)], 1))
        tpos = np.array([0.0, 0.0, 3.0])
        old = (v.pos.copy(), v.vel.copy())
        d = []
        for k in range(int(25 / params.dt)):
            out = m.step(k * params.dt, old[0], old[1], tpos, np.zeros(3))
            old = (v.pos.copy(), v.vel.copy())
            v.step(out.commands, params.dt)
            d.append(np.linalg.norm(v.pos - tpos, axis=1))
        d = np.array(d[-int(10 / params.dt):])
        return float(np.sqrt(((d - d.mean(0)) ** 2).mean(0)).max())

    assert fly(MissionParams()) < 0.03
    # (Without the filter's allowance for the target braking toward a UAV closing on it:
    # that allowance brakes every inward swing and damps the ringing, to 0.006 m.)
    assert fly(MissionParams.for_method("swarmcap", predict=False, bias_tau=0.0,
                                        pipeline={"tube": "paper", "k3": 2.0,
                                                  "k_vel": 1.5, "deficit_ff": False},
                                        safety={"obstacle_accel": 0.0})) > 0.1


def test_new_vehicle_model_restarts_the_predictor():
    m = Mission(MissionParams(), 2)
    pos = np.array([[3.0, 0, 3], [-3.0, 0, 3]])
    m.step(0.0, pos, np.zeros((2, 3)), np.array([0.0, 0, 3]), np.zeros(3))
    assert m.pstate[:, -1].any() or m.pstate.any()
    m.set_params(MissionParams().replace(vehicle={"delay_h": 0.1}))
    assert not m.pstate.any()


def test_commands_the_ground_station_held_back_are_forgotten():
    """While the ground station holds, the step's commands are not flown: the predictor
    must not count them (its copy of PX4's integrator would wind up on them)."""
    from mission.vehicle import S_I

    def run(forget: bool):
        m = Mission(MissionParams(), 2)
        pos = np.array([[6.0, 0, 3], [-6.0, 0, 3]])  # far out: pursuit, full commands
        for k in range(40):  # the vehicles hover: nothing was flown
            m.step(0.03 * k, pos, np.zeros((2, 3)), np.array([0.0, 0, 3]), np.zeros(3))
            if forget:
                m.forget_commands()
        m.step(1.2, pos, np.zeros((2, 3)), np.array([0.0, 0, 3]), np.zeros(3))
        return np.abs(m.pstate[:, S_I:S_I + 3]).max()

    assert run(forget=False) > 0.2  # wound up on commands that never acted
    assert run(forget=True) < 1e-9  # restarted from the measurement, in steady flight


def test_prediction_stays_exact_on_a_stream_read_out_of_step():
    """PX4 streams its state at 50 Hz and the mission reads it at 33 Hz: each tick's
    measurement is 20-40 ms old, by turns. Each model copy is stepped to its
    measurement's time and each command acts delay_h after it was sent, so the
    prediction stays as close as with a fixed age (5.5 mm, the integration grids
    differ); a copy stepped by the tick instead (the predictor before) drifts by the
    age's changes (50 mm)."""
    dt, h, period, delay = 0.03, 0.005, 0.02, 0.02
    vp = VehicleParams()
    n = 3
    rng = np.random.default_rng(5)
    truth = VehicleModel(vp, n=n)
    truth.reset(rng.uniform(-3, 3, (n, 3)))
    phase, omega = rng.uniform(0, 6, (n, 3)), rng.uniform(1.5, 4, (n, 3))
    qp = predictor_params(vp.packed(), delay)
    synced, ticked = np.zeros((n, N_PRED)), np.zeros((n, N_PRED))
    active = np.ones(n, bool)
    stream = [(-1.0, truth.pos.copy(), truth.vel.copy())]  # (time, pos, vel) every 20 ms
    cmd = np.zeros((n, 3))
    worst = off = 0.0
    ages = set()
    for k in range(300):
        t = k * dt
        ts, mpos, mvel = [s for s in stream if s[0] <= t - delay + 1e-9][-1]
        age = t - ts
        ages.add(round(age, 3))
        got = {}
        for name, pstate, stamp in (("synced", synced, ts), ("ticked", ticked, t - delay)):
            ppos, pvel = np.empty((n, 3)), np.empty((n, 3))
            predict_states(pstate, mpos, mvel, active, qp, stamp, age + vp.delay_h, ppos,
                           pvel, np.empty((n, 3)))
            got[name] = ppos, pvel
        if k >= 10:
            fut = VehicleModel(vp, n=n)
            fut.pos, fut.vel, fut.state = truth.pos.copy(), truth.vel.copy(), truth.state.copy()
            fut.step(cmd, vp.delay_h)  # the last command: held, not yet acting
            err = {name: max(np.abs(p - fut.pos).max(), np.abs(v - fut.vel).max())
                   for name, (p, v) in got.items()}
            worst, off = max(worst, err["synced"]), max(off, err["ticked"])
        cmd = 3 * np.sin(omega * t + phase)
        record_commands(synced, active, cmd, qp, t, delay)
        record_commands(ticked, active, cmd, qp, t, delay)
        for q in range(int(round(dt / h))):
            truth.step(cmd, h)
            tq = t + (q + 1) * h
            if tq >= stream[-1][0] + period - 1e-9:
                stream.append((tq, truth.pos.copy(), truth.vel.copy()))
    assert len(ages) >= 3 and max(ages) - min(ages) > 0.015  # the ages did vary
    assert worst < 0.01, worst
    assert off > 4 * worst, (off, worst)


def test_only_the_targets_persisting_acceleration_is_fed_forward():
    """accel_coherence: a braking target's acceleration is fed forward to the ring (as
    with all of it fed forward), a target dithering at 1.3 Hz (a fleeing target in the
    ring's centre) has its dither held back."""
    base, pos, vel, phase, tpos, _ = bench_state(4, MissionParams(), seed=4)
    ring = phase == PIPELINE

    def ring_commands(pipeline, tvels):
        p = base.replace(pipeline=pipeline)
        m = Mission(p, 4)
        m.phase[:] = phase
        m.fstate[F_K] = 4
        for k, tv in enumerate(tvels):
            out = m.step(k * p.dt, pos, vel, tpos, np.array([tv, 0.0, 0.0]))
        return out.commands[ring]

    braking = [max(2.0 - 4.0 * 0.03 * max(k - 20, 0), 0.0) for k in range(32)]
    dither = [(1.0 if (k // 13) % 2 else -1.0) for k in range(60)]
    for label, tv in (("braking", braking), ("dither", dither)):
        none = ring_commands({"accel_ff": 0.0}, tv)
        whole = np.abs(ring_commands({"accel_coherence": 0.0}, tv) - none).max()
        kept = np.abs(ring_commands({}, tv) - none).max()
        assert whole > 0.3, (label, whole)
        if label == "braking":
            assert kept > 0.8 * whole, (label, kept, whole)
        else:
            assert kept < 0.4 * whole, (label, kept, whole)


def test_older_telemetry_is_predicted_further_ahead():
    """ages: a measurement older than telemetry_age moves the prediction that much
    further (each vehicle its own); ages at or under telemetry_age change nothing."""
    from mission.predict import predict_each

    p, pos, vel, phase, tpos, tvel = bench_state(4, MissionParams(), seed=4)
    outs = {}
    for label, extra in (("none", None), ("nominal", 0.0), ("late", 0.3)):
        m = Mission(p, 4)
        m.phase[:] = phase
        m.fstate[F_K] = 4
        ages = None if extra is None else np.full(5, p.telemetry_age + extra)
        outs[label] = [m.step(k * p.dt, pos, vel, tpos, tvel, ages=ages).commands
                       for k in range(3)]
    assert all(np.array_equal(a, b) for a, b in zip(outs["none"], outs["nominal"], strict=True))
    assert not np.allclose(outs["none"][-1], outs["late"][-1])
    with pytest.raises(ValueError):
        Mission(p, 4).step(0.0, pos, vel, tpos, tvel, ages=np.zeros(3))

    vp = p.vehicle.packed()
    qp = predictor_params(vp, 0.02)
    n = 2
    mpos, mvel = np.zeros((n, 3)), np.tile([1.0, 0.0, 0.0], (n, 1))
    out = [np.empty((n, 3)) for _ in range(3)]
    predict_each(np.zeros((n, N_PRED)), mpos, mvel, np.ones(n, bool), qp, np.zeros(n),
                 np.array([0.1, 0.4]), *out, np.zeros((n, 4)))
    ahead = out[0][:, 0]
    assert 0.05 < ahead[0] < 0.15 and 0.3 < ahead[1] < 0.5, ahead


def test_the_filter_plans_for_the_hold_a_late_tick_showed():
    """A ground station that missed ticks holds its commands longer than dt: after a
    tick that came 3 dt late, the separation filter brakes a closing pair harder (for
    HOLD_MEMORY s), and ticks on time plan for one dt (the simulator's case)."""
    from mission.step import HOLD_MEMORY, filter_hold

    p = MissionParams()
    pos = np.array([[0.0, -1.2, 3.0], [0.0, 1.2, 3.0]])
    vel = np.array([[0.0, 2.0, 0.0], [0.0, -2.0, 0.0]])  # closing at 4 m/s, 2.4 m apart
    tpos, tvel = np.array([6.0, 0.0, 3.0]), np.zeros(3)

    def closing(times):
        m = Mission(p, 2)
        for t in times:
            out = m.step(t, pos, vel, tpos, tvel)
        c = out.commands
        return c[0, 1] - c[1, 1], out.filtered

    on_time, k_on = closing([0.0, p.dt, 2 * p.dt])
    late, k_late = closing([0.0, 3 * p.dt, 4 * p.dt])
    assert k_on > 0 and k_late > 0
    assert late < on_time - 0.4, (late, on_time)  # opens faster

    f = np.zeros(32)
    kp = p.kernel()
    assert filter_hold(kp, 0.0, f) == kp.dt  # the first tick
    f[4] = 1.0  # started
    assert filter_hold(kp, kp.dt, f) == kp.dt
    assert filter_hold(kp, 5 * kp.dt, f) == pytest.approx(4 * kp.dt)
    ticks = np.arange(6, 6 + int(HOLD_MEMORY / kp.dt) + 3) * kp.dt  # on time again
    holds = np.array([filter_hold(kp, t, f) for t in ticks])
    remembered = ticks - 5 * kp.dt < HOLD_MEMORY
    assert np.allclose(holds[remembered], 4 * kp.dt) and remembered.sum() > 10
    assert np.allclose(holds[~remembered], kp.dt) and (~remembered).sum() >= 2
    assert filter_hold(kp, 100.0, f) == pytest.approx(0.25)  # at most MAX_HOLD


def test_late_telemetry_widens_the_separation_the_filter_keeps():
    """A vehicle whose telemetry is late may have done anything the model did not
    predict meanwhile: the filter keeps a_max late^2 more between every pair, so a
    closing pair is braked harder; telemetry on time keeps the plain margin."""
    p = MissionParams()
    pos = np.array([[0.0, -0.6, 3.0], [0.0, 0.6, 3.0]])  # 1.2 m apart, closing at 1 m/s
    vel = np.array([[0.0, 0.5, 0.0], [0.0, -0.5, 0.0]])
    tpos, tvel = np.array([6.0, 0.0, 3.0]), np.zeros(3)

    def step(age):
        m = Mission(p, 2)
        ages = np.array([age, p.telemetry_age, p.telemetry_age])
        for k in range(3):
            out = m.step(k * p.dt, pos, vel, tpos, tvel, ages=ages)
        return out.commands[0, 1] - out.commands[1, 1], out.filtered

    fresh, k_fresh = step(p.telemetry_age)
    late, k_late = step(p.telemetry_age + 0.25)
    assert k_fresh == 0 and k_late > 0
    assert late < fresh - 0.5, (late, fresh)  # opens instead of closing


def test_a_vehicle_out_of_the_mission_is_an_obstacle_at_its_velocity():
    """A vehicle the mission no longer steers (landing after a fault, heard again after a
    silence) is still avoided, and where it goes counts: one descending onto a UAV's path
    is given room that one standing still would not need."""
    p = MissionParams()
    tpos = np.array([0.0, 0.0, 3.0])

    def command(obstacle_vel):
        m = Mission(p, 2)
        pos = np.array([[2.5, 0.0, 3.0], [2.5, 0.0, 3.9]])  # c2 0.9 m above c1
        vel = np.array([[0.0, 0.0, 0.0], obstacle_vel])
        out = m.step(0.0, pos, vel, tpos, np.zeros(3), active=np.array([True, False]))
        return out.commands[0], out.filtered

    still, _ = command([0.0, 0.0, 0.0])
    down, filtered = command([0.0, 0.0, -1.5])  # PX4 landing it, fast
    assert filtered > 0 and down[2] < still[2] - 0.2  # c1 makes way below it
