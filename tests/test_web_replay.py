"""Replay of a recording in the live view's scene (web/replay.py, web/view.py)."""

from __future__ import annotations

import asyncio
import socket

import numpy as np
import pytest

from gcs.log.reader import read_recording
from gcs.log.replay import Replay
from web.view import LiveView


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_cursor_shows_the_recorded_state(recorded_flight):
    rec = read_recording(recorded_flight[0])
    r = Replay(rec)
    mid = float(rec.t[len(rec) // 2])
    r.seek(mid + 0.001)
    i = len(rec) // 2
    assert r.index == i and r.state.t == pytest.approx(mid)
    for j, v in enumerate(r.captures + [r.target]):
        assert np.array_equal(v.position, rec.position[i, j])
        assert v.flight_mode == rec.flight_mode[i][j]
    assert np.array_equal(r.state.out.phase, rec.phase[i])
    assert np.array_equal(r.state.out.centre, rec.centre[i])
    ev = rec.event_times()
    assert len(r.state.events) == int((ev <= rec.t[i]).sum()) < len(rec.events)
    # scrubbing is clamped to the recording
    r.seek(-100.0)
    assert r.index == 0
    r.seek(1e9)
    assert r.index == len(rec) - 1


def test_play_at_speed_and_stop_at_the_end(recorded_flight):
    rec = read_recording(recorded_flight[0])
    r = Replay(rec, speed=2.0)
    r.seek(r.t0 + 1.0)
    r.advance(0.5)
    assert r.cursor == pytest.approx(r.t0 + 2.0)
    r.playing = False
    r.advance(5.0)
    assert r.cursor == pytest.approx(r.t0 + 2.0)
    r.playing = True
    r.advance(1e3)
    assert r.cursor == r.t1 and not r.playing
    t, d = r.plot_window(60.0)
    assert d.shape == (len(t), rec.n) and t[-1] == pytest.approx(rec.t[-1])
    assert len(r.trail(0, 5.0)) > 10


def test_live_view_code_draws_the_replay(recorded_flight):
    rec = read_recording(recorded_flight[0])
    r = Replay(rec)

    async def go():
        view = LiveView(r, port=free_port())
        view.start()
        try:
            assert view.replay and not hasattr(view, "_buttons")  # a timeline, no controls
            r.seek(r.t0 + 3.0)
            view.update()
            assert "t = 3.00 s" in view._html["time"]
            assert all(f'data-vehicle="{n}"' in view._html["vehicles"] for n in rec.names)
            # the user scrubs: the cursor follows the slider
            view._slider_h.value = round(r.t0 + 7.5, 2)
            await asyncio.sleep(0.1)
            assert r.cursor == pytest.approx(r.t0 + 7.5, abs=0.01)
            view.update()
            assert view._slider_value == pytest.approx(r.t0 + 7.5, abs=0.01)
            assert np.allclose(view._frames["c1"].position, rec.position[r.index, 0])
            view._toggle_play()
            assert not r.playing and view._play_h.label == "play"
        finally:
            view.stop()

    asyncio.run(go())
