"""Target strategies: bounded by the target's v_max, kept in its box, doing what they say."""

from __future__ import annotations

import numpy as np
import pytest

from mission.evader import evader_command, slew_limited, target_kernel, waypoint_array
from mission.geofence import target_box
from mission.params import MissionParams


def _run(strategy, seconds=40.0, waypoints=(), pursuer_speed=0.0):
    p = MissionParams().replace(target={"strategy": strategy, "waypoints": list(waypoints),
                                        "heading": 0.7})
    kp, tk = p.kernel(), target_kernel(p.target)
    wp = waypoint_array(p.target)
    tpos = np.array([0.0, 0.0, 3.0])
    tvel = np.zeros(3)
    pos = np.array([[-4.0, -1.0, 3.0], [3.0, -3.0, 3.0]])
    vel = np.zeros((2, 3))
    state = np.array([tk.heading, 0.0])
    out = np.zeros(3)
    lo, hi = target_box(kp)
    track, speeds = [], []
    np.random.seed(0)
    for _ in range(int(seconds / p.dt)):
        evader_command(kp, tk, tpos, tvel, pos, vel, np.ones(2, bool), wp, state, out)
        speeds.append(np.linalg.norm(out))
        # The target's velocity follows the command with a 0.3 s lag.
        tvel = tvel + (out - tvel) * p.dt / 0.3
        tpos = tpos + tvel * p.dt
        if pursuer_speed:
            d = tpos - pos
            pos = pos + pursuer_speed * p.dt * d / np.linalg.norm(d, axis=1, keepdims=True)
        track.append(tpos.copy())
    return np.array(track), np.array(speeds), p, lo, hi


@pytest.mark.parametrize("strategy", ["game", "flee", "straight", "random", "scripted",
                                      "still"])
def test_bounded_and_kept_in_its_box(strategy):
    wps = [(-5, -5, 2.5), (5, 5, 3.5)] if strategy == "scripted" else ()
    track, speeds, p, lo, hi = _run(strategy, waypoints=wps, pursuer_speed=1.0)
    assert (speeds <= p.target.v_max + 1e-9).all()
    assert (track >= lo - 0.3).all() and (track <= hi + 0.3).all()


def test_game_and_flee_move_away_from_the_pursuers():
    for s in ("game", "flee"):
        track, _, _, _, _ = _run(s, seconds=1.0)
        assert np.linalg.norm(track[-1] - [-4.0, -1.0, 3.0]) > np.linalg.norm(
            [4.0, 1.0, 0.0])


def test_straight_runner_turns_at_the_walls_and_scripted_visits_waypoints():
    track, _, _, lo, hi = _run("straight", seconds=60.0)
    # It turns where braking would no longer stop it in time: within 3 m of each wall.
    assert track[:, 0].max() > hi[0] - 3.0 and track[:, 0].min() < lo[0] + 3.0
    wps = [(-4, -4, 2.5), (4, 4, 3.5), (4, -4, 3.0)]
    track, _, _, _, _ = _run("scripted", seconds=40.0, waypoints=wps)
    for w in wps:
        assert np.linalg.norm(track - w, axis=1).min() < 0.6


def test_game_target_flies_its_own_capability_whatever_the_pursuers_method():
    """The game target's command depends on its own accel_time and a_max, not the
    pursuers' (issue 15: under `paper`, accel_time 0.03 s, it barely moved)."""
    tpos = np.array([0.0, 0.0, 3.0])
    pos = np.array([[-3.0, 0.0, 3.0]])
    vel = np.array([[1.0, 0.0, 0.0]])
    outs = []
    from mission.methods import variant_params

    for method in ("swarmcap", "paper"):
        p = variant_params(method, {"target": {"strategy": "game"}})
        assert method != "paper" or p.game.accel_time == 0.03
        out = np.zeros(3)
        evader_command(p.kernel(), target_kernel(p.target), tpos, np.zeros(3), pos, vel,
                       np.ones(1, bool), waypoint_array(p.target), np.zeros(2), out)
        outs.append(out.copy())
    np.testing.assert_allclose(outs[0], outs[1], atol=1e-12)
    assert outs[0][0] > 0.1 and abs(outs[0][1]) < 1e-9  # straight away from the pursuer
    slow = MissionParams().replace(target={"strategy": "game", "a_max": 0.5})
    out = np.zeros(3)
    evader_command(slow.kernel(), target_kernel(slow.target), tpos, np.zeros(3), pos, vel,
                   np.ones(1, bool), waypoint_array(slow.target), np.zeros(2), out)
    # a_e is bounded by the target's own a_max: |cmd - v| <= a_max accel_time
    assert np.linalg.norm(out) <= 0.5 * slow.target.accel_time + 1e-9


def test_a_flown_targets_command_turns_within_its_own_acceleration_limit():
    """The ground station flies the target on a PX4 vehicle (its tilt limit allows 6.5
    m/s^2): its command moves at most a_max dt per tick, so a fleeing target dithering
    at full speed realises its own a_max, not the airframe's."""
    prev, cmd = np.array([2.5, 0.0, 0.0]), np.array([-2.5, 0.0, 0.0])
    step = 4.0 * 0.03
    out = slew_limited(prev, cmd, step)
    assert np.linalg.norm(out - prev) == pytest.approx(step)
    assert out[0] < prev[0] and out[1] == 0.0
    small = prev + np.array([0.0, 0.05, 0.0])
    assert np.array_equal(slew_limited(prev, small, step), small)
    assert np.array_equal(slew_limited(None, cmd, step), cmd)
