"""Capture logic: phase switches, the success test, re-assignment on dropout."""

from __future__ import annotations

import math

import numpy as np
from conftest import ring_positions

from mission.capture import (
    APPROACH,
    LOST,
    PIPELINE,
    PURSUIT,
    SEARCH,
    gap_error,
    success_condition,
    update_phases,
)
from mission.params import MissionParams

KP = MissionParams().kernel()
TARGET = np.array([0.0, 0.0, 3.0])


def _phases(pos, phase, assigned=None, k=0, known=True, active=None):
    n = len(pos)
    active = np.ones(n, bool) if active is None else active
    assigned = np.full(n, -1, np.int64) if assigned is None else assigned
    need = update_phases(KP, pos, active, phase, assigned, k, 0.0, TARGET, TARGET, known)
    return phase, need


def test_search_until_known_then_pursuit_then_capture_at_r_c():
    pos = np.array([[20.0, 0, 3], [KP.r_c - 0.1, 0, 3]])
    phase = np.full(2, SEARCH, np.int64)
    phase, _ = _phases(pos, phase, known=False)
    assert (phase == SEARCH).all()
    phase, need = _phases(pos, phase)
    assert list(phase) == [PURSUIT, APPROACH] and need


def test_hysteresis_and_handover_to_pipeline():
    phase = np.array([APPROACH, APPROACH, APPROACH], np.int64)
    assigned = np.array([0, 1, 2], np.int64)
    pts = ring_positions(3, KP.r_l, TARGET)
    pos = np.array([pts[0] + [0.1, 0, 0],  # within r_x of its point
                    [KP.r_c + 0.5, 0, 3],  # beyond r_c, inside the hysteresis
                    [KP.r_c + KP.hysteresis + 0.1, 0, 3]])  # beyond it
    phase, _ = _phases(pos, phase, assigned, k=3)
    assert list(phase) == [PIPELINE, APPROACH, PURSUIT]


def test_dropout_marks_lost_and_asks_for_reassignment():
    pos = ring_positions(3, KP.r_l, TARGET)
    phase = np.full(3, PIPELINE, np.int64)
    phase, need = _phases(pos, phase, np.arange(3), 3, active=np.array([True, False, True]))
    assert phase[1] == LOST and need


def test_success_needs_band_and_even_gaps():
    active = np.ones(4, bool)
    even = ring_positions(4, KP.r_l, TARGET, phase=0.2)
    assert success_condition(KP, even, active, TARGET, 0.2)
    assert gap_error(even, active, TARGET) < 1e-12
    # 15 % gap error passes at +-20 %, fails at +-10 %.
    a = np.array([0, 0.5, 1.0, 1.5]) * math.pi
    a[1] += 0.15 * math.pi / 2
    uneven = np.stack([KP.r_l * np.cos(a), KP.r_l * np.sin(a), np.full(4, 3.0)], 1)
    assert abs(gap_error(uneven, active, TARGET) - 0.15) < 1e-9
    assert success_condition(KP, uneven, active, TARGET, 0.2)
    assert not success_condition(KP, uneven, active, TARGET, 0.1)
    # One UAV outside the band.
    out = even.copy()
    out[0, :2] *= (KP.r_l + KP.r_x + 0.05) / KP.r_l
    assert not success_condition(KP, out, active, TARGET, 0.2)
    # A lost UAV no longer counts: three left, evenly spread.
    three = np.vstack([ring_positions(3, KP.r_l, TARGET), [[50.0, 0, 3]]])
    assert success_condition(KP, three, np.array([1, 1, 1, 0], bool), TARGET, 0.2)
