"""Capture logic: per-UAV phases, the pursuit/capture switch, and the success test.

Phases (SPEC.md section 4): search -> pursuit -> capture -> captured. The paper's capture
phase has two parts here: `approach` (tracking the assigned rotating capture point) and
`pipeline` (the four-term ring controller, once within r_x of that point). A vehicle
that drops out is `lost`: it leaves the ring and the others re-assign for N - 1.

Success (SPEC.md's [choice]): every active capture UAV within r_l +- r_x of the target,
every angular gap between ring neighbours (around the target) within +-gap_tolerance of
2 pi / N, held for `dwell` seconds. The capture time is the instant the dwell completes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SEARCH, PURSUIT, APPROACH, PIPELINE, CAPTURED, LOST = 0, 1, 2, 3, 4, 5
PHASE_NAMES = ("search", "pursuit", "approach", "pipeline", "captured", "lost")


@njit(cache=True)
def in_capture(phase):
    """True for the phases that count as on (or joining) the ring."""
    return phase == APPROACH or phase == PIPELINE or phase == CAPTURED


@njit(cache=True)
def update_phases(kp, pos, active, phase, assigned, k, ring_angle, centre, tpos,
                  target_known):
    """Advance every UAV's phase in place; True if the assignment must be recomputed.

    A re-assignment is due when a UAV joins the capture phase or one drops out.
    """
    need = False
    for i in range(pos.shape[0]):
        if not active[i]:
            if phase[i] != LOST:
                phase[i] = LOST
                need = True
            continue
        if phase[i] == LOST:
            phase[i] = SEARCH
            need = True
        if not target_known:
            phase[i] = SEARCH
            continue
        dx = pos[i, 0] - centre[0]
        dy = pos[i, 1] - centre[1]
        dz = pos[i, 2] - centre[2]
        dc = math.sqrt(dx * dx + dy * dy + dz * dz)
        p = phase[i]
        if p == SEARCH:
            p = PURSUIT
        if p == PURSUIT and dc < kp.r_c:
            p = APPROACH
            need = True
        elif in_capture(p) and dc > kp.r_c + kp.hysteresis:
            p = PURSUIT
        if p == APPROACH and assigned[i] >= 0 and k > 0:
            a = ring_angle + 2 * math.pi * assigned[i] / k
            px = centre[0] + kp.r_l * math.cos(a) - pos[i, 0]
            py = centre[1] + kp.r_l * math.sin(a) - pos[i, 1]
            pz = centre[2] - pos[i, 2]
            if math.sqrt(px * px + py * py + pz * pz) < kp.r_x:
                p = PIPELINE
        phase[i] = p
    return need


@njit(cache=True)
def gap_error(pos, active, tpos):
    """Largest |gap - 2 pi/N| / (2 pi/N) over the angular gaps around tpos (active UAVs)."""
    n = 0
    az = np.empty(pos.shape[0])
    for i in range(pos.shape[0]):
        if active[i]:
            az[n] = math.atan2(pos[i, 1] - tpos[1], pos[i, 0] - tpos[0])
            n += 1
    if n < 2:
        return 0.0
    a = np.sort(az[:n])
    even = 2 * math.pi / n
    worst = abs(a[0] + 2 * math.pi - a[n - 1] - even)
    for q in range(n - 1):
        worst = max(worst, abs(a[q + 1] - a[q] - even))
    return worst / even


@njit(cache=True)
def success_condition(kp, pos, active, tpos, tolerance):
    """Eq. 1 for every active UAV, and every ring gap within +-tolerance of even."""
    n = 0
    for i in range(pos.shape[0]):
        if not active[i]:
            continue
        n += 1
        dx = pos[i, 0] - tpos[0]
        dy = pos[i, 1] - tpos[1]
        dz = pos[i, 2] - tpos[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if d < kp.r_l - kp.r_x or d > kp.r_l + kp.r_x:
            return False
    if n == 0:
        return False
    return gap_error(pos, active, tpos) <= tolerance
