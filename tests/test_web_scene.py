"""The live view's geometry (mission.scene): pure numpy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission import scene


@pytest.mark.parametrize("r_l, r_x", [(1.5, 0.5), (3.0, 0.2)])
def test_torus_radii(r_l, r_x):
    v, f = scene.torus(r_l, r_x, n_major=40, n_minor=12)
    assert v.shape == (40 * 12, 3) and f.shape == (2 * 40 * 12, 3)
    assert f.min() == 0 and f.max() == len(v) - 1
    rho = np.hypot(v[:, 0], v[:, 1])
    # every vertex lies on the tube: r_x from the centreline circle of radius r_l
    np.testing.assert_allclose(np.hypot(rho - r_l, v[:, 2]), r_x, atol=1e-12)
    assert rho.min() == pytest.approx(r_l - r_x) and rho.max() == pytest.approx(r_l + r_x)
    # consistent outward orientation: face normals point away from the centreline
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    m = (a + b + c) / 3
    ring = np.stack([m[:, 0], m[:, 1], 0 * m[:, 2]], 1)
    ring = ring / np.linalg.norm(ring, axis=1, keepdims=True) * r_l
    assert (np.einsum("ij,ij->i", n, m - ring) > 0).all()


def test_torus_rejects_bad_radii():
    with pytest.raises(ValueError):
        scene.torus(1.0, 1.5)


def test_capture_points_even_on_centreline():
    c = np.array([2.0, -1.0, 3.0])
    for k in (1, 3, 4, 7):
        p = scene.capture_points(c, 1.5, k, 0.3)
        assert p.shape == (k, 3)
        np.testing.assert_allclose(np.linalg.norm(p[:, :2] - c[:2], axis=1), 1.5)
        np.testing.assert_allclose(p[:, 2], 3.0)
        ang = np.arctan2(p[:, 1] - c[1], p[:, 0] - c[0])
        np.testing.assert_allclose(ang[0], 0.3)
        gaps = np.diff(np.unwrap(ang))
        np.testing.assert_allclose(gaps, 2 * math.pi / k)
    assert scene.capture_points(c, 1.5, 0, 0.0).shape == (0, 3)


def test_circle_and_box():
    seg = scene.circle(2.0, 32)
    assert seg.shape == (32, 2, 3)
    np.testing.assert_allclose(np.linalg.norm(seg[:, :, :2], axis=2), 2.0)
    np.testing.assert_allclose(seg[1:, 0], seg[:-1, 1])
    e = scene.box_edges((-1, -2, 0), (1, 2, 3))
    assert e.shape == (12, 2, 3)
    lengths = np.sort(np.linalg.norm(e[:, 1] - e[:, 0], axis=1))
    np.testing.assert_allclose(lengths, [2] * 4 + [3] * 4 + [4] * 4)


def test_attitude_ned_to_enu():
    # level, nose north: the FLU body's x axis is world +y (north), z is up
    r = scene.quat_to_matrix(scene.attitude_enu([1.0, 0, 0, 0]))
    np.testing.assert_allclose(r[:, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(r[:, 2], [0, 0, 1], atol=1e-12)
    # yaw 90 deg in NED (nose east): world +x
    q = [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]
    r = scene.quat_to_matrix(scene.attitude_enu(q))
    np.testing.assert_allclose(r[:, 0], [1, 0, 0], atol=1e-12)
    # round trip through the matrix
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q *= np.sign(q[0])
        np.testing.assert_allclose(scene.matrix_to_quat(scene.quat_to_matrix(q)), q, atol=1e-9)


def test_trail_fades_and_quadrotor_mesh():
    p = np.arange(15, dtype=float).reshape(5, 3)
    seg, col = scene.trail_segments(p, (0, 0, 255))
    assert seg.shape == (4, 2, 3) and col.dtype == np.uint8
    assert tuple(col[0, 0]) == (255, 255, 255) and tuple(col[-1, 1]) == (0, 0, 255)
    assert scene.trail_segments(p[:1], (0, 0, 0))[0].shape == (0, 2, 3)
    v, f = scene.quadrotor()
    assert f.max() < len(v) and np.abs(v).max() < 0.5
