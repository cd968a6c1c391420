"""Capture-point assignment: Algorithm 1, the exact optima, the cyclic rule."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mission.assign import (
    assignment_cost,
    cyclic_assign,
    greedy_assign,
    optimal_assign,
)


def ring(centre, n, radius=1.5, phase=0.0):
    th = phase + 2 * np.pi * np.arange(n) / n
    return np.asarray(centre, float) + radius * np.c_[np.cos(th), np.sin(th), np.zeros(n)]


def brute_force(pos, pts):
    """All injections UAV -> point: (best worst distance, best sum) over them."""
    d = np.linalg.norm(pos[:, None] - pts[None], axis=2)
    best = []
    for perm in itertools.permutations(range(len(pts)), len(pos)):
        c = d[np.arange(len(pos)), perm]
        best.append((c.max(), c.sum()))
    return min(best), min(b[1] for b in best)


# ---------------------------------------------------------------- Algorithm 1


def test_contested_point_goes_to_farthest_claimant():
    pts = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    pos = np.array([[1.0, 0, 0], [3.0, 0, 0]])  # both nearest to point 0
    np.testing.assert_array_equal(greedy_assign(pos, pts), [1, 0])  # UAV 1 is farther


def test_loser_picks_again_among_free_points():
    # Round 1: all three pick point 0, UAV 2 (farthest) wins it. Round 2: UAVs 0, 1
    # pick the nearest free point: both point 1; UAV 1 is farther and wins; UAV 0 gets 2.
    pts = np.array([[0.0, 0, 0], [0.0, 5, 0], [0.0, -20, 0]])
    pos = np.array([[0.5, 1, 0], [0.5, 0.5, 0], [0.0, -1.5, 0]])
    np.testing.assert_array_equal(greedy_assign(pos, pts), [2, 1, 0])


def test_uncontested_points_are_assigned_in_one_round():
    pts = ring([0, 0, 0], 4)
    pos = pts * 1.5  # each UAV right behind its own point
    np.testing.assert_array_equal(greedy_assign(pos, pts), [0, 1, 2, 3])


def test_greedy_ties_are_deterministic():
    pts = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    pos = np.zeros((2, 3))  # both equidistant to both points
    # Nearest-point tie -> lower point index; farthest-claimant tie -> lower UAV index.
    np.testing.assert_array_equal(greedy_assign(pos, pts), [0, 1])


def test_greedy_differs_from_optimal_and_optimal_is_no_worse():
    # Handing the contested point to the farther claimant sends the nearer UAV to the
    # far point: worst 9, sum 12, where both optima have worst 7, sum 8.
    pts = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    pos = np.array([[1.0, 0, 0], [3.0, 0, 0]])
    g = greedy_assign(pos, pts)
    b = optimal_assign(pos, pts, "bottleneck")
    s = optimal_assign(pos, pts, "sum")
    np.testing.assert_array_equal(g, [1, 0])
    np.testing.assert_array_equal(b, [0, 1])
    np.testing.assert_array_equal(s, [0, 1])
    assert assignment_cost(pos, pts, g) == pytest.approx((9.0, 6.0))
    assert assignment_cost(pos, pts, b) == pytest.approx((7.0, 4.0))


def test_bottleneck_and_sum_differ():
    # UAV 0 is 1 m from point 0 and 6 m from point 1; UAV 1 is 6 m and 10 m from them.
    # Sum: 1 + 10 = 11 beats 6 + 6 = 12. Bottleneck: max 6 beats max 10.
    pts = np.array([[0.0, 0, 0], [6.0, 0, 0]])
    pos = np.array([[1 / 12, np.sqrt(1 - 1 / 144), 0], [-7 / 3, np.sqrt(36 - 49 / 9), 0]])
    np.testing.assert_array_equal(optimal_assign(pos, pts, "sum"), [0, 1])
    np.testing.assert_array_equal(optimal_assign(pos, pts, "bottleneck"), [1, 0])
    assert assignment_cost(pos, pts, [1, 0]) == pytest.approx((6.0, 6.0))


@pytest.mark.parametrize("n", [4, 16, 64])
def test_random_rings_greedy_vs_optimal(n):
    rng = np.random.default_rng(n)
    differ = 0
    for _ in range(10):
        pos = rng.uniform([0, 0, 0], [20, 20, 5], (n, 3))
        pts = ring(np.r_[rng.uniform(0, 20, 2), rng.uniform(0, 5)], n)
        g = greedy_assign(pos, pts)
        b = optimal_assign(pos, pts, "bottleneck")
        s = optimal_assign(pos, pts, "sum")
        gw, gm = assignment_cost(pos, pts, g)
        bw, bm = assignment_cost(pos, pts, b)
        sw, sm = assignment_cost(pos, pts, s)
        assert bw <= gw + 1e-12 and bw <= sw + 1e-12
        assert sm <= gm + 1e-12 and sm <= bm + 1e-12
        differ += not np.array_equal(g, b)
    if n >= 16:
        assert differ > 0


# ---------------------------------------------------------------- optima


def test_optima_match_brute_force():
    rng = np.random.default_rng(0)
    for n, k in [(1, 1), (2, 3), (4, 4), (5, 6), (6, 6)]:
        for _ in range(5):
            pos = rng.uniform(-5, 5, (n, 3))
            pts = rng.uniform(-5, 5, (k, 3))
            (bw, bs), sm = brute_force(pos, pts)
            b = optimal_assign(pos, pts, "bottleneck")
            s = optimal_assign(pos, pts, "sum")
            d = np.linalg.norm(pos - pts[b], axis=1)
            assert d.max() == pytest.approx(bw) and d.sum() == pytest.approx(bs)
            assert np.linalg.norm(pos - pts[s], axis=1).sum() == pytest.approx(sm)


# ---------------------------------------------------------------- cyclic


def azimuth(x, centre):
    return np.arctan2(x[:, 1] - centre[1], x[:, 0] - centre[0])


def cyclic_order_kept(pos, pts, assignment, centre):
    """Going round the UAVs by azimuth visits their points in one cyclic order."""
    order = np.argsort(azimuth(pos, centre), kind="stable")
    pa = azimuth(pts[assignment[order]], centre)
    steps = np.mod(np.diff(np.r_[pa, pa[0]]), 2 * np.pi)
    return steps.sum() <= 2 * np.pi + 1e-9  # one turn, never backwards


@pytest.mark.parametrize("n", [2, 3, 4, 16, 64])
def test_cyclic_preserves_azimuth_order(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        centre = rng.uniform(-3, 3, 3)
        pos = rng.uniform(-10, 10, (n, 3))
        pts = ring(centre, n, phase=rng.uniform(0, 2 * np.pi))[rng.permutation(n)]
        a = cyclic_assign(pos, centre, pts)
        assert sorted(a) == list(range(n))
        assert cyclic_order_kept(pos, pts, a, centre)


def test_cyclic_is_best_shift():
    rng = np.random.default_rng(7)
    n = 8
    centre = np.zeros(3)
    pts = ring(centre, n)
    pos = rng.uniform(-10, 10, (n, 3))
    a = cyclic_assign(pos, centre, pts)
    worst = np.linalg.norm(pos - pts[a], axis=1).max()
    order = np.argsort(azimuth(pos, centre), kind="stable")
    for shift in range(n):
        other = np.empty(n, int)
        other[order] = (np.arange(n) + shift) % n  # ring() lists points by azimuth
        assert worst <= np.linalg.norm(pos - pts[other], axis=1).max() + 1e-12


def test_cyclic_on_ring_is_identity():
    pts = ring([1, 2, 3], 6)
    pos = pts + [[0, 0, 0.1]] * 6
    np.testing.assert_array_equal(cyclic_assign(pos, [1, 2, 3], pts), np.arange(6))


def test_cyclic_more_points_than_uavs_spreads_them():
    pts = ring([0, 0, 0], 8)
    pos = ring([0, 0, 0], 4, radius=5.0)
    a = cyclic_assign(pos, [0, 0, 0], pts)
    np.testing.assert_array_equal(a, [0, 2, 4, 6])


# ---------------------------------------------------------------- all rules


@settings(max_examples=200, deadline=None)
@given(
    n=st.integers(1, 12),
    extra=st.integers(0, 4),
    seed=st.integers(0, 2**32 - 1),
    stacked=st.booleans(),
)
def test_every_rule_is_an_injection(n, extra, seed, stacked):
    rng = np.random.default_rng(seed)
    k = n + extra
    pos = rng.uniform(-10, 10, (n, 3))
    if stacked:
        pos[:] = pos[0]  # all UAVs at one point: ties everywhere
    centre = rng.uniform(-2, 2, 3)
    pts = ring(centre, k)
    for a in (
        greedy_assign(pos, pts),
        cyclic_assign(pos, centre, pts),
        optimal_assign(pos, pts, "bottleneck"),
        optimal_assign(pos, pts, "sum"),
    ):
        assert a.dtype == np.int64 and a.shape == (n,)
        assert len(set(a.tolist())) == n and a.min() >= 0 and a.max() < k


def test_empty():
    e = np.zeros((0, 3))
    assert greedy_assign(e, ring([0, 0, 0], 3)).shape == (0,)
    assert cyclic_assign(e, [0, 0, 0], ring([0, 0, 0], 3)).shape == (0,)
    assert optimal_assign(e, ring([0, 0, 0], 3)).shape == (0,)


@pytest.mark.parametrize(
    "fn",
    [
        greedy_assign,
        lambda p, q: cyclic_assign(p, [0, 0, 0], q),
        optimal_assign,
        lambda p, q: optimal_assign(p, q, "sum"),
    ],
)
def test_bad_input(fn):
    pts = ring([0, 0, 0], 3)
    with pytest.raises(ValueError):
        fn(np.zeros((4, 3)), pts)  # K < N
    with pytest.raises(ValueError):
        fn(np.zeros((2, 2)), pts)
    with pytest.raises(ValueError):
        fn(np.zeros((2, 3)), pts[:, :2])
    with pytest.raises(ValueError):
        fn(np.array([[np.nan, 0, 0]]), pts)
    with pytest.raises(ValueError):
        fn(np.zeros(3), pts)


def test_bad_objective_and_centre():
    pts = ring([0, 0, 0], 3)
    with pytest.raises(ValueError):
        optimal_assign(np.zeros((2, 3)), pts, "max")
    with pytest.raises(ValueError):
        cyclic_assign(np.zeros((2, 3)), [0, np.inf, 0], pts)
    with pytest.raises(ValueError):
        cyclic_assign(np.zeros((2, 3)), [0, 0], pts)
