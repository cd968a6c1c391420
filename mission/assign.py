"""Capture-point assignment: which UAV flies to which capture point on the ring.

Three rules, all returning `out[i]` = index of the point assigned to UAV i (each point at
most once):

- `greedy_assign`: the paper's Algorithm 1 (SPEC section 2), kept exactly for the `paper`
  method. Contested points go to the farthest claimant.
- `cyclic_assign`: fast and order-preserving for the 33 Hz loop: UAVs keep their azimuth
  order around the ring centre, so their paths onto the ring do not cross.
- `optimal_assign`: exact bottleneck or sum optimum (scipy), for evaluation and tests.

The njit kernels take preallocated outputs and are callable from other njit code.
"""

import numpy as np
from numba import njit
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

__all__ = [
    "greedy_assign",
    "greedy_assign_kernel",
    "cyclic_assign",
    "cyclic_assign_kernel",
    "optimal_assign",
    "assignment_cost",
]


@njit(cache=True)
def greedy_assign_kernel(pos, pts, out):
    """Algorithm 1 on pos (N,3), pts (K,3), K >= N; writes out (N,) int64; returns rounds.

    Each round every unassigned UAV picks its nearest free point; a point picked once is
    assigned; a point picked several times goes to the farthest claimant, the others
    pick again next round. Every round assigns at least one point, so it ends after at
    most N rounds. Ties: the lowest point index is nearest, the lowest UAV index is
    farthest. Rows are pre-sorted once: O(N K log K + rounds (N + K)).
    """
    n = pos.shape[0]
    k = pts.shape[0]
    d2 = np.empty((n, k))
    for i in range(n):
        for j in range(k):
            dx = pos[i, 0] - pts[j, 0]
            dy = pos[i, 1] - pts[j, 1]
            dz = pos[i, 2] - pts[j, 2]
            d2[i, j] = dx * dx + dy * dy + dz * dz
    order = np.empty((n, k), dtype=np.int64)
    for i in range(n):
        order[i, :] = np.argsort(d2[i, :], kind="mergesort")  # stable: low index first
    cursor = np.zeros(n, dtype=np.int64)  # next candidate in each UAV's sorted row
    taken = np.zeros(k, dtype=np.bool_)
    winner = np.full(k, -1, dtype=np.int64)  # this round's claimant per point
    picked = np.empty(n, dtype=np.int64)
    for i in range(n):
        out[i] = -1
    left = n
    rounds = 0
    while left > 0:
        rounds += 1
        for j in range(k):
            winner[j] = -1
        for i in range(n):
            if out[i] >= 0:
                continue
            c = cursor[i]
            while taken[order[i, c]]:
                c += 1
            cursor[i] = c
            j = order[i, c]
            picked[i] = j
            w = winner[j]
            if w < 0 or d2[i, j] > d2[w, j]:  # strict: the lower index wins ties
                winner[j] = i
        for j in range(k):
            w = winner[j]
            if w >= 0:
                out[w] = j
                taken[j] = True
                left -= 1
    return rounds


