"""Evaluation episodes on a live swarm (gcs.flight.episodes) scored as the embedded
simulator scores them, and the PX4 slots of one machine (gcs.analysis.px4_swarm). The
episodes flown on PX4 are tests/test_px4_eval.py's."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from gcs.analysis.px4_swarm import Px4Busy, claim_slot, slots_for
from gcs.flight.episodes import EpisodeScore
from mission.capture import PIPELINE
from mission.params import MissionParams

PARAMS = MissionParams().sized_for(4)


def _out(captured=False, phase=0, filtered=0):
    return SimpleNamespace(captured=captured, phase=np.full(4, phase), filtered=filtered,
                           iterations=np.full(4, 2.0))


def _ring(tpos, r=2.0, angle=0.0, wobble=0.0):
    a = angle + np.arange(4) * np.pi / 2
    rr = r + wobble * np.array([1.0, -1.0, 1.0, -1.0])
    return np.stack([tpos[0] + rr * np.cos(a), tpos[1] + rr * np.sin(a),
                     np.full(4, tpos[2])], 1)


def _fly(score, ticks, pos_of, tpos_of, out_of, dt=PARAMS.dt):
    for k in range(ticks):
        score.tick(k * dt, pos_of(k), tpos_of(k), np.array([0.5, 0, 0]), out_of(k),
                   np.ones(4, bool))
        if score.ended:
            return k
    return ticks


def test_a_captured_episode_is_scored_as_the_simulator_scores_it():
    dt = PARAMS.dt
    score = EpisodeScore(PARAMS, 4, timeout=60.0, hold=3.0, window=3.0)
    start = np.array([[6.0, 0, 3], [0, 6, 3], [-6, 0, 3], [0, -6, 3]])  # _ring's order
    tpos = np.array([0.0, 0.0, 3.0])
    cap_k = 100

    def pos(k):  # straight in to the ring by tick cap_k, then held with a small wobble
        if k < cap_k:
            return start + (_ring(tpos) - start) * k / cap_k
        return _ring(tpos, wobble=0.05 * math.sin(k * dt * 6))

    end = _fly(score, 1000, pos, lambda k: tpos,
               lambda k: _out(captured=k >= cap_k, phase=PIPELINE if k >= 50 else 0))
    row = score.row(7)
    assert row["success"] and row["fail"] == ""
    assert row["capture_time"] == pytest.approx(cap_k * dt)
    assert row["first_pipeline"] == pytest.approx(50 * dt)
    # the hold: flown on 3 s after the capture, then the episode ends
    assert end == pytest.approx(cap_k + 3.0 / dt, abs=1)
    # path until the capture only: each UAV 4 m straight in
    assert row["path_mean"] == pytest.approx(4.0, abs=1e-6)
    assert row["path_total"] == pytest.approx(16.0, abs=1e-6)
    # the wobble: RMS of 0.05 sin about the mean, worst UAV, after the capture
    assert row["ring_wobble"] == pytest.approx(0.05 / math.sqrt(2), rel=0.1)
    assert row["gap_error"] == pytest.approx(0.0, abs=1e-9)
    assert row["collisions"] == 0 and row["min_sep"] == pytest.approx(2.0, abs=0.06)
    assert row["target_speed_mean"] == pytest.approx(0.5)


def test_a_collision_ends_the_episode_as_a_failure():
    score = EpisodeScore(PARAMS, 4, timeout=60.0, hold=0.0, window=30.0)
    tpos = np.array([0.0, 0.0, 3.0])

    def pos(k):
        p = _ring(tpos)
        if k >= 20:  # c1 flies into c2's place
            p[0] = p[1] + np.array([0.1, 0, 0])
        return p

    end = _fly(score, 1000, pos, lambda k: tpos, lambda k: _out())
    row = score.row(1)
    assert end == 20 and not row["success"] and row["fail"] == "collision"
    assert row["collisions"] >= 1 and row["min_sep"] < 2 * PARAMS.pipeline.r_s
    assert math.isnan(row["capture_time"]) and math.isnan(row["ring_wobble"])


def test_leaving_the_arena_and_the_timeout_fail_an_episode():
    tpos = np.array([0.0, 0.0, 3.0])
    score = EpisodeScore(PARAMS, 4, timeout=60.0, hold=0.0, window=30.0)

    def out_of_arena(k):
        p = _ring(tpos)
        p[2, 0] = 1.0 + PARAMS.arena.hi[0] if k >= 30 else p[2, 0]
        return p

    assert _fly(score, 1000, out_of_arena, lambda k: tpos, lambda k: _out()) == 30
    assert score.row(1)["fail"] == "geofence"
    score = EpisodeScore(PARAMS, 4, timeout=1.5, hold=0.0, window=30.0)
    end = _fly(score, 1000, lambda k: _ring(tpos), lambda k: tpos, lambda k: _out())
    assert end == pytest.approx(1.5 / PARAMS.dt, abs=1)
    assert score.row(1)["fail"] == "timeout" and not score.row(1)["success"]


def test_the_wobble_is_also_measured_on_the_ground_stations_view():
    score = EpisodeScore(PARAMS, 4, timeout=60.0, hold=2.0, window=2.0)
    tpos = np.array([0.0, 0.0, 3.0])
    for k in range(200):
        true = _ring(tpos, wobble=0.2 * math.sin(k * 0.3))  # an estimator's error, say
        seen = _ring(tpos, wobble=0.01 * math.sin(k * 0.3))
        score.tick(k * PARAMS.dt, true, tpos, np.zeros(3), _out(captured=True),
                   np.ones(4, bool), (seen, tpos))
        if score.ended:
            break
    row = score.row(1)
    assert row["ring_wobble"] == pytest.approx(0.2 / math.sqrt(2), rel=0.1)
    assert row["ring_wobble_gcs"] == pytest.approx(0.01 / math.sqrt(2), rel=0.1)
    # the view's error from the truth: 0.19 sin(.) radially, along x for c1 and c3
    assert row["view_error_max_m"][0] == pytest.approx(0.19, abs=0.01)
    assert row["view_error_max_m"][2] == 0.0


def test_swarms_on_one_machine_each_claim_a_slot_of_their_own(tmp_path):
    assert slots_for(4) == 2 and slots_for(9) == 1
    a, fa = claim_slot(4, tmp_path)
    b, fb = claim_slot(4, tmp_path)
    assert {a, b} == {0, 1}
    with pytest.raises(Px4Busy, match="no free PX4 slot"):
        claim_slot(4, tmp_path)
    fa.close()  # released: the next swarm takes it
    c, fc = claim_slot(4, tmp_path)
    assert c == a
    fb.close()
    fc.close()
