"""Geometry of the live view, pure numpy: the pipeline's torus, the capture points, a
quadrotor model, the geofence box's edges, trails, attitude in the world frame."""

from __future__ import annotations

import math

import numpy as np

from mission.frames import quat_ned_frd_to_enu_flu, quat_to_matrix  # noqa: F401 (scene's API)
from mission.pipeline import capture_points as _capture_points

# RGB colours of the capture UAVs by phase (mission.capture.PHASE_NAMES order) and of the
# target.
PHASE_COLOURS = (
    (150, 150, 150),  # search
    (255, 140, 0),  # pursuit
    (230, 200, 0),  # approach
    (30, 140, 255),  # pipeline
    (20, 180, 60),  # captured
    (70, 70, 70),  # lost
)
TARGET_COLOUR = (220, 30, 30)
IDLE_COLOUR = (120, 120, 160)  # a capture UAV before the first tick


def torus(r_l: float, r_x: float, n_major: int = 48, n_minor: int = 16):
    """(vertices (n_major * n_minor, 3), faces (2 n_major n_minor, 3)) of a torus around
    the z axis at the origin: centreline radius r_l, tube radius r_x."""
    if not 0 < r_x < r_l:
        raise ValueError(f"torus: need 0 < r_x < r_l, got r_x {r_x}, r_l {r_l}")
    u = 2 * np.pi * np.arange(n_major) / n_major
    v = 2 * np.pi * np.arange(n_minor) / n_minor
    uu, vv = np.meshgrid(u, v, indexing="ij")
    rho = r_l + r_x * np.cos(vv)
    verts = np.stack([rho * np.cos(uu), rho * np.sin(uu), r_x * np.sin(vv)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    a = i * n_minor + j
    b = ((i + 1) % n_major) * n_minor + j
    c = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
    d = i * n_minor + (j + 1) % n_minor
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                            np.stack([a, c, d], -1).reshape(-1, 3)])
    return verts, faces.astype(np.uint32)


def circle(r: float, n: int = 96) -> np.ndarray:
    """(n, 2, 3) line segments of a horizontal circle of radius r around the origin."""
    a = 2 * np.pi * np.arange(n + 1) / n
    p = np.stack([r * np.cos(a), r * np.sin(a), np.zeros(n + 1)], 1)
    return np.stack([p[:-1], p[1:]], 1)


def capture_points(centre, r_l: float, k: int, angle: float) -> np.ndarray:
    """(K, 3) capture points: K evenly on the centreline, the first at `angle` (as the
    mission places them); (0, 3) for k = 0."""
    if k < 1:
        return np.zeros((0, 3))
    return _capture_points(centre, r_l, k, angle)


def box_edges(lo, hi) -> np.ndarray:
    """(12, 2, 3) edges of the axis-aligned box lo..hi."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[(hi if (k >> d) & 1 else lo)[d] for d in range(3)] for k in range(8)])
    edges = [(a, a | (1 << d)) for a in range(8) for d in range(3) if not (a >> d) & 1]
    return np.stack([corners[[a for a, _ in edges]], corners[[b for _, b in edges]]], 1)


def _box(centre, size):
    c, s = np.asarray(centre, float), np.asarray(size, float) / 2
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * s + c
    f = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
         (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    return v, np.array(f)


def _disc(centre, r, n=12, h=0.01):
    c = np.asarray(centre, float)
    a = 2 * np.pi * np.arange(n) / n
    ring = np.stack([r * np.cos(a), r * np.sin(a), np.zeros(n)], 1)
    v = np.vstack([c + [0, 0, h], c + ring + [0, 0, h], c - [0, 0, h], c + ring - [0, 0, h]])
    top = [(0, 1 + k, 1 + (k + 1) % n) for k in range(n)]
    bot = [(n + 1, n + 2 + (k + 1) % n, n + 2 + k) for k in range(n)]
    side = []
    for k in range(n):
        a0, a1, b0, b1 = 1 + k, 1 + (k + 1) % n, n + 2 + k, n + 2 + (k + 1) % n
        side += [(a0, b0, b1), (a0, b1, a1)]
    return v, np.array(top + bot + side)


def quadrotor(arm: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of a small X quadrotor in its body frame (x forward, y left,
    z up): two crossed arms, four rotor discs and a nose block on +x."""
    parts = []
    for ang in (math.pi / 4, -math.pi / 4):
        v, f = _box((0, 0, 0), (2 * arm, 0.04, 0.03))
        rot = np.array([[math.cos(ang), -math.sin(ang), 0], [math.sin(ang), math.cos(ang), 0],
                        [0, 0, 1]])
        parts.append((v @ rot.T, f))
    for ang in (math.pi / 4, 3 * math.pi / 4, -3 * math.pi / 4, -math.pi / 4):
        parts.append(_disc((arm * math.cos(ang), arm * math.sin(ang), 0.03), 0.4 * arm))
    parts.append(_box((0.12, 0, 0), (0.12, 0.08, 0.06)))
    parts.append(_box((0, 0, -0.02), (0.12, 0.12, 0.06)))
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(np.asarray(f) + off)
        off += len(v)
    return np.vstack(verts).astype(np.float32), np.vstack(faces).astype(np.uint32)


def matrix_to_quat(r) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix (Shepperd's method), w >= 0."""
    r = np.asarray(r, float)
    tr = np.trace(r)
    if tr > 0:
        s = 2 * math.sqrt(1 + tr)
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * math.sqrt(1 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0] * 4
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = s / 4
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q = np.array(q)
    return q if q[0] >= 0 else -q


def attitude_enu(q_ned) -> np.ndarray:
    """(w, x, y, z), w >= 0, of the FLU body in the ENU world from PX4's FRD body in NED;
    one quaternion or an (M, 4) array of them (identity where one is not finite or zero)."""
    q = np.array(q_ned, float)
    bad = ~np.isfinite(q).all(axis=-1) | (np.linalg.norm(np.nan_to_num(q), axis=-1) < 1e-9)
    q[bad] = (1.0, 0.0, 0.0, 0.0)
    out = quat_ned_frd_to_enu_flu(q)
    out = np.where(out[..., :1] < 0, -out, out)
    out[bad] = (1.0, 0.0, 0.0, 0.0)
    return out


def trail_segments(points: np.ndarray, colour, background=(255, 255, 255)):
    """(segments (M-1, 2, 3), colours (M-1, 2, 3) uint8) of a polyline, oldest first,
    fading from the background colour to `colour`."""
    p = np.asarray(points, float)
    m = len(p)
    if m < 2:
        return np.zeros((0, 2, 3)), np.zeros((0, 2, 3), np.uint8)
    w = np.linspace(0.0, 1.0, m)[:, None]
    c = (1 - w) * np.asarray(background, float) + w * np.asarray(colour, float)
    seg = np.stack([p[:-1], p[1:]], 1)
    col = np.stack([c[:-1], c[1:]], 1).astype(np.uint8)
    return seg, col
