"""The numpy separation filter gives the compiled filter's commands."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mission.safety import DT, MARGIN, separation_filter
from mission.safety_reference import separation_filter_numpy

R_MIN, A_MAX, V_MAX, TAU = 0.3, 6.0, 5.0, 0.4
ATOL = 1e-9


def _both(pos, vel, cmd, active, r_min=R_MIN, a_max=A_MAX, v_max=V_MAX, tau=TAU, dt=DT,
          margin=MARGIN, surge=0.0):
    """(numba out, pairs corrected, numpy out) for one state."""
    pos, vel, cmd = (np.ascontiguousarray(x, dtype=np.float64) for x in (pos, vel, cmd))
    active = np.asarray(active, dtype=np.bool_)
    out = np.empty_like(cmd)
    k = separation_filter(pos, vel, cmd, active, r_min, a_max, v_max, tau, out, dt, margin,
                          surge)
    ref = separation_filter_numpy(pos, vel, cmd, active, r_min, a_max, v_max, tau, dt, margin,
                                  surge)
    return out, k, ref


def crowd(rng, n, spacing=0.5):
    """n vehicles in a cube with about `spacing` metres between neighbours, flying at
    random speeds and commanded through the crowd's centre: many pairs bind."""
    pos = rng.uniform(-0.5, 0.5, (n, 3)) * spacing * max(n, 1) ** (1 / 3)
    vel = rng.normal(scale=2.0, size=(n, 3))
    cmd = -pos * (V_MAX / np.maximum(np.linalg.norm(pos, axis=1, keepdims=True), 1e-9))
    return pos, vel, cmd


def _state(rng, kind, n):
    active = np.ones(n, bool)
    if kind == "uniform":
        spread = rng.choice([0.3, 1.0, 3.0])
        pos = rng.uniform(-spread, spread, (n, 3))
        vel = rng.normal(scale=3.0, size=(n, 3))
        cmd = rng.normal(scale=4.0, size=(n, 3))  # often beyond v_max
    elif kind == "crowd":
        pos, vel, cmd = crowd(rng, n, spacing=rng.uniform(0.2, 0.8))
    elif kind == "coincident":
        pos, vel, cmd = crowd(rng, n)
        pos[n // 2:] = pos[: n - n // 2]  # pairs on top of each other ...
        pos[-1] = pos[0]  # ... and a triple
    elif kind == "obstacles":
        pos, vel, cmd = crowd(rng, n)
        active = rng.random(n) < 0.6  # inactive ones keep their velocity, brake nothing
        cmd[~active] = np.nan  # and their commands are only copied
    return pos, vel, cmd, active


@pytest.mark.parametrize("kind", ["uniform", "crowd", "coincident", "obstacles"])
def test_agrees_with_the_compiled_filter(kind):
    rng = np.random.default_rng(["uniform", "crowd", "coincident", "obstacles"].index(kind))
    corrected = 0
    for n in [2, 3, 5, 8, 13, 24, 40]:
        for _ in range(12):
            pos, vel, cmd, active = _state(rng, kind, n)
            tau = rng.choice([0.1, TAU, 1.0])
            a_max = rng.choice([2.0, A_MAX, 12.0])
            surge = rng.choice([0.0, 1.0]) if kind == "obstacles" else 0.0
            out, k, ref = _both(pos, vel, cmd, active, a_max=a_max, tau=tau, surge=surge)
            assert np.allclose(ref, out, rtol=0, atol=ATOL, equal_nan=True), (
                n, np.abs(ref - out).max())
            corrected += k
    assert corrected > 1000  # the Gauss-Seidel passes were exercised, not only the screen


def test_agrees_in_large_crowds():
    rng = np.random.default_rng(7)
    for n in [64, 150]:
        pos, vel, cmd = crowd(rng, n, spacing=0.35)
        out, k, ref = _both(pos, vel, cmd, np.ones(n, bool))
        assert k > n
        assert np.abs(ref - out).max() <= ATOL


def test_the_sweep_finds_every_pair_a_full_scan_finds():
    """The compiled filter visits only pairs within the largest screen radius (vehicles
    sorted by x); the reference screens all pairs. Spread swarms with clusters, fast
    and slow vehicles, and a cluster stacked on one x: the same commands."""
    rng = np.random.default_rng(11)
    for n, spread in [(60, 80.0), (120, 200.0), (120, 30.0)]:
        centres = rng.uniform(-spread, spread, (8, 3))
        pos = centres[rng.integers(0, 8, n)] + rng.normal(0, 1.0, (n, 3))
        pos[: n // 10, 0] = pos[0, 0]  # equal x: the sort's ties
        speed = rng.choice([0.0, 1.0, 5.0], size=(n, 1))
        vel = speed * rng.normal(size=(n, 3)) / np.sqrt(3)
        cmd = -vel + rng.normal(0, 2.0, (n, 3))
        active = rng.random(n) > 0.1
        out, k, ref = _both(pos, vel, cmd, active)
        assert k > 0
        assert np.abs(ref - out).max() <= ATOL
    # Head-on pairs at full speed from 4 to 40 m apart along x: the far ones bind
    # only through their closing speed, at the edge of the sweep's reach.
    gaps = np.linspace(4.0, 40.0, 25)
    pos = np.zeros((50, 3))
    pos[0::2, 0] = -gaps / 2
    pos[1::2, 0] = gaps / 2
    pos[:, 1] = 100.0 * np.repeat(np.arange(25), 2)
    vel = np.zeros((50, 3))
    vel[0::2, 0] = V_MAX
    vel[1::2, 0] = -V_MAX
    out, k, ref = _both(pos, vel, vel.copy(), np.ones(50, bool))
    assert k >= 5
    assert np.abs(ref - out).max() <= ATOL


coord = st.floats(-2.0, 2.0, allow_nan=False)
vec = st.tuples(coord, coord, coord)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(vec, vec, vec, st.booleans()), min_size=0, max_size=7),
       st.floats(0.05, 0.6), st.floats(0.5, 15.0), st.floats(0.5, 8.0), st.floats(0.0, 2.0),
       st.floats(0.0, 0.2), st.sampled_from([0.01, DT, 0.1]))
