"""`swarmcap report`: metrics on synthetic flights with known answers, the figures and the
summary, the errors, and a real recorded flight (conftest's `recorded_flight`: simulated PX4
vehicles over MAVSDK), whose report must agree with the flight's own summary."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from gcs.cli import build_parser
from gcs.cli import main as cli_main
from gcs.log.markdown import write_report
from gcs.log.metrics import WOBBLE_WINDOW, flight_metrics, ring_wobble, timeline
from gcs.log.reader import Recording, read_recording
from mission.capture import APPROACH, PIPELINE, PURSUIT

SHARED_FLIGHTS = Path(__file__).resolve().parents[2] / "shared/data/px4-sih-flights"
PNGS = ("trajectories_top", "trajectories_3d", "distance_to_target", "speeds", "separation",
        "loop_timing")


def config(limit=0.3, schema=2) -> dict:
    """The embedded configuration of a recording: schema 2 (the geofence is the mission's
    arena, the limit 2 r_s), or schema 1 (the [safety] table held both)."""
    mission = {"method": "swarmcap", "pipeline": {"v_max": 5.0, "r_s": limit / 2},
               "target": {"v_max": 2.5}}
    if schema == 1:
        return {"safety": {"min_separation": limit, "geofence_lo": [-10, -10, 0.5],
                           "geofence_hi": [10, 10, 6.5], "fence_margin": 1.0},
                "mission": mission | {"pipeline": {"v_max": 5.0, "r_s": 0.15}}}
    return {"flight": {"takeoff_altitude": 3.0},
            "mission": mission | {"arena": {"lo": [-10, -10, 0.5], "hi": [10, 10, 6.5]},
                                  "safety": {"fence_margin": 1.0}}}


def synthetic(positions, dt=0.1, captured_at=None, active=None, phase=None, limit=0.3,
              t=None, events=(), lateness=None, overruns=0, filtered=None,
              schema=2) -> Recording:
    """A Recording from (K, V, 3) positions (capture UAVs, then the target)."""
    pos = np.asarray(positions, float)
    k, v, _ = pos.shape
    n = v - 1
    t = np.arange(k) * dt if t is None else np.asarray(t, float)
    vel = np.gradient(pos, dt, axis=0) if k > 1 else np.zeros_like(pos)
    captured = np.zeros(k, bool)
    if captured_at is not None:
        captured[captured_at:] = True
    wall = (1_700_000_000 * 10**9 + np.arange(k) * int(dt * 1e9)).astype(np.int64)
    events = list(events)
    return Recording(
        path=Path("synthetic.mcap"), meta={"captures": ",".join(f"c{i + 1}" for i in range(n)),
                                           "target": "target", "dt": str(dt)},
        config=config(limit, schema),
        config_toml=None, captures=[f"c{i + 1}" for i in range(n)], target="target", dt=dt,
        t=t, wall=wall, mode=["flying"] * k, position=pos, velocity=vel,
        attitude=np.tile([1.0, 0, 0, 0], (k, v, 1)), command=np.full((k, v, 3), np.nan),
        phase=np.full((k, n), PURSUIT) if phase is None else np.asarray(phase),
        assigned=np.tile(np.arange(n), (k, 1)),
        active=np.ones((k, n), bool) if active is None else np.asarray(active, bool),
        predicted=np.repeat(pos[:, n:], n, axis=1), converged=np.ones((k, n), bool),
        iterations=np.zeros((k, n), int), armed=np.ones((k, v), bool),
        flight_mode=[["OFFBOARD"] * v for _ in range(k)], battery=np.ones((k, v)),
        connected=np.ones((k, v), bool), link_age=np.zeros((k, v)),
        centre=pos[:, n].copy(), ring_angle=np.zeros(k), r_l=np.full(k, 1.5),
        r_x=np.full(k, 0.5), captured=captured,
        capture_time=float(t[captured_at]) if captured_at is not None else math.nan,
        filtered=np.zeros(k, int) if filtered is None else np.asarray(filtered),
        fenced=np.zeros(k, int),
        lateness_ms=np.zeros(k) if lateness is None else np.asarray(lateness, float),
        compute_ms=np.full(k, 1.0), telemetry_age_ms=np.full(k, 10.0), overruns=overruns,
        events=[(0.0, kind, text) for _, kind, text in events],
        event_wall=[int(wall[0] + te * 1e9) for te, _, _ in events])


def passing(k=201, dt=0.05, gap=0.5, speed=1.0):
    """c1 flies +x along y = 0, c2 flies -x along y = gap; they pass at mid-flight. The
    target waits far away."""
    t = np.arange(k) * dt
    x = speed * (t - t[k // 2])
    pos = np.zeros((k, 3, 3))
    pos[:, 0] = np.stack([x, np.zeros(k), np.full(k, 2.0)], 1)
    pos[:, 1] = np.stack([-x, np.full(k, gap), np.full(k, 2.0)], 1)
    pos[:, 2] = (8.0, 8.0, 3.0)
    return pos, t


def test_two_uavs_passing_at_a_known_distance():
    pos, t = passing(gap=0.5)
    m = flight_metrics(synthetic(pos, dt=0.05))
    assert m["min_separation_m"] == pytest.approx(0.5)
    assert m["closest_pair"] == ["c1", "c2"] and m["closest_time_s"] == pytest.approx(5.0)
    assert m["collisions"] == 0 and m["collision_ticks"] == 0
    # Each flew 10 m in a straight line; not captured: the path runs to the end.
    assert not m["success"] and math.isnan(m["capture_time_s"]) and m["path_until"] == "end"
    assert m["path_length_m"] == pytest.approx({"c1": 10.0, "c2": 10.0})
    assert m["path_length_total_m"] == pytest.approx(20.0)
    assert m["target_path_length_m"] == 0.0
    assert m["max_speed_mps"]["c1"] == pytest.approx(1.0)


@pytest.mark.parametrize("schema", [2, 1])
def test_a_pair_closer_than_the_limit_is_one_collision(schema):
    pos, t = passing(gap=0.2, speed=1.0)
    rec = synthetic(pos, dt=0.05, limit=0.3, schema=schema)
    # the limit is 2 r_s of the mission (schema 1: the [safety] table's min_separation)
    assert rec.min_separation == pytest.approx(0.3)
    lo, hi = rec.geofence
    assert lo.tolist() == [-10, -10, 0.5] and hi.tolist() == [10, 10, 6.5]
    m = flight_metrics(rec)
    assert m["min_separation_limit_m"] == pytest.approx(0.3)
    assert m["collisions"] == 1 and m["min_separation_m"] == pytest.approx(0.2)
    (c,) = m["collision_list"]
    assert c["pair"] == ["c1", "c2"] and c["distance_m"] == pytest.approx(0.2)
    # Closer than 0.3 m while |2 x| < sqrt(0.3^2 - 0.2^2) = 0.224 m: about 0.22 s at 1 m/s.
    assert c["duration_s"] == pytest.approx(math.sqrt(0.3**2 - 0.2**2), abs=0.06)
    assert c["t_s"] == pytest.approx(5.0 - math.sqrt(0.3**2 - 0.2**2) / 2, abs=0.06)


def test_path_stops_at_capture_and_a_uav_out_of_the_mission_does_not_count():
    pos, t = passing(gap=0.2)
    active = np.ones((len(t), 2), bool)
    active[80:120, 1] = False  # c2's link is lost while they pass
    m = flight_metrics(synthetic(pos, dt=0.05, active=active, captured_at=150))
    assert m["success"] and m["capture_time_s"] == pytest.approx(7.5)
    # c1 flew 7.5 m until capture; c2 the same less the 40 + 1 segments it was out.
    assert m["path_length_m"]["c1"] == pytest.approx(7.5)
    assert m["path_length_m"]["c2"] == pytest.approx(7.5 - 41 * 0.05)
    assert m["collisions"] == 0  # the close pass happened while c2 did not count
    assert m["min_separation_m"] > 0.2 and m["closest_pair"] == ["c1", "c2"]


def test_phases_loop_timing_events_and_corrections():
    k = 100
    pos, _ = passing(k=k, dt=0.1)
    phase = np.full((k, 2), PURSUIT)
    phase[40:, 0] = APPROACH
    phase[70:, 0] = PIPELINE
    lateness = np.zeros(k)
    lateness[-1] = 40.0
    filtered = np.zeros(k, int)
    filtered[10:15] = 2
    events = [(-1.0, "operator", "start"), (3.0, "link", "c2 left"), (4.0, "link", "c2 back")]
    m = flight_metrics(synthetic(pos, dt=0.1, phase=phase, lateness=lateness, overruns=1,
                                 filtered=filtered, events=events))
    ph = m["phase_time_s"]["c1"]
    assert ph["pursuit"] == pytest.approx(4.0) and ph["approach"] == pytest.approx(3.0)
    assert ph["pipeline"] == pytest.approx(3.0) and m["phase_time_s"]["c2"]["pursuit"] == 10
    assert m["first_pipeline_s"] == pytest.approx(7.0)
    lo = m["loop"]
    assert lo["lateness_ms"]["max"] == 40.0 and lo["lateness_ms"]["p50"] == 0.0
    assert lo["overruns"] == 1 and lo["compute_ms"]["p99"] == 1.0
    assert lo["telemetry_age_ms"]["p99"] == 10.0
    assert m["ticks"] == k and m["duration_s"] == pytest.approx(9.9)
    assert m["safety_filter_corrections"] == 10 and m["safety_filter_ticks"] == 5
    assert m["events"] == {"link": 2, "operator": 1}
    assert [e["t_s"] for e in m["event_list"]] == pytest.approx([-1.0, 3.0, 4.0])
    assert m["game_converged_share"] == 1.0


def test_mission_time_restarting_falls_back_to_log_time():
    pos, _ = passing(k=20, dt=0.1)
    t = np.concatenate([np.arange(10) * 0.1, np.arange(10) * 0.1])  # two control runs
    rec = synthetic(pos, dt=0.1, t=t)
    tp = timeline(rec)
    assert np.all(np.diff(tp) > 0) and tp[-1] == pytest.approx(1.9)
    assert flight_metrics(rec)["phase_time_s"]["c1"]["pursuit"] == pytest.approx(2.0)


def test_ring_wobble_is_the_rms_of_each_uavs_distance_variation_over_the_last_30_s():
    dt, k = 0.05, 1201  # 60 s
    t = np.arange(k) * dt
    late = t >= t[-1] - WOBBLE_WINDOW
    target = np.stack([0.3 * t, np.zeros(k), np.full(k, 3.0)], 1)  # it moves
    wave = np.sin(2 * np.pi * t)  # 1 Hz: whole periods in the window

    def around(r, angle):
        return target + np.stack([r * np.cos(angle), r * np.sin(angle), np.zeros(k)], 1)

    # c1: +-1 m before the window (must not count), +-0.2 m in it: RMS 0.2 / sqrt(2).
    c1 = around(1.5 + np.where(late, 0.2, 1.0) * wave, 0.0 * t)
    c2 = around(np.full(k, 2.0), 0.5 * t)  # flies round the ring at a constant distance
    # c3: +-0.1 m, and 5 m away for 10 s of the window while out of the mission.
    out = (t >= 40) & (t < 50)
    c3 = around(np.where(out, 5.0, 1.5 + 0.1 * wave), 2.0 + 0.0 * t)
    c4 = around(1.5 + 0.5 * wave, 4.0 + 0.0 * t)  # out of the mission the whole window
    active = np.ones((k, 4), bool)
    active[out, 2] = False
    active[late, 3] = False
    rec = synthetic(np.stack([c1, c2, c3, c4, target], 1), dt=dt, active=active)
    w = ring_wobble(rec)
    assert w[0] == pytest.approx(0.2 / math.sqrt(2), rel=0.01)
    assert w[1] == pytest.approx(0.0, abs=1e-9)
    assert w[2] == pytest.approx(0.1 / math.sqrt(2), rel=0.01)
    assert math.isnan(w[3])
    m = flight_metrics(rec)
    assert m["ring_wobble_rms_m"] == pytest.approx(w[0]) and m["ring_wobble_worst_uav"] == "c1"
    per = m["ring_wobble_rms_per_uav_m"]
    assert list(per) == ["c1", "c2", "c3", "c4"] and per["c3"] == pytest.approx(w[2])
    assert math.isnan(per["c4"])
    # the whole flight as the window: c1's +-1 m counts too
    assert ring_wobble(rec, window=60.0)[0] > 0.5
    # no UAV in the mission in the window: no figure
    active[late] = False
    none = flight_metrics(synthetic(rec.position, dt=dt, active=active))
    assert math.isnan(none["ring_wobble_rms_m"]) and none["ring_wobble_worst_uav"] == ""


def _not_blank(png: Path) -> None:
    import matplotlib.image as mpimg

    assert png.stat().st_size > 20_000, png
    img = mpimg.imread(png)[..., :3]
    ink = (img < 0.9).any(axis=2).mean()  # share of pixels that are not (near) white
    colours = len(np.unique((img[::4, ::4] * 255).astype(np.uint8).reshape(-1, 3), axis=0))
    assert ink > 0.02 and colours > 20, (png, ink, colours)


def test_write_report_of_a_synthetic_flight(tmp_path):
    pos, t = passing(gap=0.2)
    rec = synthetic(pos, dt=0.05, captured_at=150)
    paths = write_report(rec, tmp_path / "out")
    names = {p.name for p in paths}
    assert names == {f"{n}.png" for n in PNGS} | {"metrics.json", "report.md"}
    for n in PNGS:
        _not_blank(tmp_path / "out" / f"{n}.png")
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["collisions"] == 1 and m["success"] is True
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| captured | yes, at 7.50 s |" in md and "collisions (closer than 0.3 m) | 1" in md
    assert "| ring wobble RMS, last 30 s: worst UAV (each) | " in md
    assert all(f"({n}.png)" in md for n in PNGS)


def test_flights_compared_side_by_side(tmp_path):
    from dataclasses import replace as _replace

    from gcs.log.compare import comparison_row, write_comparison

    pos, t = passing(gap=0.2)
    a = _replace(synthetic(pos, dt=0.05, captured_at=150), path=Path("a.mcap"),
                 meta={"command": "swarmcap sim --target flee --record a.mcap"})
    a.config["mission"]["target"]["strategy"] = "flee"
    pos2 = pos.copy()
    pos2[:, 2, 0] = np.linspace(0.0, 20.0, len(pos))  # the target runs 20 m in 10 s
    b = _replace(synthetic(pos2, dt=0.05), path=Path("b.mcap"),
                 meta={"command": "/x/.venv/bin/swarmcap fly swarm.toml --record b.mcap"})
    ms = [flight_metrics(a), flight_metrics(b)]
    ra, rb = comparison_row(a, ms[0]), comparison_row(b, ms[1])
    assert (ra["flown_by"], ra["target"], rb["flown_by"], rb["target"]) == (
        "swarmcap sim", "flee", "swarmcap fly", "game")
    assert ra["success"] and ra["capture_time_s"] == pytest.approx(7.5) and not rb["success"]
    assert ra["min_separation_m"] == pytest.approx(0.2) and ra["collisions"] == 1
    assert ra["target_speed_mean_mps"] == 0.0
    assert rb["target_speed_mean_mps"] == pytest.approx(2.0, rel=0.02)
    paths, rows = write_comparison([a, b], ms, tmp_path / "cmp")
    assert [p.name for p in paths] == ["comparison.png", "comparison.json", "comparison.md"]
    _not_blank(paths[0])
    md = paths[2].read_text()
    assert "| a.mcap | swarmcap sim, 2 + 1 | swarmcap | flee | 7.50 s |" in md
    assert "| b.mcap | swarmcap fly, 2 + 1 | swarmcap | game | not in 10 s |" in md
    assert "0.20 m (1 collisions)" in md and "(comparison.png)" in md
    assert json.loads(paths[1].read_text())[1]["capture_time_s"] is None  # NaN -> null


def test_report_of_several_recordings_compares_them_and_names_one_it_cannot_read(
        recorded_flight, tmp_path, capsys):
    path, summary = recorded_flight
    one, two = tmp_path / "one.mcap", tmp_path / "two.mcap"
    shutil.copy(path, one)
    shutil.copy(path, two)
    bad = tmp_path / "bad.mcap"
    bad.write_text("not a recording\n")
    code, out, err = _report(capsys, one, bad, two)
    assert code == 2  # one could not be read; the others are reported and compared
    assert err.count("swarmcap report: ") == 1 and "bad.mcap" in err and "Traceback" not in err
    for d in ("one-report", "two-report"):  # beside each file, as with one
        assert (tmp_path / d / "report.md").exists()
    rows = json.loads((tmp_path / "comparison-report" / "comparison.json").read_text())
    assert [r["flight"] for r in rows] == ["one.mcap", "two.mcap"]
    assert rows[0]["capture_time_s"] == pytest.approx(summary["capture_time_s"])
    assert "| one.mcap | " in out and "| two.mcap | " in out
    code, _, err = _report(capsys, one, bad)
    assert code == 2 and "nothing to compare" in err
    # Two files of one name (two runs' run.mcap), everything into --out.
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
        shutil.copy(path, tmp_path / d / "run.mcap")
    code, out, err = _report(capsys, tmp_path / "a/run.mcap", tmp_path / "b/run.mcap",
                             "--out", tmp_path / "both")
    assert code == 0 and err == ""
    for d in ("run-report", "run-2-report"):
        assert (tmp_path / "both" / d / "report.md").exists()
    rows = json.loads((tmp_path / "both" / "comparison.json").read_text())
    assert [r["flight"] for r in rows] == ["a/run.mcap", "b/run.mcap"]


# -- errors ----------------------------------------------------------------------------------


def _report(capsys, *argv):
    code = cli_main(["report", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def test_not_mcap_is_a_one_line_error(tmp_path, capsys):
    f = tmp_path / "notes.mcap"
    f.write_text("hello, not a recording\n")
    code, out, err = _report(capsys, f)
    assert code == 2 and out == ""
    assert err.startswith("swarmcap report: ") and "not an MCAP file" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    code, _, err = _report(capsys, tmp_path / "missing.mcap")
    assert code == 2 and "cannot open" in err and len(err.strip().splitlines()) == 1


def _foreign_mcap(path: Path, metadata: dict | None = None) -> Path:
    from mcap.writer import Writer

    with open(path, "wb") as fp:
        w = Writer(fp)
        w.start(profile="", library="someone else")
        sid = w.register_schema("x.Thing", "jsonschema", b"{}")
        cid = w.register_channel("/something", "json", sid)
        for i in range(5):
            w.add_message(cid, log_time=i, publish_time=i, data=b'{"a": 1}')
        if metadata:
            w.add_metadata("swarmcap", metadata)
        w.finish()
    return path


def test_mcap_without_our_topics_is_a_one_line_error(tmp_path, capsys):
    code, out, err = _report(capsys, _foreign_mcap(tmp_path / "other.mcap"))
    assert code == 2 and out == "" and "not a swarmcap recording" in err
    assert len(err.strip().splitlines()) == 1
    ours = _foreign_mcap(tmp_path / "empty.mcap", {"captures": "c1", "target": "target"})
    code, out, err = _report(capsys, ours)
    assert code == 2 and "without control ticks" in err and len(err.strip().splitlines()) == 1


def test_a_flight_that_ended_before_the_mission_reads_and_reports_its_events(tmp_path,
                                                                              capsys):
    """A refused take-off ends the flight before its first control tick: the recording has
    events but no ticks; it still reads, and the report lists what happened."""
    from gcs.cli.run import sim_layout
    from gcs.flight.tick import Event
    from gcs.log.recorder import Recorder

    cfg, _ = sim_layout(2, ports=[1, 2, 3])
    path = tmp_path / "refused.mcap"
    w = Recorder(path, cfg, log=None)
    w.on_event(Event(0.5, "safety", "take-off: not at 2 m after 10 s: c1"))
    w.on_event(Event(1.0, "outcome", "c1: landed"))
    w.close()
    rec = read_recording(path)
    assert len(rec) == 0 and not rec.truncated and len(rec.events) == 2
    code, out, err = _report(capsys, path, "--out", tmp_path / "r")
    assert code == 0, err
    md = (tmp_path / "r" / "report.md").read_text()
    assert "take-off: not at 2 m" in md and "not captured" in out
    # ... and compared with another flight it is a row of dashes, not a crash
    code, out, err = _report(capsys, path, path, "--out", tmp_path / "c")
    assert code == 0, err
    row = next(r for r in out.splitlines() if r.startswith("| refused.mcap"))
    assert "| - |" in row and "nan" not in row
    assert (tmp_path / "c" / "comparison.png").stat().st_size > 0


def test_report_is_registered():
    args = build_parser().parse_args(["report", "f.mcap", "--out", "d"])
    assert args.files == ["f.mcap"] and args.out == "d" and callable(args.func)


# -- a real recorded flight ------------------------------------------------------------------


def test_report_of_a_recorded_flight(recorded_flight, tmp_path, capsys):
    path, summary = recorded_flight  # tests/conftest.py: 3 capture UAVs, until the capture
    src = tmp_path / "flight.mcap"
    shutil.copy(path, src)
    code, out, err = _report(capsys, src)
    assert code == 0 and err == ""
    d = tmp_path / "flight-report"  # the default: next to the file
    for n in PNGS:
        assert str(d / f"{n}.png") in out
        _not_blank(d / f"{n}.png")
    assert "captured at" in out and "min separation" in out
    m = json.loads((d / "metrics.json").read_text())
    # The report agrees with what the flight itself measured.
    assert m["success"] == summary["captured"] is True
    assert m["capture_time_s"] == pytest.approx(summary["capture_time_s"])
    assert m["min_separation_m"] == pytest.approx(summary["min_separation_m"], abs=1e-3)
    assert m["ticks"] == summary["ticks"] and m["loop"]["overruns"] == summary["overruns"]
    assert m["safety_filter_corrections"] == summary["safety_filter_corrections"]
    assert m["loop"]["compute_ms"]["p99"] == pytest.approx(summary["compute_p99_ms"], abs=0.01)
    assert m["loop"]["telemetry_age_ms"]["p99"] == pytest.approx(
        summary["telemetry_age_p99_ms"], abs=0.05)
    assert m["n"] == 3 and m["collisions"] == 0
    assert m["min_separation_m"] >= m["min_separation_limit_m"]
    assert all(0 < x < 40 for x in m["path_length_m"].values())
    assert sum(m["events"].values()) == len(summary["events"])
    per = m["ring_wobble_rms_per_uav_m"]
    assert set(per) == {"c1", "c2", "c3"} and m["ring_wobble_rms_m"] == max(per.values())
    # ~10 s of flight, shorter than the window: each UAV's distance's std over the flight
    rec = read_recording(path)
    dist = np.linalg.norm(rec.position[:, :3] - rec.position[:, 3:], axis=2)
    for i, c in enumerate(rec.captures):
        assert per[c] == pytest.approx(np.std(dist[rec.active[:, i], i]), rel=1e-9)
    md = (d / "report.md").read_text()
    assert "## Events (mission time)" in md and "target captured" in md
    assert f"| ring wobble RMS, last 30 s: worst UAV (each) | {m['ring_wobble_rms_m']:.2f} m" in md


# -- recordings of earlier versions (schema 1): PX4 SIH flights of shared/data -----------------

# shared/data/px4-sih-flights/README.md's table: captured at (s), path per UAV (m),
# separation-filter corrections, closest pair (m), ring wobble RMS over the last 30 s (m)
README_TABLE = {
    "sim-swarmcap-game": (9.99, 18.2, 476, 0.42, 0.03),
    "swarmcap-game": (16.83, 23.1, 4053, 0.91, 0.35),
    "paper-game": (12.51, 11.1, 146, 0.88, 0.15),
    "swarmcap-flee": (None, 148.0, 3681, 0.30, 0.56),
}


def _shared(name: str) -> Path:
    path = SHARED_FLIGHTS / f"{name}.mcap"
    if not path.exists():
        pytest.skip(f"{path} is not here (shared/ beside the repository)")
    return path


@pytest.mark.parametrize("name", sorted(README_TABLE))
def test_schema_1_recordings_read_replay_and_measure_as_their_readme_says(name):
    from gcs.log.replay import Replay

    rec = read_recording(_shared(name))
    assert rec.meta["schema_version"] == "1" and not rec.truncated
    assert rec.n == 4 and len(rec) > 1900
    # schema 1 kept the geofence and the limit in its [safety] table
    assert rec.min_separation == pytest.approx(0.3)
    lo, hi = rec.geofence
    assert lo.tolist() == rec.config["safety"]["geofence_lo"]
    assert hi.tolist() == rec.config["safety"]["geofence_hi"]
    m = flight_metrics(rec)
    cap, path, corrections, closest, wobble = README_TABLE[name]
    if cap is None:
        assert not m["success"] and m["duration_s"] == pytest.approx(90.0, abs=0.5)
    else:
        assert m["success"] and m["capture_time_s"] == pytest.approx(cap, abs=0.005)
    assert m["path_length_mean_m"] == pytest.approx(path, abs=0.5 if cap is None else 0.05)
    assert m["safety_filter_corrections"] == corrections
    assert m["min_separation_m"] == pytest.approx(closest, abs=0.005)
    # the README resampled the poses at 33 Hz; the ticks are ~33 Hz: the same to 0.01 m
    assert m["ring_wobble_rms_m"] == pytest.approx(wobble, abs=0.01)
    assert m["ring_wobble_rms_m"] == max(m["ring_wobble_rms_per_uav_m"].values())
    # a replay's cursor rebuilds the tick records
    replay = Replay(rec)
    replay.seek(replay.t0 + 30.0)
    r = replay.record
    assert r.t == pytest.approx(30.0, abs=rec.dt) and r.captures == tuple(rec.captures)
    assert np.array_equal(r.positions, rec.position[replay.index, :4])


def test_report_of_a_schema_1_px4_flight(tmp_path, capsys):
    src = _shared("swarmcap-game")
    out_dir = tmp_path / "game"
    code, out, err = _report(capsys, src, "--out", out_dir)
    assert code == 0 and err == ""
    for n in PNGS:
        assert str(out_dir / f"{n}.png") in out
        _not_blank(out_dir / f"{n}.png")
    assert "captured at 16.83 s" in out and "23.1 m per UAV" in out
    assert "min separation 0.91 m (c2-target" in out and "corrections 4053" in out
    md = (out_dir / "report.md").read_text()
    assert "| captured | yes, at 16.83 s |" in md
    assert "collisions (closer than 0.3 m) | 0 |" in md
    assert "| ring wobble RMS, last 30 s: worst UAV (each) | 0.35 m (c1; " in md
    # what the vehicle model predicted beside what PX4 did
    assert str(out_dir / "model_vs_flight.png") in out
    _not_blank(out_dir / "model_vs_flight.png")
    assert "## The vehicle model against the flight" in md and "| east |" in md
    line = next(x for x in out.splitlines() if x.startswith("vehicle model against"))
    east, north, up = (float(x) for x in line.split("up ")[1].split(" m/s")[0].split(" / "))
    assert max(east, north) < 0.45 and up < 0.25


def test_truncated_recording_warns_and_reports_what_was_read(recorded_flight, tmp_path,
                                                            capsys):
    path, _ = recorded_flight
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    out_dir = tmp_path / "r"
    code, out, err = _report(capsys, cut, "--out", out_dir)
    assert code == 0, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swarmcap report: warning: ")
    assert "truncated" in lines[0] and "ticks" in lines[0] and "read up to t =" in lines[0]
    m = json.loads((out_dir / "metrics.json").read_text())
    assert m["truncated"] and 0 < m["ticks"] < len(read_recording(path))
    assert str(out_dir / "separation.png") in out
    assert "Truncated file" in (out_dir / "report.md").read_text()
    # Cut before the first control tick: nothing to report, in one line.
    cut.write_bytes(data[:3000])
    code, out, err = _report(capsys, cut)
    assert code == 2 and "before its first complete control tick" in err
    assert len(err.strip().splitlines()) == 1


def test_thinning_keeps_the_closest_approach():
    from gcs.plotting import bin_min, stride

    x = np.ones((10_001, 2))
    x[5003, 1] = 0.1
    s = stride(len(x), 1000)
    assert s == 11 and len(x[::s]) <= 1000 and x[::s].min() == 1.0
    assert bin_min(x, s).min() == 0.1 and len(bin_min(x, s)) == len(x[::s])
