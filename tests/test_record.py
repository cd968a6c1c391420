"""Flight recording (gcs/log/writer.py) and reading it back (gcs/log/reader.py)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from conftest_sitl import free_base_port
from mcap.reader import make_reader
from mcap.writer import Writer

from gcs.log.reader import RecordingError, read_recording
from gcs.log.topics import MISSION, SCENE, TF, pose_topic, state_topic

SWARMCAP = Path(sys.executable).with_name("swarmcap")


def test_recording_reads_back_what_the_flight_did(recorded_flight):
    path, summary = recorded_flight
    rec = read_recording(path)
    assert not rec.truncated, rec.problem
    assert rec.captures == ["c1", "c2", "c3"] and rec.target == "target"
    # every control tick of the flight is in the file
    assert len(rec) == summary["ticks"]
    steps = np.diff(rec.t) / rec.dt  # 1 a tick; more where the loop overran and skipped
    assert np.allclose(steps, np.round(steps), atol=0.05) and (np.round(steps) >= 1).all()
    assert (np.round(steps) > 1).sum() == rec.overruns == summary["overruns"]
    assert np.isfinite(rec.position).all()
    # what the summary says happened is what the file says
    assert summary["captured"] and rec.captured[-1]
    assert rec.capture_time == pytest.approx(summary["capture_time_s"], abs=1e-3)
    d = np.linalg.norm(rec.position[:, :, None] - rec.position[:, None], axis=3)
    iu = np.triu_indices(rec.n + 1, 1)
    assert d[:, iu[0], iu[1]].min() == pytest.approx(summary["min_separation_m"], abs=1e-3)
    # commands were sent in flight, to every capture UAV and the target we fly
    assert np.isfinite(rec.command[rec.mode.index("flying")]).all()
    # phases progress and the game ran
    assert rec.phase[0].max() <= 1 and (rec.phase[-1] == 4).all()
    assert rec.converged.mean() > 0.99
    # events, raw telemetry, the embedded configuration
    kinds = [k for _, k, _ in rec.events]
    assert "operator" in kinds and any("captured" in e for _, _, e in rec.events)
    for c in rec.captures:  # every phase change is an event
        assert any(e.startswith(f"{c}: pipeline -> captured") for _, _, e in rec.events)
    assert any(k == "safety" and "separation filter" in e for _, k, e in rec.events)
    assert rec.armed.all() and {"OFFBOARD"} <= {m for row in rec.flight_mode for m in row}
    assert rec.min_separation == pytest.approx(0.3)  # 2 r_s of the mission
    assert rec.config["mission"]["pipeline"]["r_s"] == pytest.approx(0.15)
    assert rec.meta["schema_version"] == "2"
    assert [v["name"] for v in rec.config["vehicles"]] == ["c1", "c2", "c3", "target"]
    assert rec.meta["command"] == "pytest"
    assert (rec.lateness_ms < 30).mean() > 0.99
    # every link's TIMESYNC round trip, measured and kept (loopback: well under 50 ms)
    assert ((rec.link_rtt[-1] > 0) & (rec.link_rtt[-1] < 0.05)).all(), rec.link_rtt[-1]


def test_foxglove_topics_follow_their_schemas(recorded_flight):
    path, _ = recorded_flight
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        by_topic = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert by_topic[SCENE].name == "foxglove.SceneUpdate"
        assert by_topic[TF].name == "foxglove.FrameTransforms"
        assert by_topic[pose_topic("c1")].name == "foxglove.PoseInFrame"
        assert by_topic["/events"].name == "foxglove.Log"
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
        checked: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages():
            if checked.get(channel.topic, 0) >= 3:
                continue
            msg = json.loads(message.data)
            jsonschema.validate(msg, json.loads(schema.data))
            checked[channel.topic] = checked.get(channel.topic, 0) + 1
    assert {SCENE, TF, MISSION, state_topic("target"), "/events"} <= set(checked)


def test_scene_draws_vehicles_ring_and_fence(recorded_flight):
    path, _ = recorded_flight
    with open(path, "rb") as f:
        scenes = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[SCENE])]
    assert len(scenes) > 50  # ~10 Hz over the ~7 s to the capture
    ids = {e["id"] for s in scenes for e in s["entities"]}
    assert {"vehicle/c1", "vehicle/target", "pipeline", "geofence"} <= ids
    last = {e["id"]: e for e in scenes[-1]["entities"]}
    ring = last["pipeline"]["lines"][0]["points"]
    centre = np.mean([[p["x"], p["y"], p["z"]] for p in ring], axis=0)
    tgt = last["vehicle/target"]["cubes"][0]["pose"]["position"]
    assert np.linalg.norm(centre - [tgt["x"], tgt["y"], tgt["z"]]) < 0.6
    assert len(last["pipeline"]["spheres"]) >= 3  # the capture points


def test_truncated_file_reads_up_to_the_cut(recorded_flight, tmp_path):
    path, _ = recorded_flight
    data = path.read_bytes()
    full = read_recording(path)
    cut = tmp_path / "cut.mcap"
    last = 0
    for frac in (0.2, 0.5, 0.67, 0.9, 0.999):
        cut.write_bytes(data[: int(len(data) * frac)])
        rec = read_recording(cut)
        assert rec.truncated and rec.problem
        assert last <= len(rec) <= len(full)
        assert np.array_equal(rec.position, full.position[: len(rec)])
        last = len(rec)
    assert last > 0.8 * len(full)
    assert "truncated" in rec.describe() and f"{rec.t[-1]:.2f}" in rec.describe()


def test_bad_files_give_one_line_errors(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read_recording(text)
    with pytest.raises(RecordingError, match="cannot open"):
        read_recording(tmp_path / "missing.mcap")
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        ch = w.register_channel("/chatter", "json", 0)
        w.add_message(ch, log_time=1, publish_time=1, data=b'{"a": 1}')
        w.finish()
    with pytest.raises(RecordingError, match="not a swarmcap recording") as e:
        read_recording(other)
    assert "\n" not in str(e.value)


def test_sigkill_leaves_a_whole_file(tmp_path):
    """`swarmcap sim` killed with SIGKILL mid-flight: its recorder's process (which the
    kill does not reach) sees the flight's end of the pipe close and finishes the file:
    it reads whole, up to the last tick before the kill."""
    path = tmp_path / "killed.mcap"
    log = tmp_path / "sim.log"
    proc = subprocess.Popen(
        [str(SWARMCAP), "sim", "--headless", "--pursuers", "2", "--duration", "120",
         "--base-port", str(free_base_port(3)), "--record", str(path)],
        cwd=tmp_path, stdout=log.open("w"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        rec = None
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.5)
            if path.exists() and path.stat().st_size > 0:
                try:
                    rec = read_recording(path)
                except RecordingError:
                    continue
                if len(rec) and rec.t[-1] > 4.0:
                    break
        assert rec is not None and len(rec) and rec.t[-1] > 4.0, log.read_text()
        time.sleep(2.0)
        t_kill_mono = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    deadline = time.monotonic() + 60
    while (rec := read_recording(path)).truncated and time.monotonic() < deadline:
        time.sleep(0.5)  # the recorder writes what it was handed, then the summary
    assert not rec.truncated, rec.problem
    # The last tick is the flight's last before the kill (measured on the wall clock of
    # the ticks' log times): the ticks in the pipe were written, not lost.
    lag = time.time() - (time.monotonic() - t_kill_mono) - rec.wall[-1] / 1e9
    assert 0 <= lag < 1.0, lag
    assert rec.t[-1] > 6.0
    assert np.isfinite(rec.position[-1]).all()


def test_mocap_frames_are_recorded_raw_and_converted(tmp_path):
    from gcs.cli.run import sim_layout
    from gcs.log.recorder import Recorder
    from gcs.log.topics import MOCAP

    cfg, _ = sim_layout(1, ports=[1, 2])
    rec = Recorder(tmp_path / "m.mcap", cfg, log=None)
    raw = {"c1": ((1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0)),
           "wand": ((0.5, float("nan"), 0.0), (1.0, 0.0, 0.0, 0.0))}
    world = {"c1": (np.array([1.0, -3.0, 2.0]), np.array([0.7071, 0.7071, 0.0, 0.0]))}
    rec.mocap(time.monotonic(), world, raw, rejected=["c1"])
    rec.close()
    with open(tmp_path / "m.mcap", "rb") as f:
        (msg,) = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[MOCAP])]
    assert {b["name"] for b in msg["raw"]} == {"c1", "wand"}  # unmapped bodies too
    wand = next(b for b in msg["raw"] if b["name"] == "wand")
    assert wand["position"]["y"] is None  # NaN (occluded) as null, valid JSON
    (c1,) = msg["bodies"]
    assert c1["rejected"] and c1["position"] == {"x": 1.0, "y": -3.0, "z": 2.0}


def test_two_control_runs_in_one_file_keep_every_tick(recorded_flight, tmp_path):
    """A flight that runs its control loop twice (fly, hold, fly again) restarts the tick
    number and the mission time: the file keeps every tick of both, in order, and the
    scene still draws the fence (its records are rebuilt from the recorded flight)."""
    import dataclasses

    from gcs.cli.run import sim_layout
    from gcs.log.metrics import timeline
    from gcs.log.recorder import Recorder
    from gcs.log.replay import Replay

    full = read_recording(recorded_flight[0])
    replay = Replay(full)
    cfg, _ = sim_layout(3, ports=[1, 2, 3, 4])
    path = tmp_path / "two-runs.mcap"
    rec = Recorder(path, cfg, log=None)
    mono = time.monotonic()
    span = min(130, len(full) // 2 - 10)  # ticks per run: the fixture flies until the capture
    second = len(full) - span
    for run, first in enumerate((0, second)):
        for k in range(span):
            r = dataclasses.replace(replay._record(first + k), k=k, t=k * full.dt,
                                    mono=mono + (run * span + k) * full.dt)
            rec.on_tick(r)
    stats = rec.close()
    assert stats["error"] is None
    back = read_recording(path)
    assert len(back) == 2 * span and not back.truncated
    assert np.array_equal(back.position[:span], full.position[:span])
    assert np.array_equal(back.position[span:], full.position[second:])
    assert back.t[0] == back.t[span] == 0.0 and np.all(np.diff(timeline(back)) > 0)
    with open(path, "rb") as f:
        scenes = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[SCENE])]
    fences = [e for s in scenes for e in s["entities"] if e["id"] == "geofence"]
    assert len(fences) == -(-2 * span // 60)  # a forced scene every 60 ticks of the file
