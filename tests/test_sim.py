"""The embedded simulator: determinism, metrics, and the method doing its job."""

from __future__ import annotations

import numpy as np
import pytest

from mission.methods import variant_params
from mission.sim import SimOptions, run_episode, scenario


def test_scenario_is_fixed_by_its_seed_and_spread_out():
    p = variant_params("swarmcap")
    a = scenario(7, 6, p)
    b = scenario(7, 6, p)
    c = scenario(8, 6, p)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    pts = np.vstack([a[0], a[1]])
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(7) * 99
    assert d.min() >= 1.0


def test_episode_is_deterministic_with_noise_and_gusts():
    p = variant_params("swarmcap", {"target": {"strategy": "random"}})
    opt = SimOptions(noise_std=0.02, gust_std=0.5)
    r1 = run_episode(p, 4, 3, opt)
    r2 = run_episode(p, 4, 3, opt)
    assert r1.capture_time == r2.capture_time or (np.isnan(r1.capture_time)
                                                  and np.isnan(r2.capture_time))
    assert np.array_equal(r1.path_lengths, r2.path_lengths)


@pytest.mark.parametrize("method", ["swarmcap", "paper", "pursuit-field", "pn-field"])
def test_methods_capture_the_game_playing_target(method):
    p = variant_params(method)
    res = [run_episode(p, 4, s) for s in range(6)]
    assert all(r.success for r in res), [r.fail_reason for r in res]
    for r in res:
        assert r.collisions == 0 and r.min_separation >= 2 * p.pipeline.r_s
        assert 0 < r.capture_time < p.capture.timeout
        assert r.first_pipeline_time <= r.capture_time or method.endswith("field")
        assert r.gap_error <= p.capture.gap_tolerance + 1e-9
        assert (r.path_lengths > 0).all()


def test_recorded_trajectory_ends_on_the_ring():
    p = variant_params("swarmcap")
    r = run_episode(p, 4, 11, SimOptions(record_every=1))
    assert r.success and r.positions.shape[1:] == (4, 3) and len(r.times) == len(r.target)
    d = np.linalg.norm(r.positions[-1] - r.target[-1], axis=1)
    assert (np.abs(d - p.pipeline.r_l) <= p.pipeline.r_x).all()
    # Path lengths agree with the recorded track.
    steps = np.linalg.norm(np.diff(r.positions, axis=0), axis=2).sum(0)
    assert np.allclose(steps, r.path_lengths, rtol=0.02)


def test_swarmcap_scales_where_the_paper_spacing_stalls():
    ours = [run_episode(variant_params("swarmcap"), 16, s) for s in range(4)]
    assert all(r.success for r in ours)
    paper = [run_episode(variant_params("paper-cyclic", {"game": {"solver": "riccati"}}), 16, s,
                         SimOptions(timeout=30.0)) for s in range(4)]
    assert sum(r.success for r in paper) < 4


def test_without_the_filter_a_crowded_ring_collides_and_fails_there():
    res = [run_episode(variant_params("swarmcap-nofilter"), 16, s) for s in range(4)]
    failed = [r for r in res if r.fail_reason == "collision"]
    assert failed and all(r.collisions > 0 and r.min_separation < 0.3 for r in failed)


def test_timeout_is_reported():
    r = run_episode(variant_params("swarmcap"), 4, 1, SimOptions(timeout=1.0))
    assert not r.success and r.fail_reason == "timeout" and abs(r.duration - 1.0) < 0.05


@pytest.mark.parametrize("strategy", ["straight", "random"])
def test_swarmcap_captures_a_target_that_keeps_running(strategy):
    # Bouncing off its box at full speed: needs the ring's velocity-error boost (k_vel);
    # without it the tube term rings against PX4's lag and few episodes succeed.
    p = variant_params("swarmcap", {"target": {"strategy": strategy}})
    res = [run_episode(p, 4, s) for s in range(8)]
    assert all(r.success for r in res), [r.fail_reason for r in res]
    slow = variant_params("swarmcap", {"target": {"strategy": strategy},
                                       "pipeline": {"k_vel": 0.0}})
    assert sum(run_episode(slow, 4, s).success for s in range(8)) < 8
