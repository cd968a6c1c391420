"""`swarmcap report --ulog`: a real PX4 SIH flight (tests/data/px4-linkcut: 30 s around
a 15 s cut of c2's link, c1's and c2's ULogs) reviewed beside its recording, and bad
ULogs each refused in one line with the rest of the report still made."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from gcs.cli import main
from gcs.log.px4_review import align, match_vehicle, mission_time, review
from gcs.log.reader import read_recording
from gcs.log.ulog import UlogError, read_ulog, ulog_files

DATA = Path(__file__).parent / "data" / "px4-linkcut"
CUT_WALL = (1798156691.39, 1798156706.41)  # the relay's cut of c2, by its own clock
COM_OF_LOSS_T = 1.0  # the flight's PX4: Offboard lost after a second without setpoints


def _rewrite(src: Path, dst: Path, drop=(), sysid=None) -> Path:
    """A copy of a ULog without some topics or with another MAV_SYS_ID."""
    u = ULog(str(src))
    u._data_list = [d for d in u.data_list if d.name not in drop]
    if sysid is not None:
        u._initial_parameters["MAV_SYS_ID"] = sysid
    u.write_ulog(str(dst))
    return dst


@pytest.fixture(scope="module")
def reviewed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("px4-review")
    bad = tmp / "bad"
    bad.mkdir()
    (bad / "notes.ulg").write_text("not a log\n")
    raw = (DATA / "linkcut-c1.ulg").read_bytes()
    (bad / "cut.ulg").write_bytes(raw[: len(raw) // 2 + 7])
    _rewrite(DATA / "linkcut-c1.ulg", bad / "no-position.ulg", sysid=4,
             drop=("vehicle_local_position", "vehicle_local_position_groundtruth"))
    _rewrite(DATA / "linkcut-c1.ulg", bad / "stranger.ulg", sysid=9)
    _rewrite(DATA / "linkcut-c1.ulg", bad / "c1-as-c3.ulg", sysid=3)
    out = tmp / "report"
    import contextlib
    import io

    err, stdout = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(stdout):
        rc = main(["report", str(DATA / "linkcut.mcap"), "--out", str(out), "--ulog",
                   str(DATA / "linkcut-c1.ulg"), str(DATA / "linkcut-c2.ulg"), str(bad)])
    return {"rc": rc, "out": out, "stdout": stdout.getvalue(), "stderr": err.getvalue(),
            "px4": json.loads((out / "px4.json").read_text()) if (out / "px4.json").exists()
            else None}


def test_the_cut_shows_in_c2s_own_log(reviewed):
    rec = read_recording(DATA / "linkcut.mcap")
    cut = mission_time(rec, np.array(CUT_WALL))
    c2 = next(v for v in reviewed["px4"] if v["vehicle"] == "c2")
    # the last setpoint PX4 got is the cut's (PX4 logs them every ~0.2 s)
    assert cut[0] - 0.25 < c2["last_setpoint_s"] <= cut[0] + 0.03, (c2, cut)
    # Offboard left a second later (COM_OF_LOSS_T), into Land; on the ground, disarmed
    assert c2["left_offboard_s"] - c2["last_setpoint_s"] == pytest.approx(COM_OF_LOSS_T,
                                                                           abs=0.15)
    modes = [m for t, m in c2["modes"] if t >= c2["last_setpoint_s"]]
    assert modes[0] == "LAND", c2["modes"]
    assert any(fs == ["offboard_control_signal_lost", True] for fs in
               ([f, on] for t, f, on in c2["failsafes"] if t > c2["last_setpoint_s"]))
    landed = [t for t in c2["landed_s"] if t > c2["left_offboard_s"]]
    assert landed and c2["left_offboard_s"] < landed[0] < c2["disarmed_s"] < cut[1]
    assert "never reached PX4" in reviewed["stdout"]
    # the ground station flew on a stale c2 while PX4 flew on: metres apart
    assert c2["gcs_view_vs_estimate_m"]["max"] > 1.0


def test_the_clocks_aligned_by_the_commands_echo(reviewed):
    for v in reviewed["px4"]:
        clock = v["clock"]
        # c2: PX4's own Land setpoints while we still sent, after the cut, are not ours
        assert clock["method"] == "echo" and clock["matched"] > 0.8 * clock["logged"] > 20
        assert clock["residual_ms"] < 60, clock  # measured 16-21 ms
        # SIH's lockstep clock ran 0.8 % slow on the flight's loaded machine
        assert 1.0 < clock["rate"] < 1.02, clock
        assert abs(clock["px4_boot_clock_off_s"]) < 0.1, clock
    c1 = next(v for v in reviewed["px4"] if v["vehicle"] == "c1")
    assert c1["longest_without_setpoint_s"][1] - c1["longest_without_setpoint_s"][0] < 0.5
    assert c1["modes"][-1][1] == "OFFBOARD" and c1["disarmed_s"] is None


def test_estimate_truth_and_margins_are_reported(reviewed):
    for v in reviewed["px4"]:
        assert 0 < v["estimate_vs_truth_m"]["median"] < 1.0  # SIH's GPS: ~0.2-0.3 m
        assert 0 < v["tilt_deg"]["max"] < v["tilt_deg"]["limit"] == 45.0
        assert 0.3 < v["thrust"]["p99"] < v["thrust"]["limit"] == 1.0
    c1 = next(v for v in reviewed["px4"] if v["vehicle"] == "c1")
    assert c1["gcs_view_vs_estimate_m"]["p95"] < 0.2
    md = (reviewed["out"] / "report.md").read_text()
    assert "## PX4's own logs" in md and "![c2](px4_c2.png)" in md
    for name in ("px4_timeline.png", "px4_c1.png", "px4_c2.png", "metrics.json"):
        assert (reviewed["out"] / name).stat().st_size > 1000


def test_bad_ulogs_one_line_each_and_the_rest_of_the_report_made(reviewed):
    err = reviewed["stderr"].splitlines()
    assert reviewed["rc"] == 0 and sorted(v["vehicle"] for v in reviewed["px4"]) == ["c1", "c2"]

    def said(name, words):
        lines = [e for e in err if name in e]
        assert len(lines) >= 1 and any(words in e for e in lines), (name, err)

    said("notes.ulg", "not a ULog")
    said("cut.ulg", "truncated")
    said("no-position.ulg", "no vehicle_local_position")
    said("stranger.ulg", "MAV_SYS_ID 9: no vehicle of this flight has it")
    said("c1-as-c3.ulg", "the commands sent to c1")
    assert all(len(e) < 400 for e in err)


def test_a_ulog_of_another_flight_is_refused(recorded_flight, tmp_path):
    from gcs.log.px4_report import px4_section

    said = []
    paths, lines = px4_section(read_recording(recorded_flight[0]), tmp_path,
                               [DATA / "linkcut-c1.ulg"], said.append)
    assert not paths and not lines and not (tmp_path / "px4.json").exists()
    assert len(said) == 2 and "not this flight" in said[0], said
    assert "no ULog of this flight" in said[1]


def test_reading_refuses_what_is_not_a_ulog(tmp_path):
    (tmp_path / "x.ulg").write_bytes(b"ULog\x01\x12\x35" + b"\x01" + b"\x00" * 8)
    with pytest.raises(UlogError, match="without logged data"):
        read_ulog(tmp_path / "x.ulg")
    with pytest.raises(UlogError, match="cannot read"):
        read_ulog(tmp_path / "missing.ulg")
    shutil.copy(DATA / "linkcut-c2.ulg", tmp_path / "sub.ulg")
    (tmp_path / "d").mkdir()
    shutil.copy(DATA / "linkcut-c1.ulg", tmp_path / "d" / "a.ulg")
    assert [p.name for p in ulog_files([tmp_path / "d", tmp_path / "sub.ulg"])] == [
        "a.ulg", "sub.ulg"]


def test_matching_is_by_system_id_and_the_world_offset_maps_px4s_frame():
    rec = read_recording(DATA / "linkcut.mcap")
    log = read_ulog(DATA / "linkcut-c1.ulg")
    assert match_vehicle(rec, log) == "c1"
    al, why = align(rec, 0, log)
    v = review(rec, "c1", log, al)
    # PX4's estimate mapped into the world is where the ground station saw c1
    t = v.mission(log.est_t)
    k = (rec.t > t[0]) & (rec.t < t[-1])
    est = np.stack([np.interp(rec.t[k], t, log.est_pos[:, a]) for a in range(3)], axis=1)
    assert np.median(np.linalg.norm(v.world(est) - rec.position[k, 0], axis=1)) < 0.05


def test_replay_draws_each_vehicles_own_estimate_beside_the_ground_stations(capsys):
    from gcs.log.px4_report import own_estimates
    from gcs.log.replay import Replay
    from web.view import LiveView

    rec = read_recording(DATA / "linkcut.mcap")
    px4 = own_estimates(rec, [DATA], warn=print)
    assert sorted(px4) == ["c1", "c2"]
    r = Replay(rec, px4=px4)
    r.playing = False
    cut = float(mission_time(rec, np.array([CUT_WALL[0]]))[0])
    r.seek(cut - 2.0)  # before the cut: PX4's estimate is where the ground station saw it
    own = r.own_estimate()
    assert np.linalg.norm(own[0] - rec.position[r.index, 0]) < 0.2
    assert np.linalg.norm(own[1] - rec.position[r.index, 1]) < 0.2
    assert not np.isfinite(own[2:]).any()  # no ULog of c3, c4, the target
    apart = []  # c2 silent: PX4 flew and landed it where the ground station did not see it
    for t in np.arange(cut + 0.5, cut + 12.0, 0.5):
        r.seek(t)
        own = r.own_estimate()
        apart.append(np.linalg.norm(own[1] - rec.position[r.index, 1]))
    assert max(apart) > 2.0, apart  # it landed from 3 m; the view held it up there
    assert own[1, 2] < 1.0  # down from 3 m by its own estimate 12 s after the cut (landed)
    import asyncio

    async def go():
        view = LiveView(r.view_setup(), timeline=r, port=0)
        r.observer = view
        view.start()
        try:
            r.seek(cut - 2.0)
            view.update()
            assert len(view._own_h.points) == 2 and len(view._own_trail_h.points) > 10
        finally:
            view.stop()

    asyncio.run(go())


def test_fit_from_px4s_own_log(tmp_path, capsys):
    """The model fitted from PX4's onboard setpoints and velocities (no link between)."""
    assert main(["fit", str(DATA / "linkcut-c1.ulg"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["windows"] >= 10 and out["vehicles"] == ["linkcut-c1"]
    assert all(g["rms_after"] <= g["rms_before"] for g in out["groups"]), out["groups"]
    assert 0 < out["vehicle"]["delay_h"] < 0.3
    # a ULog of a flight with no Offboard (only take-off and hover) has no window
    _rewrite(DATA / "linkcut-c1.ulg", tmp_path / "hover.ulg",
             drop=("trajectory_setpoint", "vehicle_local_position_setpoint"))
    (tmp_path / "text.ulg").write_text("hello\n")
    for bad, words in (("hover.ulg", "no stretch of offboard flight"),
                       ("text.ulg", "not a ULog")):
        assert main(["fit", str(tmp_path / bad)]) == 2
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1, err
