"""Replay of a recording in the live view's scene (gcs/log/replay.py, web/view.py)."""

from __future__ import annotations

import asyncio
import socket

import numpy as np
import pytest

from gcs.log.reader import read_recording
from gcs.log.replay import Replay
from web.probe import Probe
from web.view import LiveView


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Seen:
    def __init__(self) -> None:
        self.ticks = []

    def on_tick(self, record) -> None:
        self.ticks.append(record)


def test_cursor_shows_the_recorded_state(recorded_flight):
    rec = read_recording(recorded_flight[0])
    seen = Seen()
    r = Replay(rec, observer=seen)
    mid = float(rec.t[len(rec) // 2])
    r.seek(mid + 0.001)
    i = len(rec) // 2
    tr = r.record
    assert r.index == i and tr.k == i and tr.t == pytest.approx(mid)
    assert seen.ticks[-1] is tr  # the observer got the record of the new cursor
    assert tr.captures == tuple(rec.captures) and tr.target == rec.target
    assert [v.name for v in tr.vehicles] == list(rec.names)
    for j, v in enumerate(tr.vehicles):
        assert np.array_equal(v.position, rec.position[i, j])
        assert v.mode == rec.flight_mode[i][j]
    assert np.array_equal(tr.positions, rec.position[i, :rec.n])
    assert np.array_equal(tr.target_position, rec.position[i, rec.n])
    assert np.array_equal(tr.out.phase, rec.phase[i])
    assert np.array_equal(tr.out.centre, rec.centre[i])
    assert tr.r_l == pytest.approx(float(rec.r_l[i]))
    assert not tr.positions.flags.writeable  # records are immutable
    ev = rec.event_times()
    assert len(r.events_until()) == int((ev <= rec.t[i]).sum()) < len(rec.events)
    # a seek within the same tick hands out nothing new
    n = len(seen.ticks)
    r.seek(mid + 0.002)
    assert len(seen.ticks) == n
    # scrubbing is clamped to the recording
    r.seek(-100.0)
    assert r.index == 0 and r.record.k == 0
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
    """The live view's code draws the replay; the timeline is only for the token's
    holder, and only through the gate."""
    rec = read_recording(recorded_flight[0])
    r = Replay(rec)
    r.playing = False

    async def go():
        view = LiveView(r.view_setup(), timeline=r, port=free_port())
        r.observer = view
        view.on_tick(r.record)
        url = view.start()
        port = view.server.get_port()
        own, ws = f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}/"
        try:
            assert url == f"{own}/?token={view.token}"
            assert view.timeline is not None and view.control is None
            r.seek(r.t0 + 3.0)
            view.update()
            assert "t = 3.00 s" in view._html["time"]
            assert all(f'data-vehicle="{n}"' in view._html["vehicles"] for n in rec.names)
            # without the token: the scene and the panels, no timeline
            async with Probe(ws, origin=own) as anon:
                assert await anon.wait_for(lambda: any(
                    "Read-only" in str(m.get("props", {}).get("_markdown", ""))
                    for m in anon.messages))
                assert not {"t (s)", "speed", "play"} & set(anon.gui())
            # with it: the timeline; the user scrubs, the cursor follows the slider
            async with Probe(ws + f"?token={view.token}", origin=own) as c:
                assert await c.wait_for(lambda: "t (s)" in c.gui())
                slider = c.gui()["t (s)"]
                goal = round(r.t0 + 0.8 * (r.t1 - r.t0), 2)  # into the last fifth of the flight
                await c.update(slider, value=goal)
                assert await c.wait_for(lambda: abs(r.cursor - goal) < 0.01)
                view.update()
                assert np.allclose(view._frames["c1"].position, rec.position[r.index, 0])
                # a property that does not exist: dropped and counted, no traceback
                d0 = view.gate.counts()[0]
                await c.update(slider, nonexistent=1)
                await c.update(slider, value="abc")
                assert await c.wait_for(lambda: view.gate.counts()[0] == d0 + 2)
                assert c.open and view.gate.dropped["bad property"] == 1
                await c.click(c.gui()["play"])
                assert await c.wait_for(lambda: r.playing)
            view._report_drops(final=True)
        finally:
            view.stop()

    asyncio.run(go())
