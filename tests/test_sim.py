"""The embedded simulator: determinism, metrics, and the method doing its job."""

from __future__ import annotations

import numpy as np
import pytest

from mission.methods import UNTRACKED_RING, variant_params
from mission.sim import SimOptions, run_episode, scenario
from mission.vehicle import EKF_WANDER_STD, VehicleParams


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
    # The baselines' potential-field ring rings against PX4's delay: about 1 episode in 8
    # is not held for the dwell in 60 s (measured over 16 seeds).
    p = variant_params(method)
    res = [run_episode(p, 4, s) for s in range(6)]
    need = 6 if method in ("swarmcap", "paper") else 4
    assert sum(r.success for r in res) >= need, [r.fail_reason for r in res]
    for r in res:
        assert r.collisions == 0 and r.min_separation >= 2 * p.pipeline.r_s
        if not r.success:
            continue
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


def test_the_filter_keeps_the_separation_it_is_set_to():
    """swarmcap keeps 0.55 m between any two vehicles (PX4's goal: no pair under 0.5 m);
    with the filter as `paper` has it (2 r_s, the target assumed to keep its velocity),
    16 UAVs converging on the ring come closer (seeds 0-5: 0.64 m against 0.58 m; 0.66 and
    0.48 m before the velocity tracker)."""
    plain_filter = {"safety": {"separation": 0.0, "obstacle_accel": 0.0}}
    kept = [run_episode(variant_params("swarmcap"), 16, s) for s in range(6)]
    plain = [run_episode(variant_params("swarmcap", plain_filter), 16, s) for s in range(6)]
    assert all(r.success for r in kept + plain)
    closest, closest_plain = (min(r.min_separation for r in x) for x in (kept, plain))
    assert closest >= 0.5 and closest_plain < closest - 0.05, (closest, closest_plain)


def test_the_held_ring_needs_no_filter_corrections_against_a_runner():
    """Issue 15: corrections should be the exception in steady ring flight. The filter bounds the
    velocities the ring law wants and the velocity tracker flies them (seeds 0-3: no
    correction in 30 s; before the tracker, with its deficit feed-forward ahead of the
    filter, 169-305 per episode, and wobble 0.16-0.18 m against 0.05 m now)."""
    p = variant_params("swarmcap", {"target": {"strategy": "random"}})
    before = variant_params("swarmcap", {"target": {"strategy": "random"},
                                         "pipeline": UNTRACKED_RING})
    now = [run_episode(p, 4, s, SimOptions(hold=30.0)) for s in range(4)]
    then = [run_episode(before, 4, s, SimOptions(hold=30.0)) for s in range(4)]
    assert all(r.success for r in now + then)
    assert sum(r.hold_filtered for r in now) <= 4 < 100 < sum(r.hold_filtered for r in then)
    assert max(r.ring_wobble for r in now) < 0.1 < min(r.ring_wobble for r in then)


def test_a_target_fleeing_from_the_rings_centre_does_not_set_it_into_a_limit_cycle():
    """Inside the ring the fleeing target's push (normalised to full speed) flips with
    the ring's asymmetry: its acceleration dithers at ~1.3 Hz. Fed forward whole, the
    dither set the ring into a limit cycle (the ground station's flights: 0.13 m); fed
    forward only as far as it persists (accel_coherence), the ring holds (0.08 m; the
    worst of seeds 3000-3029). Seed 3011, with 50 Hz telemetry: 0.078 m against 0.164
    m fed forward whole. (Seed 3000, the target pressed against its box's ceiling, was
    the example until the link-loss bound on commands near the fence, mission.geofence,
    damped the cycle there too: 0.019 m.)"""
    opt = SimOptions(hold=80.0, telemetry_rate=50.0)
    now = run_episode(variant_params("swarmcap", {"target": {"strategy": "flee"}}), 4,
                      3011, opt)
    whole = run_episode(variant_params("swarmcap", {"target": {"strategy": "flee"},
                                                    "pipeline": {"accel_coherence": 0.0}}),
                        4, 3011, opt)
    assert now.success and whole.success
    assert now.ring_wobble < 0.1 and whole.ring_wobble > 0.12, (now.ring_wobble,
                                                                 whole.ring_wobble)


def test_telemetry_read_from_a_stream_is_felt_and_checked():
    p = variant_params("swarmcap")
    a = run_episode(p, 4, 2, SimOptions(telemetry_rate=0.0))
    b = run_episode(p, 4, 2, SimOptions(telemetry_rate=50.0))
    assert a.success and b.success and a.capture_time != b.capture_time
    for bad in (-1.0, 0.5, 5000.0):
        with pytest.raises(ValueError, match="telemetry_rate"):
            run_episode(p, 4, 2, SimOptions(telemetry_rate=bad))


def test_timeout_is_reported():
    r = run_episode(variant_params("swarmcap"), 4, 1, SimOptions(timeout=1.0))
    assert not r.success and r.fail_reason == "timeout" and abs(r.duration - 1.0) < 0.05


@pytest.mark.parametrize("strategy", ["flee", "straight", "random"])
def test_swarmcap_captures_a_target_that_keeps_running(strategy):
    # Running at up to 2.5 m/s, bouncing off its box: the method as it flew PX4 in issue
    # 15 (no prediction, the paper's tube term and the velocity-error boost) rings
    # against the delay and often misses the dwell; the delay-robust one does not.
    p = variant_params("swarmcap", {"target": {"strategy": strategy}})
    res = [run_episode(p, 4, s) for s in range(8)]
    assert all(r.success for r in res), [r.fail_reason for r in res]
    assert all(r.collisions == 0 and r.capture_time < 15.0 for r in res)
    old = variant_params("swarmcap-recorded", {"target": {"strategy": strategy}})
    if strategy != "straight":  # straight (bouncing off the box) the old one now captures
        # too, 24 of 24 seeds: near the fence the link-loss bound (mission.geofence) damps
        # its ringing (flee 1 of 24, random 20 of 24)
        assert sum(run_episode(old, 4, s).success for s in range(8)) < 8


