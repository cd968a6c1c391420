"""The target filter (mission.tracking): consistency, convergence on a moving body, gating."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from mission.tracking import TargetFilter, cv_process_noise, cv_transition


def test_model_matrices():
    F = cv_transition(0.5)
    assert F[0, 3] == 0.5 and F[3, 0] == 0.0 and np.allclose(np.diag(F), 1)
    Q = cv_process_noise(0.1, 2.0)
    assert Q[0, 0] == pytest.approx(2.0 * 0.1**3 / 3) and Q[0, 3] == pytest.approx(0.01)
    assert np.all(np.linalg.eigvalsh(Q) > 0)


def test_nees_is_consistent_on_the_model_with_irregular_intervals():
    """Truth drawn from the filter's own model (white acceleration, irregular dt, missed
    frames): the mean normalised estimation error squared is the state dimension (6),
    within the chi-square 99 % band of the runs."""
    rng = np.random.default_rng(1)
    q, r, runs, steps = 4.0, 0.002, 40, 300
    nees = np.zeros((runs, steps))
    for k in range(runs):
        f = TargetFilter(q=q, r=r, gate=None)
        x = np.concatenate([rng.normal(0, 1, 3), rng.normal(0, 1, 3)])
        t = 0.0
        f.start(t, x[:3] + rng.normal(0, r, 3), velocity=x[3:] + rng.normal(0, f.v0, 3))
        for i in range(steps):
            dt = rng.uniform(0.005, 0.02) * (3 if rng.random() < 0.1 else 1)  # dropouts
            x = cv_transition(dt) @ x + rng.multivariate_normal(np.zeros(6),
                                                               cv_process_noise(dt, q))
            t += dt
            assert f.update(t, x[:3] + rng.normal(0, r, 3))
            e = f.x - x
            nees[k, i] = e @ np.linalg.solve(f.P, e)
    mean = nees[:, 50:].mean(axis=0)  # over the runs, per step
    lo, hi = chi2.ppf([0.005, 0.995], 6 * runs) / runs
    inside = np.mean((mean > lo) & (mean < hi))
    assert inside > 0.95, (inside, mean.mean())
    assert 5.4 < mean.mean() < 6.6


def test_converges_on_a_circling_body_with_noise_jitter_and_dropouts():
    """A body circling at 2 m/s (r = 3 m, 1.3 m/s^2), fixes at ~100 Hz with 2 mm noise,
    jittered intervals and 10 % of frames lost: after 1 s the estimate is within cm and
    within 0.25 m/s (RMS), and the 3-sigma bounds hold."""
    rng = np.random.default_rng(2)
    f = TargetFilter(q=4.0, r=0.002)
    w, R = 2.0 / 3.0, 3.0
    t, errs_p, errs_v, inside = 0.0, [], [], []
    while t < 10.0:
        t += rng.uniform(0.008, 0.012)
        if rng.random() < 0.1:
            continue
        p = np.array([R * np.cos(w * t), R * np.sin(w * t), 2.0 + 0.2 * np.sin(t)])
        v = np.array([-R * w * np.sin(w * t), R * w * np.cos(w * t), 0.2 * np.cos(t)])
        f.update(t, p + rng.normal(0, 0.002, 3))
        if t > 1.0:
            pe, ve, P = f.estimate(t)
            errs_p.append(np.linalg.norm(pe - p))
            errs_v.append(np.linalg.norm(ve - v))
            sd = np.sqrt(np.diag(P))
            inside.append(np.all(np.abs(np.r_[pe - p, ve - v]) <= 3 * sd))
    assert np.sqrt(np.mean(np.square(errs_p))) < 0.01
    assert np.sqrt(np.mean(np.square(errs_v))) < 0.25
    assert np.mean(inside) > 0.9
    assert f.rejected == 0


def test_prediction_over_a_gap_and_covariance_growth():
    f = TargetFilter(q=1.0, r=0.001)
    for i in range(200):
        t = i * 0.01
        f.update(t, [1.0 * t, 0.0, 2.0])
    p, v, P = f.estimate(2.99)  # 1 s without fixes
    assert p == pytest.approx([2.99, 0.0, 2.0], abs=0.02)
    assert v == pytest.approx([1.0, 0.0, 0.0], abs=0.05)
    _, _, P0 = f.estimate(1.99)
    assert P[0, 0] > 10 * P0[0, 0]
    x, _ = f.predicted(1.0)  # no retrodiction: the last estimate
    assert x[0] == pytest.approx(1.99, abs=0.01)


def test_outliers_are_gated_and_a_persistent_jump_restarts_the_track():
    f = TargetFilter(q=1.0, r=0.002, max_rejects=5)
    for i in range(100):
        f.update(i * 0.01, [0.0, 0.0, 1.0])
    assert not f.update(1.0, [0.5, 0.0, 1.0])  # one wild fix
    assert f.rejected == 1 and f.nis > f.gate
    assert f.update(1.01, [0.0, 0.0, 1.0])
    assert f.x[0] == pytest.approx(0.0, abs=1e-3)
    for i in range(4):
        assert not f.update(1.02 + i * 0.01, [3.0, 0.0, 1.0])
    assert f.update(1.06, [3.0, 0.0, 1.0])  # the 5th in a row: the target is there
    assert f.x[0] == 3.0 and f.rejects == 0
    assert not f.update(0.5, [0.0, 0.0, 1.0])  # older than the track: ignored


def test_refuses_bad_settings_and_estimates_before_a_fix():
    with pytest.raises(ValueError, match="TargetFilter.q"):
        TargetFilter(q=0.0)
    with pytest.raises(RuntimeError, match="no fix"):
        TargetFilter().estimate(0.0)


def test_the_compiled_filter_matches_the_python_one_without_the_gate():
    from mission.tracking import cv_filter_step

    rng = np.random.default_rng(4)
    f = TargetFilter(q=1.0, r=0.01, gate=None)
    x, P = np.zeros((3, 2)), np.zeros((3, 3))
    dt = 0.03
    for k in range(200):
        t = k * dt
        z = np.array([np.cos(t), np.sin(t), 0.1 * t]) * 3 + rng.normal(0, 0.01, 3)
        f.update(t, z)
        cv_filter_step(x, P, z, dt, 1.0, 0.01)
    np.testing.assert_allclose(x[:, 0], f.x[:3], atol=1e-6)
    np.testing.assert_allclose(x[:, 1], f.x[3:], atol=1e-4)