@njit(cache=True)
def cyclic_assign_kernel(pos, centre, pts, out):
    """Order-preserving assignment around a ring; pos (N,3), centre (3,), pts (K,3), K >= N.

    UAVs and points are sorted by azimuth about `centre` (ties by index). The UAV of
    azimuth rank r gets the point of rank (s + floor(r K / N)) mod K, for the shift s
    that minimises the worst distance, ties broken by the smaller sum of squared
    distances, then by the smaller s. For K = N that is the plain cyclic shift. Since the
    cyclic order is kept, paths onto the ring do not cross. O(N K). Writes out (N,)
    int64; returns the worst distance.
    """
    n = pos.shape[0]
    k = pts.shape[0]
    if n == 0:
        return 0.0
    az_u = np.empty(n)
    for i in range(n):
        az_u[i] = np.arctan2(pos[i, 1] - centre[1], pos[i, 0] - centre[0])
    az_p = np.empty(k)
    for j in range(k):
        az_p[j] = np.arctan2(pts[j, 1] - centre[1], pts[j, 0] - centre[0])
    ou = np.argsort(az_u, kind="mergesort")
    op = np.argsort(az_p, kind="mergesort")
    best_s = 0
    best_worst = np.inf
    best_sum = np.inf
    for s in range(k):
        worst = 0.0
        ssum = 0.0
        for r in range(n):
            i = ou[r]
            j = op[(s + (r * k) // n) % k]
            dx = pos[i, 0] - pts[j, 0]
            dy = pos[i, 1] - pts[j, 1]
            dz = pos[i, 2] - pts[j, 2]
            q = dx * dx + dy * dy + dz * dz
            ssum += q
            if q > worst:
                worst = q
            if worst > best_worst:  # cannot win this shift any more
                break
        if worst < best_worst or (worst == best_worst and ssum < best_sum):
            best_worst = worst
            best_sum = ssum
            best_s = s
    for r in range(n):
        out[ou[r]] = op[(best_s + (r * k) // n) % k]
    return np.sqrt(best_worst)


def _check(positions, points):
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), got {pos.shape}")
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (K, 3), got {pts.shape}")
    if pts.shape[0] < pos.shape[0]:
        raise ValueError(f"need K >= N points, got K={pts.shape[0]} for N={pos.shape[0]}")
    if not (np.isfinite(pos).all() and np.isfinite(pts).all()):
        raise ValueError("positions and points must be finite")
    return pos, pts


def greedy_assign(positions, points):
    """Paper's Algorithm 1: (N,3) UAV positions, (K,3) points -> (N,) int64 point indices."""
    pos, pts = _check(positions, points)
    out = np.empty(pos.shape[0], dtype=np.int64)
    greedy_assign_kernel(pos, pts, out)
    return out


def cyclic_assign(positions, centre, points):
    """Order-preserving ring assignment (see `cyclic_assign_kernel`) -> (N,) int64."""
    pos, pts = _check(positions, points)
    c = np.ascontiguousarray(centre, dtype=np.float64)
    if c.shape != (3,) or not np.isfinite(c).all():
        raise ValueError(f"centre must be a finite (3,) vector, got shape {c.shape}")
    out = np.empty(pos.shape[0], dtype=np.int64)
    cyclic_assign_kernel(pos, c, pts, out)
    return out


def optimal_assign(positions, points, objective="bottleneck"):
    """Exact assignment minimising an objective over Euclidean distances -> (N,) int64.

    objective="sum": minimise the sum of distances (Hungarian method).
    objective="bottleneck": minimise the worst distance, then the sum among those
    assignments (binary search over the sorted distances with a bipartite-matching
    feasibility check, then the Hungarian method on the allowed edges).
    """
    pos, pts = _check(positions, points)
    n = pos.shape[0]
    if n == 0:
        return np.empty(0, dtype=np.int64)
    dist = np.linalg.norm(pos[:, None, :] - pts[None, :, :], axis=2)
    if objective == "sum":
        rows, cols = linear_sum_assignment(dist)
    elif objective == "bottleneck":
        levels = np.unique(dist)
        lo, hi = 0, levels.size - 1  # levels[hi] is always feasible
        while lo < hi:
            mid = (lo + hi) // 2
            graph = csr_matrix(dist <= levels[mid])
            match = maximum_bipartite_matching(graph, perm_type="column")
            if (match >= 0).all():
                hi = mid
            else:
                lo = mid + 1
        cost = np.where(dist <= levels[lo], dist, np.inf)
        rows, cols = linear_sum_assignment(cost)
    else:
        raise ValueError(f"objective must be 'bottleneck' or 'sum', got {objective!r}")
    out = np.empty(n, dtype=np.int64)
    out[rows] = cols
    return out


def assignment_cost(positions, points, assignment):
    """(worst, mean) Euclidean distance of an assignment; for evaluation and tests."""
    pos = np.asarray(positions, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64)
    if pos.shape[0] == 0:
        return 0.0, 0.0
    d = np.linalg.norm(pos - pts[np.asarray(assignment)], axis=1)
    return float(d.max()), float(d.mean())
