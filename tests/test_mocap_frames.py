"""Mocap axis conventions and the quaternion conversions to PX4's NED/FRD (mission.frames)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mission.frames import (
    enu_to_mocap,
    enu_to_ned,
    euler_from_quat_ned,
    mocap_to_enu,
    quat_enu_flu_to_ned_frd,
    quat_enu_to_mocap,
    quat_from_axis_angle,
    quat_from_yaw_enu,
    quat_mocap_to_enu,
    quat_mul,
    quat_ned_frd_to_enu_flu,
    quat_normalize,
    quat_rotate,
    yaw_from_quat_ned,
)

finite = st.floats(-100.0, 100.0, allow_nan=False)
points = st.tuples(finite, finite, finite).map(np.array)
quats = (st.tuples(*[st.floats(-1.0, 1.0) for _ in range(4)])
         .filter(lambda q: sum(c * c for c in q) > 0.01).map(quat_normalize))
axes = st.sampled_from(["zup", "yup"])
S2 = math.sqrt(0.5)


def same_rotation(a, b, tol=1e-9) -> bool:
    return abs(abs(float(np.dot(quat_normalize(a), quat_normalize(b)))) - 1.0) < tol


# ------------------------------------------------------------------ positions

def test_zup_is_enu_and_yup_is_motive():
    p = np.array([1.0, 2.0, 3.0])
    assert np.allclose(mocap_to_enu(p, "zup"), p)
    # Motive: x east, y up, z south (ENU = (x, -z, y)).
    assert np.allclose(mocap_to_enu([1.0, 3.0, -2.0], "yup"), p)
    assert np.allclose(enu_to_mocap(p, "yup"), [1.0, 3.0, -2.0])
    batch = np.arange(12.0).reshape(4, 3)
    assert mocap_to_enu(batch, "yup").shape == (4, 3)
    assert np.allclose(mocap_to_enu(batch, "yup")[2], mocap_to_enu(batch[2], "yup"))


def test_bad_axes_refused():
    with pytest.raises(ValueError, match="axes"):
        mocap_to_enu([0, 0, 0], "xup")
    with pytest.raises(ValueError, match="quaternion"):
        quat_normalize([0, 0, 0, 0])


@given(points, axes)
def test_position_round_trip(p, ax):
    assert np.allclose(enu_to_mocap(mocap_to_enu(p, ax), ax), p)
    assert np.allclose(np.linalg.norm(mocap_to_enu(p, ax)), np.linalg.norm(p))


# ------------------------------------------------------------------ orientation

@given(quats, axes)
def test_quat_round_trips(q, ax):
    assert same_rotation(quat_enu_to_mocap(quat_mocap_to_enu(q, ax), ax), q)
    assert same_rotation(quat_ned_frd_to_enu_flu(quat_enu_flu_to_ned_frd(q)), q)
    assert quat_enu_flu_to_ned_frd(q)[0] >= 0.0


@given(quats, axes, points)
def test_body_vectors_agree_in_both_conventions(q_m, ax, b_m):
    """A body vector rotated in mocap axes, then mapped to ENU, equals the body vector
    mapped to body FLU, then rotated by the converted quaternion (change of basis on
    both the world and the body side)."""
    lhs = mocap_to_enu(quat_rotate(q_m, b_m), ax)
    rhs = quat_rotate(quat_mocap_to_enu(q_m, ax), mocap_to_enu(b_m, ax))
    assert np.allclose(lhs, rhs, atol=1e-9)


@given(quats, points)
def test_ned_frd_is_the_same_physical_rotation(q, b_flu):
    """Rotating a body vector in FLU/ENU and mapping to NED equals mapping the body vector
    to FRD and rotating with the NED/FRD quaternion."""
    b_frd = b_flu * np.array([1.0, -1.0, -1.0])
    lhs = enu_to_ned(quat_rotate(q, b_flu))
    rhs = quat_rotate(quat_enu_flu_to_ned_frd(q), b_frd)
    assert np.allclose(lhs, rhs, atol=1e-9)


def test_facing_east_is_yaw_90_in_ned():
    q_east = np.array([1.0, 0.0, 0.0, 0.0])  # FLU aligned with ENU: nose east
    q = quat_enu_flu_to_ned_frd(q_east)
    assert math.isclose(math.degrees(yaw_from_quat_ned(q)), 90.0, abs_tol=1e-9)
    assert np.allclose(q, [S2, 0.0, 0.0, S2])
    # The naive component swap (w, y, x, -z) is the identity here: yaw 0, 90 deg off.
    naive = np.array([q_east[0], q_east[2], q_east[1], -q_east[3]])
    assert abs(math.degrees(yaw_from_quat_ned(naive))) < 1e-9


@pytest.mark.parametrize("yaw_enu_deg, yaw_ned_deg", [(0, 90), (90, 0), (180, -90),
                                                      (-90, 180), (45, 45), (30, 60)])
def test_heading_known_poses(yaw_enu_deg, yaw_ned_deg):
    q = quat_enu_flu_to_ned_frd(quat_from_yaw_enu(math.radians(yaw_enu_deg)))
    got = math.degrees(yaw_from_quat_ned(q))
    assert math.isclose(abs((got - yaw_ned_deg + 180) % 360 - 180), 0.0, abs_tol=1e-9)


def test_pitched_and_rolled():
    # Facing north, nose up 20 deg: -20 deg about the body's left (y) axis.
    north = quat_from_yaw_enu(math.pi / 2)
    nose_up = quat_mul(north, quat_from_axis_angle((0, 1, 0), -math.radians(20)))
    fwd = quat_rotate(nose_up, [1.0, 0.0, 0.0])
    assert fwd[2] > 0.3 and fwd[1] > 0.9  # pointing north and up
    roll, pitch, yaw = euler_from_quat_ned(quat_enu_flu_to_ned_frd(nose_up))
    assert math.isclose(math.degrees(pitch), 20.0, abs_tol=1e-9)
    assert abs(roll) < 1e-9 and abs(yaw) < 1e-9
    # Facing east, right wing down 15 deg: roll +15 in FRD (right side down is positive).
    right_down = quat_from_axis_angle((1, 0, 0), math.radians(15))  # about forward (east)
    left = quat_rotate(right_down, [0.0, 1.0, 0.0])
    assert left[2] > 0.2  # the left wing went up
    roll, pitch, yaw = euler_from_quat_ned(quat_enu_flu_to_ned_frd(right_down))
    assert math.isclose(math.degrees(roll), 15.0, abs_tol=1e-9)
    assert abs(pitch) < 1e-9 and math.isclose(math.degrees(yaw), 90.0, abs_tol=1e-9)


def test_motive_known_poses():
    # Motive's identity: body x_m (forward) along world x_m = east, level.
    q = quat_mocap_to_enu([1.0, 0.0, 0.0, 0.0], "yup")
    assert same_rotation(q, [1.0, 0.0, 0.0, 0.0])
    # +90 deg about Motive's up (y): the nose turns from east to north.
    q_m = quat_from_axis_angle((0, 1, 0), math.pi / 2)
    q = quat_mocap_to_enu(q_m, "yup")
    assert np.allclose(quat_rotate(q, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-12)
    assert math.isclose(yaw_from_quat_ned(quat_enu_flu_to_ned_frd(q)), 0.0, abs_tol=1e-9)
    # Nose up 30 deg facing east: about Motive's z (pointing right/south) by +30 deg.
    q_m = quat_from_axis_angle((0, 0, 1), math.radians(30))
    assert quat_rotate(q_m, [1.0, 0.0, 0.0])[1] > 0.49  # forward got a +y_m (up) part
    roll, pitch, yaw = euler_from_quat_ned(quat_enu_flu_to_ned_frd(quat_mocap_to_enu(q_m,
                                                                                      "yup")))
    assert math.isclose(math.degrees(pitch), 30.0, abs_tol=1e-9)
    assert math.isclose(math.degrees(yaw), 90.0, abs_tol=1e-9) and abs(roll) < 1e-9
    # A zup rigid body's quaternion is ENU as is.
    q = quat_from_yaw_enu(0.7)
    assert np.allclose(quat_mocap_to_enu(q, "zup"), q)


def test_batched_quaternions():
    qs = np.stack([quat_from_yaw_enu(a) for a in (0.0, 0.5, math.pi / 2)])
    yaws = yaw_from_quat_ned(quat_enu_flu_to_ned_frd(qs))
    assert yaws.shape == (3,)
    assert np.allclose(yaws, [math.pi / 2, math.pi / 2 - 0.5, 0.0])
    assert quat_mocap_to_enu(qs, "yup").shape == (3, 4)
