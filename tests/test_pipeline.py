"""The pipeline: smooth step, geometry, sub-commands, saturation, and spacing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import ring_positions
from hypothesis import given, settings
from hypothesis import strategies as st

from mission.capture import gap_error
from mission.params import MissionParams
from mission.pipeline import capture_points, gaps, pipeline_command, smooth_step, tangent

CENTRE = np.array([1.0, -2.0, 3.0])
R = MissionParams().pipeline.r_l  # swarmcap's ring radius


@given(st.floats(0.0, 5.0), st.floats(0.01, 5.0))
def test_smooth_step_ends_and_c1(d1, width):
    d2 = d1 + width
    assert smooth_step(d1, d1, d2) == 1.0
    assert smooth_step(d2, d1, d2) == 0.0
    assert smooth_step(d1 - 1.0, d1, d2) == 1.0 and smooth_step(d2 + 1.0, d1, d2) == 0.0
    h = width * 1e-5
    # Continuous and with zero slope at both ends (C1).
    assert abs(smooth_step(d1 + h, d1, d2) - 1.0) < 1e-8
    assert abs(smooth_step(d2 - h, d1, d2)) < 1e-8
    slope_in = (smooth_step(d1 + 2 * h, d1, d2) - smooth_step(d1 + h, d1, d2)) / h
    slope_out = (smooth_step(d2 - h, d1, d2) - smooth_step(d2 - 2 * h, d1, d2)) / h
    assert abs(slope_in) < 1e-3 / width and abs(slope_out) < 1e-3 / width


@given(st.floats(0.0, 3.0), st.floats(0.1, 3.0), st.floats(0.0, 1.0))
def test_smooth_step_is_specs_cubic(d1, width, frac):
    d2 = d1 + width
    x = d1 + frac * width
    printed = (2 * x**3 - 3 * (d1 + d2) * x**2 + 6 * d1 * d2 * x + d2**2 * (d2 - 3 * d1)) / (
        d2 - d1) ** 3
    assert smooth_step(x, d1, d2) == pytest.approx(printed, abs=1e-9)


def test_smooth_step_vectorised_midpoint_and_monotone():
    x = np.linspace(-1, 3, 401)
    y = smooth_step(x, 0.5, 1.5)
    assert y.shape == x.shape
    assert np.all(np.diff(y) <= 1e-12)
    assert smooth_step(1.0, 0.5, 1.5) == pytest.approx(0.5)


def test_capture_points_and_tangent():
    pts = capture_points(CENTRE, 1.5, 4, angle=0.3)
    assert np.allclose(np.linalg.norm(pts[:, :2] - CENTRE[:2], axis=1), 1.5)
    assert np.allclose(pts[:, 2], CENTRE[2])
    assert np.allclose(gaps(pts, CENTRE), math.pi / 2)
    t = tangent(pts, CENTRE)
    # Counter-clockwise seen from above: z x e_r.
    e_r = (pts - CENTRE)[:, :2] / 1.5
    assert np.allclose(t[:, 0], -e_r[:, 1]) and np.allclose(t[:, 1], e_r[:, 0])


@pytest.mark.parametrize("spacing", ["paper", "equalise"])
@pytest.mark.parametrize("n", [2, 3, 4, 8, 12])
def test_even_ring_around_still_target_only_circulates(n, spacing):
    p = MissionParams(pipeline=MissionParams().pipeline.__class__(spacing=spacing))
    pos = ring_positions(n, R, CENTRE, phase=0.4)
    cmd, sub = pipeline_command(pos, CENTRE, params=p, return_sub=True)
    assert np.abs(sub[1:]).max() < 1e-9  # u2 = u3 = u4 = 0
    assert np.allclose(cmd, p.pipeline.v_e * tangent(pos, CENTRE))


def test_u3_pushes_back_into_the_tube_and_vanishes_on_the_centreline():
    pos = np.array([[CENTRE[0] + R + 0.45, CENTRE[1], CENTRE[2]],
                    [CENTRE[0] - R, CENTRE[1], CENTRE[2] + 0.8],
                    [CENTRE[0], CENTRE[1] + R, CENTRE[2]]])
    _, sub = pipeline_command(pos, CENTRE, ring=[True, True, True], return_sub=True)
    assert sub[2, 0, 0] < -0.5  # outside radially: pushed inwards
    assert sub[2, 1, 2] < -0.99  # above the tube: pushed down, full strength
    assert np.allclose(sub[2, 2], 0)


def test_linear_tube_term_is_proportional_then_bounded():
    lin = MissionParams()  # swarmcap: tube = "linear"
    paper = MissionParams.for_method("paper")
    band = lin.pipeline.r_x - lin.pipeline.r_s
    for off, want in ((0.05, 0.05 / band), (0.2, 0.2 / band), (0.45, 1.0)):
        pos = np.array([[CENTRE[0] + R + off, CENTRE[1], CENTRE[2]]])
        _, sub = pipeline_command(pos, CENTRE, params=lin, return_sub=True)
        assert sub[2, 0, 0] == pytest.approx(-want) and np.allclose(sub[2, 0, 1:], 0)
        pos_p = pos - [R - paper.pipeline.r_l, 0, 0]  # as far out of the paper's ring
        _, sub_p = pipeline_command(pos_p, CENTRE, params=paper, return_sub=True)
        if off == 0.05:  # the paper's cubic is flat at the centreline...
            assert abs(sub_p[2, 0, 0]) < 0.5 * want
    # ...and steep halfway out: its slope there, times k3 = 2, is beyond what a vehicle
    # with PX4's 0.24 s dead time follows; the linear term's slope is k3 / band
    x = np.array([0.15, 0.2])
    r_p = paper.pipeline.r_l
    s = [pipeline_command(np.array([[CENTRE[0] + r_p + o, CENTRE[1], CENTRE[2]]]), CENTRE,
                          params=paper, return_sub=True)[1][2, 0, 0] for o in x]
    assert 2.0 * abs(s[1] - s[0]) / 0.05 > 8.0
    assert lin.pipeline.k3 / band < 2.0


def test_spacing_arc_softens_only_a_crowded_ring():
    for n, softer in ((4, False), (16, True)):
        base = MissionParams().replace(pipeline={"r_l": 3.0, "r_c": 6.0})
        pos = ring_positions(n, 3.0, CENTRE)
        a = np.arctan2(pos[0, 1] - CENTRE[1], pos[0, 0] - CENTRE[0]) + 0.05
        pos[0] = CENTRE + [3.0 * np.cos(a), 3.0 * np.sin(a), 0.0]
        u = []
        for arc in (0.0, 1.0):
            p = base.replace(pipeline={"spacing_arc": arc})
            _, sub = pipeline_command(pos, CENTRE, params=p, return_sub=True)
            u.append(np.linalg.norm(sub[3, 0]))
        assert (u[1] < 0.7 * u[0]) if softer else u[1] == pytest.approx(u[0])


def test_u4_paper_pushes_away_from_the_closer_neighbour():
    a = np.array([0.0, 0.6, np.pi, 1.3 * np.pi])
    pos = np.stack([R * np.cos(a), R * np.sin(a), np.zeros(4)], 1) + CENTRE
    for spacing in ("paper", "equalise"):
        p = MissionParams().replace(pipeline={"spacing": spacing})
        _, sub = pipeline_command(pos, CENTRE, params=p, return_sub=True)
        t = tangent(pos, CENTRE)
        assert np.dot(sub[3, 1], t[1]) > 0  # UAV 1 has UAV 0 close behind: speeds up
        assert np.dot(sub[3, 0], t[0]) < 0  # UAV 0 has UAV 1 close ahead: slows down


coord = st.floats(-6, 6, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(coord, coord, coord), min_size=1, max_size=12),
       st.tuples(coord, coord, coord), st.sampled_from(["paper", "equalise"]),
       st.booleans())
def test_commands_bounded_and_finite_for_any_input(points, vt, spacing, duplicate):
    pos = np.array(points, float)
    if duplicate and len(pos) > 1:
        pos[1] = pos[0]  # two UAVs at the same point
    p = MissionParams().replace(pipeline={"spacing": spacing})
    cmd = pipeline_command(pos, CENTRE, target_velocity=vt, params=p)
    assert np.isfinite(cmd).all()
    assert (np.linalg.norm(cmd, axis=1) <= p.pipeline.v_max + 1e-9).all()


def test_degenerate_inputs_finite():
    for pos in (np.array([CENTRE]),  # N = 1, at the ring's centre
                np.array([CENTRE + [R, 0, 0]] * 3),  # all at one point on the centreline
                np.array([CENTRE, CENTRE])):
        cmd = pipeline_command(pos, CENTRE)
        assert np.isfinite(cmd).all()
        assert (np.linalg.norm(cmd, axis=1) <= 5.0 + 1e-9).all()


def _fly(pos, params, seconds, target_velocity=(0.0, 0.0, 0.0)):
    """Ideal velocity tracking, x += v dt, around a target moving at target_velocity."""
    target_velocity = np.asarray(target_velocity, float)
    centre = CENTRE.copy()
    dt = params.dt
    for _ in range(int(seconds / dt)):
        cmd = pipeline_command(pos, centre, target_velocity, params=params)
        pos = pos + cmd * dt
        centre = centre + target_velocity * dt
    return pos, centre


@pytest.mark.parametrize("n, spacing, tol", [(4, "equalise", 0.05), (8, "equalise", 0.05),
                                             (4, "paper", 0.2)])
def test_random_starts_in_the_tube_reach_even_spacing(n, spacing, tol):
    rng = np.random.default_rng(n)
    p = MissionParams().replace(pipeline={"spacing": spacing})
    for _ in range(3):
        az = np.sort(rng.uniform(0, 2 * np.pi, n))
        # Keep starts apart so nobody starts inside another's safety radius.
        az += 0.3 * np.arange(n)
        r = R + rng.uniform(-0.3, 0.3, n)
        z = rng.uniform(-0.3, 0.3, n)
        pos = np.stack([r * np.cos(az), r * np.sin(az), z], 1) + CENTRE
        pos, centre = _fly(pos, p, 60.0)
        assert gap_error(pos, np.ones(n, bool), centre) < tol
        d = np.linalg.norm(pos - centre, axis=1)
        assert (np.abs(d - R) < 0.5).all()


def test_moving_target_is_followed_only_with_feedforward():
    v = np.array([2.0, 0.0, 0.0])
    pos = ring_positions(4, R, CENTRE)
    with_ff, centre = _fly(pos, MissionParams(), 10.0, v)
    assert (np.abs(np.linalg.norm(with_ff - centre, axis=1) - R) < 0.5).all()
    no_ff = MissionParams().replace(pipeline={"feedforward": False})
    without, centre = _fly(pos, no_ff, 10.0, v)
    assert (np.abs(np.linalg.norm(without - centre, axis=1) - R) > 0.5).any()
