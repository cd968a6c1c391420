"""gcs.analysis.truth: a recording held against the simulator's truth lines."""

from types import SimpleNamespace

import numpy as np
import pytest

from gcs.analysis.truth import estimate_error, north_check


def _flight(turn_deg: float = 0.0, offset=(0.0, 0.0, 0.0)):
    """Truth at 2 Hz of one UAV flying a loop (and a hovering target); the recording at
    33 Hz of the same flight seen in a frame turned by turn_deg about up and shifted."""
    t = np.arange(0.0, 20.0, 0.5)
    path = np.stack([3 * np.sin(0.4 * t), 4 * np.sin(0.3 * t), 2 + 0 * t], axis=1)
    lines = [{"wall": 1000.0 + ti, "vehicles": [{"position_enu": list(p)},
                                                  {"position_enu": [0.0, 0.0, 2.0]}]}
             for ti, p in zip(t, path, strict=True)]
    tr = np.arange(0.0, 20.0, 0.03)
    a = np.radians(turn_deg)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    seen = np.stack([3 * np.sin(0.4 * tr), 4 * np.sin(0.3 * tr), 2 + 0 * tr], axis=1)
    seen = seen @ rot.T + np.asarray(offset)
    position = np.stack([seen, np.tile([0.0, 0.0, 2.0], (tr.size, 1))], axis=1)
    rec = SimpleNamespace(wall=((1000.0 + tr) * 1e9).astype(np.int64), position=position,
                          captures=["c1"], target="target")
    return rec, lines


def test_a_true_frame_is_north_and_its_error_is_zero():
    rec, lines = _flight()
    north = north_check(rec, lines)["c1"]
    assert north["slope"] == pytest.approx(1.0, abs=0.01) and abs(north["turn_deg"]) < 0.5
    assert north["correlation"] > 0.999 and north["moved_m"] > 10
    err = estimate_error(rec, lines)
    assert err["c1"]["p95"] < 0.01 and err["target"]["median"] < 1e-9


@pytest.mark.parametrize("turn", [90.0, -90.0, 180.0, 20.0])
def test_a_turned_frame_shows_as_its_turn(turn):
    rec, lines = _flight(turn)
    north = north_check(rec, lines)["c1"]
    got = north["turn_deg"] if turn != 180.0 else abs(north["turn_deg"])  # +-180 alike
    assert got == pytest.approx(turn, abs=0.5)
    if abs(turn) >= 90.0:
        assert abs(north["slope"] - 1.0) > 0.4, north


def test_a_shifted_frame_is_still_north_but_off_by_the_shift():
    rec, lines = _flight(offset=(0.3, -0.4, 0.0))
    assert abs(north_check(rec, lines)["c1"]["turn_deg"]) < 0.5
    assert estimate_error(rec, lines)["c1"]["median"] == pytest.approx(0.5, abs=0.01)


def test_a_window_without_the_recording_is_left_out():
    rec, lines = _flight()
    assert north_check(rec, lines, 2000.0, 3000.0) == {}
    assert estimate_error(rec, lines, 2000.0, 3000.0) == {}