def test_agrees_on_arbitrary_states(rows, r_min, a_max, v_max, tau, margin, dt):
    n = len(rows)
    pos = np.array([r[0] for r in rows]).reshape(n, 3)
    vel = 2.0 * np.array([r[1] for r in rows]).reshape(n, 3)
    cmd = 3.0 * np.array([r[2] for r in rows]).reshape(n, 3)
    active = np.array([r[3] for r in rows], bool)
    out, _, ref = _both(pos, vel, cmd, active, r_min, a_max, v_max, tau, dt, margin)
    assert ref.shape == (n, 3)
    assert np.abs(ref - out).max(initial=0.0) <= ATOL


def test_pass_through_is_saturation_only():
    rng = np.random.default_rng(3)
    for n in [1, 4, 30]:
        pos = 20.0 * np.arange(n)[:, None] * np.ones(3) + rng.normal(size=(n, 3))
        vel = rng.normal(scale=2.0, size=(n, 3))
        cmd = rng.normal(scale=5.0, size=(n, 3))
        out, k, ref = _both(pos, vel, cmd, np.ones(n, bool))
        assert k == 0
        norm = np.linalg.norm(cmd, axis=1, keepdims=True)
        assert np.allclose(ref, cmd * np.minimum(1.0, V_MAX / norm), rtol=0, atol=1e-12)
        assert np.array_equal(ref, out)


def test_coincident_and_inactive_edge_cases():
    cmd = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [np.inf, 0.0, 0.0]])
    active = np.array([True, True, False])
    # A coincident pair, with the inactive obstacle out of reach: pushed apart along x.
    pos = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 5.0]])
    out, k, ref = _both(pos, np.zeros((3, 3)), cmd, active)
    assert k == 1 and np.array_equal(ref, out)
    assert ref[0, 0] > 0 > ref[1, 0]  # the lower index along +x
    assert ref[2, 0] == np.inf  # the inactive obstacle's row copied
    # The obstacle coming at them: both flee it.
    pos[2] = [0.0, 0.4, 0.0]
    vel = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    out, k, ref = _both(pos, vel, cmd, active)
    assert k == 3 and np.array_equal(ref, out)
    assert (ref[:2, 1] < 0).all() and ref[2, 0] == np.inf
    out, k, ref = _both(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    assert ref.shape == (0, 3) and k == 0
