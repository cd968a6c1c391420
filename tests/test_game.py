"""The linear-quadratic pursuit-evasion game: closed form, iterative method, numpy oracle."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numba import njit
from scipy.integrate import solve_ivp

from mission.game import (
    KRYLOV,
    GameWarm,
    GameWeights,
    conjugate_time,
    iterative_batch,
    riccati_batch,
    saddle_exists,
    shift_grid,
    solve_game,
)
from mission.game_reference import iterative_numpy, p_matrix, riccati_numpy, saddle_numpy

T = 2.0
DT = 0.03
DEFAULT = GameWeights()
NO_SADDLE = GameWeights(s1=10.0, rp=4.0, re=1.0)  # conjugate point at 0.74 s < T


def states(m, seed=0, scale=8.0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-scale, scale, (m, 3)), rng.uniform(-3.0, 3.0, (m, 3))


def rel_err(a, b):
    return np.max(np.linalg.norm(a - b, axis=-1) / np.maximum(np.linalg.norm(b, axis=-1), 1e-9))


def simulate(weights, m, ticks, step_rule, seed=0):
    """Mean iterations per tick, cold and warm, of a pair playing the saddle (ZOH per tick)."""
    d, w = states(m, seed)
    cold_its, warm_its, warm = [], [], None
    for _ in range(ticks):
        cold = solve_game(d, w, weights, T, method="iterative", step_rule=step_rule)
        sol = solve_game(d, w, weights, T, method="iterative", step_rule=step_rule, warm=warm,
                         advance=DT if warm is not None else 0.0)
        assert cold.converged.all() and sol.converged.all()
        np.testing.assert_allclose(sol.a_p, cold.a_p, rtol=1e-6, atol=1e-6)
        cold_its.append(cold.iterations.mean())
        warm_its.append(sol.iterations.mean())
        warm = sol.warm
        b = sol.a_e - sol.a_p
        d, w = d + w * DT + 0.5 * b * DT**2, w + b * DT
    return np.mean(cold_its[1:]), np.mean(warm_its[1:])


# --- existence -------------------------------------------------------------------------------


@pytest.mark.parametrize("s1,rp,re", [(10.0, 4.0, 1.0), (10.0, 1.2, 1.0), (3.0, 2.0, 1.5),
                                      (250.0, 1.0, 0.5)])
def test_conjugate_time_matches_formula(s1, rp, re):
    weights = GameWeights(s1=s1, rp=rp, re=re)
    expected = (3.0 / (s1 * abs(1.0 / rp - 1.0 / re))) ** (1.0 / 3.0)
    assert conjugate_time(weights) == pytest.approx(expected, rel=1e-13)
    assert not saddle_exists(weights, 1.001 * expected)
    assert saddle_exists(weights, 0.999 * expected)


@pytest.mark.parametrize("weights", [DEFAULT, GameWeights(rp=2.0, re=2.0),
                                     GameWeights(s1=5.0, s2=1.0, s3=2.0, rp=1.0, re=3.0)])
def test_no_conjugate_point_when_evader_pays_more(weights):
    assert conjugate_time(weights) == math.inf
    assert saddle_exists(weights, 1e6)


def weight(lo, hi):
    return st.one_of(st.just(0.0), st.floats(lo, hi))


@settings(max_examples=60, deadline=None)
@given(s1=weight(1e-3, 50.0), s2=st.one_of(weight(1e-3, 10.0), weight(-10.0, -1e-3)),
       s3=weight(1e-3, 10.0), rp=st.floats(0.2, 5.0), re=st.floats(0.2, 5.0))
def test_conjugate_time_is_first_nonpositive_det(s1, s2, s3, rp, re):
    weights = GameWeights(s1, s2, s3, rp, re)
    tc = conjugate_time(weights)
    g = 1.0 / rp - 1.0 / re

    def det(t):
        return (1 + g * s3 * t + g * s2 * t**2 + g * s1 * t**3 / 3
                + g * g * (s1 * s3 - s2 * s2) * t**4 / 12)

    grid = np.linspace(0.0, 20.0, 200_001)[1:]
    below = grid[det(grid) <= 0.0]
    if math.isinf(tc):
        assert below.size == 0
    else:
        t = tc  # a root, to rounding relative to the size of the polynomial's terms there
        scale = (1 + abs(g * s3 * t) + abs(g * s2) * t**2 + abs(g) * s1 * t**3 / 3
                 + g * g * abs(s1 * s3 - s2 * s2) * t**4 / 12)
        assert det(tc) == pytest.approx(0.0, abs=1e-9 * scale)
        assert np.all(det(np.linspace(0.0, tc, 2001)[:-1]) > 0.0)
        if below.size:
            assert tc <= below[0] + 1e-4
        assert saddle_exists(weights, 0.99 * tc) and not saddle_exists(weights, tc)
    for horizon in (0.5, 2.0, 5.0):
        assert saddle_exists(weights, horizon) == (tc > horizon)
        if abs(tc - horizon) > 1e-6 * horizon:
            assert saddle_numpy(weights, horizon) == (tc > horizon)


# --- closed form -----------------------------------------------------------------------------


@pytest.mark.parametrize("weights", [DEFAULT, GameWeights(s1=3.0, rp=1.0, re=1.5),
                                     GameWeights(s1=1.0, rp=1.0, re=0.9)])
def test_riccati_matches_s2_s3_zero_formula(weights):
    d, w = states(40, seed=1)
    sol = solve_game(d, w, weights, T)
    g = 1.0 / weights.rp - 1.0 / weights.re
    a_p = weights.s1 * T * (d + w * T) / (weights.rp * (1.0 + weights.s1 * g * T**3 / 3.0))
    assert sol.converged.all() and (sol.iterations == 0).all() and sol.warm is None
    np.testing.assert_allclose(sol.a_p, a_p, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(sol.a_e, weights.rp / weights.re * a_p, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("weights", [DEFAULT, GameWeights(s1=6.0, s2=2.0, s3=1.5, rp=1.0, re=3.0),
                                     GameWeights(s1=4.0, s2=-1.0, s3=0.5, rp=1.0, re=0.9)])
@pytest.mark.parametrize("lead", [0.0, 0.13, 0.7, T])
def test_prediction_matches_integrated_saddle_trajectory(weights, lead):
    """Closed loop a = P(T - t) z / r integrated numerically gives pred and shift."""
    d, w = states(3, seed=2)
    sol = solve_game(d, w, weights, T, lead=lead)

    def rhs(t, y):
        z = y.reshape(4, 3)
        p = p_matrix(weights, T - t)
        lam_w = p[1, 0] * z[0] + p[1, 1] * z[1]
        a_e = lam_w / weights.re
        return np.concatenate([z[1], a_e - lam_w / weights.rp, z[3], a_e])

    for i in range(3):
        y0 = np.concatenate([d[i], w[i], np.zeros(6)])
        y = solve_ivp(rhs, (0.0, lead), y0, rtol=1e-12, atol=1e-12).y[:, -1].reshape(4, 3)
        np.testing.assert_allclose(sol.predicted[i], y[0], atol=1e-8)
        np.testing.assert_allclose(sol.shift[i], y[2], atol=1e-8)
    it = solve_game(d, w, weights, T, method="iterative", lead=lead)
    np.testing.assert_allclose(it.predicted, sol.predicted, atol=1e-9)
    np.testing.assert_allclose(it.shift, sol.shift, atol=1e-9)


def test_single_state_vector_is_one_pursuer():
    sol = solve_game([5.0, -2.0, 1.0], [0.0, 1.0, 0.0], DEFAULT, T, method="iterative")
    assert sol.a_p.shape == (1, 3) and sol.converged.shape == (1,)
    ref = solve_game(np.array([[5.0, -2.0, 1.0]]), np.array([[0.0, 1.0, 0.0]]), DEFAULT, T)
    np.testing.assert_allclose(sol.a_p, ref.a_p, rtol=1e-9, atol=1e-12)


# --- iterative method ------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(s1=st.floats(0.5, 40.0), c2=st.floats(-0.9, 0.9), s3=st.floats(0.0, 5.0),
       rp=st.floats(0.5, 3.0), re=st.floats(0.5, 8.0), horizon=st.floats(0.5, 3.0),
       seed=st.integers(0, 2**31))
def test_iterative_agrees_with_riccati(s1, c2, s3, rp, re, horizon, seed):
    weights = GameWeights(s1, c2 * math.sqrt(s1 * s3), s3, rp, re)
    assume(conjugate_time(weights) > 1.2 * horizon)
    d, w = states(8, seed)
    ric = solve_game(d, w, weights, horizon, lead=0.4 * horizon)
    it = solve_game(d, w, weights, horizon, method="iterative", lead=0.4 * horizon, tol=1e-9)
    assert it.converged.all() and (it.iterations < 20).all()
    assert rel_err(it.a_p, ric.a_p) < 1e-3
    np.testing.assert_allclose(it.a_p, ric.a_p, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(it.a_e, ric.a_e, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(it.predicted, ric.predicted, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(it.shift, ric.shift, rtol=1e-7, atol=1e-8)


def test_discrete_fixed_point_is_the_continuous_solution():
    d, w = states(20, seed=4)
    weights = GameWeights(s1=6.0, s2=2.0, s3=1.5, rp=1.0, re=3.0)
    ric = solve_game(d, w, weights, T)
    it = solve_game(d, w, weights, T, method="iterative", tol=1e-12)
    assert it.converged.all()
    assert rel_err(it.a_p, ric.a_p) < 1e-10
    # The controls of the solution are linear in t.
    t = np.linspace(0.0, T, it.warm.steps + 1)
    lin = it.warm.ap[:, :1] + (it.warm.ap[:, -1:] - it.warm.ap[:, :1]) * (t / T)[None, :, None]
    np.testing.assert_allclose(it.warm.ap, lin, atol=1e-9)


def test_fixed_step_takes_hundreds_krylov_tens():
    d, w = states(10, seed=5)
    ric = solve_game(d, w, DEFAULT, T)
    fixed = solve_game(d, w, DEFAULT, T, method="iterative", step_rule="fixed")
    fast = solve_game(d, w, DEFAULT, T, method="iterative", step_rule="krylov")
    assert fixed.converged.all() and fast.converged.all()
    assert (fixed.iterations > 100).all() and (fast.iterations < 50).all()
    assert rel_err(fixed.a_p, ric.a_p) < 1e-3 and rel_err(fast.a_p, ric.a_p) < 1e-9


@pytest.mark.parametrize("step_rule", ["krylov", "fixed"])
@pytest.mark.parametrize("method", ["iterative", "riccati"])
def test_no_saddle_is_reported_not_converged(method, step_rule):
    assert not saddle_exists(NO_SADDLE, T)
    d, w = states(6, seed=6)
    sol = solve_game(d, w, NO_SADDLE, T, method=method, step_rule=step_rule, max_iter=50)
    assert not sol.converged.any() and (sol.iterations <= 50).all()
    for a in (sol.a_p, sol.a_e, sol.predicted, sol.shift):
        assert np.all(np.isfinite(a))
    np.testing.assert_array_equal(sol.a_p, 0.0)
    np.testing.assert_allclose(sol.predicted, d + w * T)


def test_fixed_step_divergence_is_caught_early():
    weights = GameWeights(s1=100.0)  # a saddle exists, but alpha = 0.03 is too long a step
    assert saddle_exists(weights, T)
    d, w = states(6, seed=7)
    sol = solve_game(d, w, weights, T, method="iterative", step_rule="fixed", max_iter=1000)
    assert not sol.converged.any() and (sol.iterations < 200).all()
    for a in (sol.a_p, sol.a_e, sol.predicted, sol.shift, sol.warm.ap, sol.warm.ae):
        assert np.all(np.isfinite(a))
    np.testing.assert_array_equal(sol.warm.ap, 0.0)  # the diverged grid is not kept
    fast = solve_game(d, w, weights, T, method="iterative")
    assert fast.converged.all()
    assert rel_err(fast.a_p, solve_game(d, w, weights, T).a_p) < 1e-9


def test_unconverged_within_max_iter_is_flagged():
    d, w = states(4, seed=8)
    sol = solve_game(d, w, DEFAULT, T, method="iterative", step_rule="fixed", max_iter=30)
    assert not sol.converged.any() and (sol.iterations == 30).all()
    assert np.all(np.isfinite(sol.a_p))


def test_warm_start_over_receding_horizon_ticks():
    fixed_cold, fixed_warm = simulate(DEFAULT, 8, 25, "fixed")
    fast_cold, fast_warm = simulate(DEFAULT, 8, 25, "krylov")
    assert fixed_cold > 300 and fixed_warm < 0.9 * fixed_cold
    assert fast_cold < 10 and fast_warm < 10


def test_converged_warm_start_needs_one_sweep():
    d, w = states(5, seed=9)
    first = solve_game(d, w, DEFAULT, T, method="iterative", tol=1e-10)
    again = solve_game(d, w, DEFAULT, T, method="iterative", warm=first.warm)
    assert again.converged.all() and (again.iterations == 1).all()
    np.testing.assert_allclose(again.a_p, first.a_p)
    assert first.warm.ap is not again.warm.ap  # the passed warm start is not mutated


def test_advance_shifts_plan_and_extrapolates_last_node():
    n = 10
    t = np.linspace(0.0, T, n + 1)
    grid = np.stack([1.0 + 2.0 * t, t**2, -t], axis=-1)[None]
    moved = shift_grid(grid, T, 0.25)
    s = t + 0.25
    np.testing.assert_allclose(moved[0, :, 0], 1.0 + 2.0 * s)
    np.testing.assert_allclose(moved[0, :, 2], -s)
    inside = s <= T
    np.testing.assert_allclose(moved[0, inside, 1], np.interp(s[inside], t, t**2))
    h = T / n
    line = T**2 + (s[~inside] - T) * (T**2 - (T - h) ** 2) / h
    np.testing.assert_allclose(moved[0, ~inside, 1], line)
    warm = GameWarm(grid.copy(), grid.copy(), T).advanced(0.25)
    np.testing.assert_allclose(warm.ap, moved)


# --- numpy reference and njit callers --------------------------------------------------------


@pytest.mark.parametrize("weights", [DEFAULT, GameWeights(s1=6.0, s2=2.0, s3=1.5, rp=1.0, re=3.0),
                                     NO_SADDLE])
def test_numpy_reference_agrees_with_numba(weights):
    d, w = states(16, seed=10)
    lead = 0.37
    ric = solve_game(d, w, weights, T, lead=lead)
    a_p, a_e, pred, shift, ok = riccati_numpy(d, w, weights, T, lead)
    assert ok == ric.converged.all()
    for a, b in zip((ric.a_p, ric.a_e, ric.predicted, ric.shift), (a_p, a_e, pred, shift),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    warm = solve_game(d, w, DEFAULT, T, method="iterative").warm.advanced(DT)
    it = solve_game(d, w, weights, T, method="iterative", lead=lead, warm=warm)
    ap, ae = warm.ap.copy(), warm.ae.copy()
    out = iterative_numpy(d, w, weights, T, warm.steps, lead, ap, ae, 1e-6, 1000)
    np.testing.assert_array_equal(out[4], it.converged)
    assert np.max(np.abs(out[5] - it.iterations)) <= 1
    for a, b in zip((it.a_p, it.a_e, it.predicted, it.shift, it.warm.ap), (*out[:4], ap),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-8)


@njit
def _njit_caller(d0, w0, horizon, ap_grid, ae_grid):
    m = d0.shape[0]
    out = np.empty((8, m, 3))
    conv = np.empty(m, dtype=np.bool_)
    its = np.empty(m, dtype=np.int64)
    ok1 = riccati_batch(d0, w0, 10.0, 0.0, 0.0, 1.0, 4.0, horizon, 0.1, out[0], out[1], out[2],
                        out[3])
    ok2 = iterative_batch(d0, w0, 10.0, 0.0, 0.0, 1.0, 4.0, horizon, 0.1, ap_grid, ae_grid, 1e-8,
                          100, KRYLOV, out[4], out[5], out[6], out[7], conv, its)
    return ok1 and ok2 and conv.all(), out


def test_kernels_callable_from_njit():
    d, w = states(5, seed=11)
    n = round(T / DT)
    ok, out = _njit_caller(d, w, T, np.zeros((5, n + 1, 3)), np.zeros((5, n + 1, 3)))
    assert ok
    np.testing.assert_allclose(out[4:], out[:4], rtol=1e-9, atol=1e-10)


# --- input validation ------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs,match", [
    ({"d0": np.zeros((4, 2))}, "d0 must have shape"),
    ({"w0": np.zeros((3, 3))}, "shapes differ"),
    ({"d0": [[1.0, np.nan, 0.0]] * 4}, "d0 must be finite"),
    ({"w0": np.full((4, 3), np.inf)}, "w0 must be finite"),
    ({"d0": "abc"}, "d0 must be"),
    ({"horizon": 0.0}, "horizon must be"),
    ({"horizon": -1.0}, "horizon must be"),
    ({"horizon": np.nan}, "horizon must be"),
    ({"method": "newton"}, "unknown method"),
    ({"method": "iterative", "step_rule": "bb"}, "unknown step_rule"),
    ({"lead": 3.0}, "lead must be in"),
    ({"lead": -0.1}, "lead must be in"),
    ({"lead": "soon"}, "lead must be a number"),
    ({"weights": (10, 0, 0, 1, 4)}, "weights must be a GameWeights"),
    ({"method": "iterative", "steps": 0}, "steps must be a positive integer"),
    ({"method": "iterative", "tol": 0.0}, "tol must be > 0"),
    ({"method": "iterative", "max_iter": 2.5}, "max_iter must be a positive integer"),
    ({"method": "iterative", "warm": "x"}, "warm must be a GameWarm"),
    ({"method": "iterative", "steps": 10,
      "warm": GameWarm(np.zeros((4, 21, 3)), np.zeros((4, 21, 3)), T)}, "warm grids"),
    ({"method": "iterative", "warm": GameWarm(np.zeros((4, 68, 3)), np.zeros((4, 68, 3)), 1.0)},
     "warm horizon"),
    ({"method": "iterative", "warm": GameWarm(np.zeros((4, 68, 3)), np.zeros((4, 68, 3)), T),
      "advance": -DT}, "advance must be"),
])
def test_bad_input_raises(kwargs, match):
    args = {"d0": np.ones((4, 3)), "w0": np.zeros((4, 3)), "weights": DEFAULT, "horizon": T}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        solve_game(**args)


@pytest.mark.parametrize("kwargs,match", [({"rp": 0.0}, "rp = 0.0: must be > 0"),
                                          ({"re": -1.0}, "re = -1.0: must be > 0"),
                                          ({"s1": math.nan}, "s1 = nan: must be a number"),
                                          ({"s2": "a"}, "s2 = .a.: must be a number")])
def test_bad_weights_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GameWeights(**kwargs)


def test_shift_grid_kernel_matches_shift_grid():
    from mission.game import shift_grid, shift_grid_kernel

    g = np.random.default_rng(3).normal(size=(5, 68, 3))
    for dt in (0.01, 0.03, 0.07):
        want = shift_grid(g, 2.0, dt)
        got = g.copy()
        shift_grid_kernel(got, 2.0, dt)
        assert np.allclose(got, want, atol=1e-12)
