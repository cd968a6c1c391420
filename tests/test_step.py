"""The mission step: bounded commands, phases, re-assignment, and the numpy yardstick."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.analysis.bench import bench_state
from mission.capture import LOST, PURSUIT
from mission.params import MissionParams
from mission.step import F_K, Mission
from mission.step_reference import ReferenceStep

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
    assert out.centre[0] > 0.15  # ahead of the target along its velocity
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
    base = MissionParams().replace(game={"solver": solver}, pipeline={"spacing": spacing})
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