def test_the_ring_is_held_steady_after_the_capture():
    # 30 s of ring flight after the capture (game target): PX4 SIH flew the method as it
    # was with a 0.35 m wobble and the separation filter correcting nearly every tick; the
    # model reproduces that (0.29 m), the delay-robust method holds 0.02 m, no corrections.
    opt = SimOptions(hold=30.0)
    new = [run_episode(variant_params("swarmcap"), 4, s, opt) for s in range(4)]
    old = [run_episode(variant_params("swarmcap-recorded"), 4, s, opt) for s in range(4)]
    assert all(r.success for r in new + old)
    assert max(r.ring_wobble for r in new) < 0.05
    assert all(r.hold_filtered <= 10 for r in new)  # of ~1000 ticks x 10 pairs
    assert 0.23 < np.mean([r.ring_wobble for r in old]) < 0.53  # PX4: 0.35 (x / 1.5 .. 1.5)
    assert all(r.hold_filtered > 300 for r in old)
    for r in new:
        assert r.duration == pytest.approx(r.capture_time + 30.0, abs=0.05)
        assert r.hold_min_separation >= 2 * 0.15 and r.hold_min_separation >= r.min_separation


def test_hold_does_not_change_the_capture_and_reports_the_target_speed():
    p = variant_params("swarmcap", {"target": {"strategy": "straight"}})
    a = run_episode(p, 4, 5)
    b = run_episode(p, 4, 5, SimOptions(hold=5.0))
    assert a.success and a.capture_time == b.capture_time
    assert np.array_equal(a.path_lengths, b.path_lengths)
    assert np.isnan(a.ring_wobble) and np.isfinite(b.ring_wobble)
    assert 0.5 < a.target_speed_mean <= a.target_speed_max <= 2.5 + 1e-6


def test_telemetry_delay_is_felt_and_checked():
    p = variant_params("swarmcap")
    a = run_episode(p, 4, 2, SimOptions(telemetry_delay=0.0))
    b = run_episode(p, 4, 2, SimOptions(telemetry_delay=0.1))
    assert a.success and b.success and a.capture_time != b.capture_time
    with pytest.raises(ValueError, match="telemetry_delay"):
        run_episode(p, 4, 2, SimOptions(telemetry_delay=-0.01))


def test_estimator_wander_is_flown_out_by_the_bias_estimate():
    # PX4 SIH's EKF2 velocity is off by 0.1-0.3 m/s for seconds; PX4 flies that error.
    # Estimating it from the telemetry (velocity minus the position's rate) keeps the
    # ring; without, the ring of 16 misses the even gaps (measured: 0 of 6 captured).
    opt = SimOptions(ekf_std=EKF_WANDER_STD, hold=10.0)
    with_bias = [run_episode(variant_params("swarmcap"), 4, s, opt) for s in range(4)]
    without = [run_episode(variant_params("swarmcap", {"bias_tau": 0.0}), 4, s, opt)
               for s in range(4)]
    assert all(r.success for r in with_bias)
    assert np.mean([r.ring_wobble for r in with_bias]) < 0.12
    assert np.mean([r.ring_wobble for r in without if r.success]) > 0.15
    r1 = run_episode(variant_params("swarmcap"), 4, 1, opt)
    assert r1.capture_time == with_bias[1].capture_time  # seeded


@pytest.mark.parametrize("variant", [dict(lag=1.5), dict(delay=0.06), dict(gain=0.8)])
def test_swarmcap_is_robust_to_the_vehicle(variant):
    # The mission predicts with the nominal model; the vehicles fly a different one.
    opt = SimOptions(vehicle=VehicleParams().variant(**variant), hold=10.0)
    for strategy in ("game", "straight"):
        p = variant_params("swarmcap", {"target": {"strategy": strategy}})
        res = [run_episode(p, 4, s, opt) for s in range(4)]
        assert all(r.success and r.collisions == 0 for r in res), (strategy, variant)
        assert max(r.ring_wobble for r in res) < 0.25


def test_the_position_estimate_error_misplaces_the_vehicles_in_the_missions_view():
    # PX4 SIH's EKF2 places each vehicle 0.2-0.4 m off its true position for seconds
    # (EKF_POS_WANDER_*, measured on eval --backend px4's episodes). The mission forms its
    # ring on what it sees, the episode is scored on the truth: a rougher ring, the same
    # random streams when the error is off.
    from mission.vehicle import EKF_POS_WANDER_STD

    p = variant_params("swarmcap")
    exact = [run_episode(p, 4, s, SimOptions(hold=5.0)) for s in range(3)]
    off = [run_episode(p, 4, s, SimOptions(hold=5.0, ekf_pos_std=EKF_POS_WANDER_STD))
           for s in range(3)]
    assert all(r.success for r in exact) and all(r.collisions == 0 for r in off)
    assert np.mean([r.ring_wobble for r in off]) > 3 * np.mean([r.ring_wobble for r in exact])
    again = run_episode(p, 4, 1, SimOptions(hold=5.0))
    assert again.capture_time == exact[1].capture_time
