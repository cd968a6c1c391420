"""The PX4 tier: the ground station flying real PX4 SITL (SIH quadrotor), judged from PX4's
own state. Run when `$PX4_DIR` names a PX4 build (`make px4_sitl_default`; CI: the one in
../shared/px4-sitl), skipped otherwise.

One swarm of 4 + 1 instances (`swarmcap px4 --vehicles 5 --fresh --states --faults-from-
stdin`) flies, in order, as a user would:

1. `swarmcap fly` with PX4's default failsafes: refused, each parameter named, nothing arms.
2. `--set-params`, the game target: captured; the ring from the recording and from SIH's
   truth; c1's link cut both ways in the ring (the harness's relay): PX4 leaves Offboard
   and lands it, the other three keep the ring, the summary names c1; c2's telemetry made
   late (the relay's latency): held out of the ring, then back; SIGTERM to the ground
   station: every vehicle lands and disarms, and the summary lists each one's ULogs.
3. A second flight on the same instances, the fleeing target: captured; the ground station
   SIGKILLed in the ring: every PX4 lands on its own failsafe, none above the fence top, the
   recording whole.

Then the stand-in held to PX4: flight 2's scenario up to the cut flown on our simulated
vehicles (`swarmcap sitl`), the figures side by side (`benchmarks/bench_standin.py` is the
sweep; `sitl_tolerances` says why the bounds are what they are).

Truth: SIH's HIL_STATE_QUATERNION and PX4's heartbeat on the display link (19410 + i), as
`swarmcap px4 --states` writes them. Everything on loopback; PX4's ports are fixed, so this
module runs its flights one at a time.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from conftest_sitl import (
    SWARMCAP,
    Flight,
    Swarm,
    all_on_ground,
    assert_safe_ending,
    fly_px4,
    free_base_port,
    px4_dir,
    px4_up,
    read_states,
    wait_for,
    warm_up_numba,
)

from gcs.analysis.standin import compare, flight_figures, sitl_tolerances
from gcs.config import load_config
from gcs.log.px4_review import mission_time
from gcs.log.reader import read_recording

PX4_DIR = px4_dir()
pytestmark = pytest.mark.skipif(PX4_DIR is None, reason="no PX4 SITL build: set PX4_DIR "
                                "to one (make px4_sitl_default) to fly the PX4 tier")

N = 4  # capture UAVs; the target is the fifth instance
RING_S = 12.0  # s of ring after the vehicles are up before c1's link is cut (capture: 4-7 s)
EKF_ERROR = 0.5  # m, a UAV's mean distance to the target on the truth against the ring's
RING_ON_TRUTH = 1.0  # m, any one truth sample against the ring's radius (0.56 m seen)


def _game_cut_sigterm(swarm: Swarm):
    def during(p, marks):
        px4_up(swarm, p, marks)
        time.sleep(RING_S)
        marks["cut"] = time.time()
        swarm.fault("1:cut@0-20")
        # PX4 takes c1 out of Offboard on its own (offboard loss: land)
        wait_for(lambda: _vehicle(swarm.truth()[-1:], 1, lambda v: v["mode"] != "OFFBOARD"),
                 20)
        marks["c1_left"] = time.time()
        time.sleep(6.0)  # the three re-form the ring
        # c2's telemetry 0.3 s late each way for 8 s: held out of the ring, then back
        marks["late"] = time.time()
        swarm.fault("2:latency=0.3@0-8")
        time.sleep(14.0)  # the round trip (1 Hz pings, median of 5) shows it both ways
        marks["sigterm"] = time.time()
        p.send_signal(signal.SIGTERM)
    return during


def _flee_kill(swarm: Swarm):
    def during(p, marks):
        px4_up(swarm, p, marks)
        time.sleep(RING_S - 2.0)  # captured 4-6 s after the start
        marks["kill"] = time.time()
        p.kill()
    return during


def _vehicle(lines: list[dict], sysid: int, pred) -> bool:
    return bool(lines) and pred(lines[-1]["vehicles"][sysid - 1])


@pytest.fixture(scope="module")
def px4(tmp_path_factory):
    warm_up_numba()
    tmp = tmp_path_factory.mktemp("px4")
    swarm = Swarm(tmp, N + 1)
    out: dict = {"swarm": swarm}
    pool, standin = ThreadPoolExecutor(1), None
    try:
        assert swarm.ready(), swarm.log.read_text()[-3000:]
        out["refused"] = fly_px4(swarm, "refused", swarm.cfg, ["--duration", "5"])
        out["game"] = fly_px4(swarm, "game", swarm.cfg, ["--set-params", "--duration", "120"],
                           _game_cut_sigterm(swarm))
        wait_for(lambda: all_on_ground(swarm.states), 40)
        out["game"].marks["landed"] = time.time()
        flee = tmp / "flee.toml"
        flee.write_text(swarm.cfg.read_text() + '\n[mission.target]\nstrategy = "flee"\n')
        out["flee"] = fly_px4(swarm, "flee", flee, ["--set-params", "--duration", "120"],
                           _flee_kill(swarm))
        # while PX4's failsafes land the swarm on their own: the stand-in's flight
        standin = pool.submit(_standin, tmp_path_factory.mktemp("standin"))
        out["flee_landed"] = wait_for(lambda: all_on_ground(swarm.states), 90)
        out["flee"].marks["landed"] = time.time()
        # landed: c3's log of the flight, downloaded over MAVLink as from a real vehicle
        out["logs"] = subprocess.run(
            [*SWARMCAP, "logs", str(swarm.cfg), "--out", str(tmp / "logs"), "--vehicles",
             "c3", "--timeout", "20"], capture_output=True, text=True, timeout=180)
    except Exception as e:  # noqa: BLE001 (each test reports what it lacks)
        out["error"] = e
    finally:
        out["stop_rc"] = swarm.stop()
    if standin is not None:
        try:
            out["standin"] = standin.result(timeout=240)
        except Exception as e:  # noqa: BLE001 (its test reports it)
            out["standin_error"] = e
    pool.shutdown()
    out["config"] = load_config(swarm.cfg)
    out["truth"] = read_states(swarm.states)
    yield out


def _get(px4, name: str) -> Flight:
    if name not in px4:
        raise AssertionError(f"flight {name} not flown: {px4.get('error')!r}\n"
                             + px4["swarm"].log.read_text()[-2000:])
    return px4[name]


def _between(px4, t0: float, t1: float) -> list[dict]:
    return [s for s in px4["truth"] if t0 <= s["wall"] <= t1]


def _ring(lines: list[dict], sysids: list[int], target: int = N + 1) -> np.ndarray:
    """(K, len(sysids)) true horizontal-and-vertical distance of each to the target."""
    p = np.array([[v["position_enu"] for v in s["vehicles"]] for s in lines])
    return np.linalg.norm(p[:, [i - 1 for i in sysids]] - p[:, [target - 1]], axis=2)


def _wobble(rec, t0: float, t1: float, names: list[str]) -> dict[str, float]:
    """Each capture UAV's ring wobble (RMS of its distance to the target about its mean)
    over the recording's wall-clock window [t0, t1]."""
    wall = rec.wall * 1e-9
    k = (wall >= t0) & (wall <= t1)
    out = {}
    for name in names:
        i = rec.captures.index(name)
        d = np.linalg.norm(rec.position[k, i] - rec.position[k, -1], axis=1)
        d = d[np.isfinite(d)]
        out[name] = float(np.sqrt(np.mean((d - d.mean()) ** 2)))
    return out


def test_default_failsafes_are_refused_naming_each_parameter_and_nothing_arms(px4):
    f = _get(px4, "refused")
    assert f.rc == 1, f.stderr[-2000:]
    failure = f.summary["failure"]
    for name in ("COM_OBL_RC_ACT", "NAV_DLL_ACT", "RTL_RETURN_ALT", "RTL_DESCEND_ALT",
                 "GF_MAX_HOR_DIST"):
        assert name in failure, failure
    assert "--set-params" in failure
    lines = _between(px4, f.marks["start"], f.marks["end"])
    assert lines and not any(v["armed"] for s in lines for v in s["vehicles"])


def test_game_target_captured_and_the_ring_holds_on_px4(px4):
    f = _get(px4, "game")
    rec = read_recording(f.recording)
    assert rec.captured.any(), "not captured"
    cap_wall = rec.wall[np.flatnonzero(rec.captured)[0]] * 1e-9
    assert cap_wall < f.marks["cut"] - 3.0, "captured too late to see the ring"
    # the ring from the recording (what the ground station flew on) ...
    # (the median UAV's: PX4 0.03-0.06 m; the worst can be one the geofence held)
    wobble = _wobble(rec, cap_wall + 2.0, f.marks["cut"], rec.captures)
    assert np.median(list(wobble.values())) < 0.1 and max(wobble.values()) < 0.3, wobble
    # ... and from SIH's truth: every capture UAV on the ring's radius, within what
    # PX4's own estimate is off (SIH's GPS into EKF2: 0.3 m median, 0.7 m at worst per
    # vehicle against the truth, measured on these flights; the ground station flies on
    # the estimate, so the truth's ring is the estimate's ring plus two vehicles' errors)
    r_l = float(np.nanmedian(rec.r_l[rec.captured]))
    d = _ring(_between(px4, cap_wall + 2.0, f.marks["cut"]), [1, 2, 3, 4])
    assert len(d) >= 4
    assert np.all(np.abs(d.mean(axis=0) - r_l) < EKF_ERROR), (d.mean(axis=0), r_l)
    assert np.all(np.abs(d - r_l) < RING_ON_TRUTH), (d, r_l)


def test_a_cut_link_px4_lands_that_vehicle_the_rest_keep_the_ring(px4):
    f = _get(px4, "game")
    after = _between(px4, f.marks["cut"], f.marks["landed"])
    c1 = [s["vehicles"][0] for s in after]
    left = [s["wall"] - f.marks["cut"] for s, v in zip(after, c1, strict=True)
            if v["mode"] != "OFFBOARD"]
    assert left and left[0] < 5.0, "PX4 kept c1 in Offboard without setpoints"
    assert not c1[-1]["armed"] and c1[-1]["position_enu"][2] < 0.1, c1[-1]
    # PX4 flies its last setpoint for COM_OF_LOSS_T (1 s), then lands: it may carry on a
    # climb it was in (0.36 m seen; more than 1 m once under a CI rehearsal's load), never
    # Return's climb to RTL_RETURN_ALT (the fence top, ~3 m above the ring)
    z_cut = c1[0]["position_enu"][2]
    top = max(v["position_enu"][2] for v in c1)
    assert top < z_cut + 2.0 and top < px4["config"].geofence[1][2] - 0.5, (
        f"c1 climbed on its failsafe: {z_cut:.2f} -> {top:.2f} m")
    # the other three: in Offboard, armed, on a ring around the target
    rec = read_recording(f.recording)
    r_l = float(np.nanmedian(rec.r_l[rec.captured]))
    late = _between(px4, f.marks["c1_left"] + 3.0, f.marks["late"])
    assert all(v["armed"] and v["mode"] == "OFFBOARD" for s in late for v in s["vehicles"][1:])
    assert len(late) >= 4
    d = _ring(late, [2, 3, 4])
    assert np.all(np.abs(d - r_l) < RING_ON_TRUTH), (d, r_l)
    out = {o["name"]: o for o in f.summary["outcomes"]}
    # named: silent, left to PX4 (and, once its link is back, seen landed)
    assert "link silent" in out["c1"]["what"], out["c1"]
    assert out["c1"]["state"] in ("left to failsafe", "landed"), out["c1"]
    assert "c1 left the mission" in "\n".join(f.summary["events"])


def test_a_vehicle_seen_late_is_held_out_of_the_ring_and_rejoins(px4):
    f = _get(px4, "game")
    ev = "\n".join(f.summary["events"])
    assert "c2: telemetry" in ev and "held at zero velocity" in ev, ev[-3000:]
    assert "c2: telemetry fresh again" in ev
    assert f.summary["blind_holds"] >= 1 and f.summary["blind_vehicle_ticks"] > 0
    # PX4 flew on in Offboard, holding where the ground station stopped it: at zero
    # velocity on its own velocity estimate, which drifts (SIH's EKF2 on GPS: ~0.1 m/s
    # down; c2's truth came to 0.99 m in one 8 s hold), never down to the fence's floor
    held = _between(px4, f.marks["late"], f.marks["sigterm"])
    floor = px4["config"].geofence[0][2]
    assert all(s["vehicles"][1]["armed"] and s["vehicles"][1]["mode"] == "OFFBOARD"
               and s["vehicles"][1]["position_enu"][2] > floor for s in held), [
        s["vehicles"][1] for s in held][-3:]


def test_sigterm_lands_every_vehicle(px4):
    f = _get(px4, "game")
    assert f.rc in (0, 3), f.stderr[-2000:]  # 3: c1 was left to its failsafe
    assert "SIGTERM: landing all" in "\n".join(f.summary["events"])
    out = {o["name"]: o for o in f.summary["outcomes"]}
    assert all(out[n]["state"] == "landed" for n in ("c2", "c3", "c4", "target")), out
    assert_safe_ending(_between(px4, f.marks["sigterm"], f.marks["landed"]), px4["config"])
    assert "Traceback" not in f.stderr
    rec = read_recording(f.recording)
    assert not rec.truncated
    # each vehicle's own log of the flight, from the folder the harness configured
    logs = f.summary["ulogs"]
    assert sorted(logs) == ["c1", "c2", "c3", "c4", "target"], logs
    assert all(paths and all(Path(x).is_file() for x in paths) for paths in logs.values())


def test_the_flights_own_px4_logs_show_the_cut_and_the_late_link(px4, tmp_path):
    """The PX4 section of `swarmcap report --ulog` (tests/test_px4_review.py runs the
    command) on the flight's own ULogs, as the recording lists them."""
    from gcs.log.px4_report import px4_section

    f = _get(px4, "game")
    rec = read_recording(f.recording)
    assert sorted(rec.ulogs) == ["c1", "c2", "c3", "c4", "target"], rec.ulogs
    said: list[str] = []
    _, lines = px4_section(rec, tmp_path, [p for v in rec.ulogs.values() for p in v],
                           said.append)
    by = {v["vehicle"]: v for v in json.loads((tmp_path / "px4.json").read_text())}
    assert sorted(by) == ["c1", "c2", "c3", "c4", "target"], said
    for v in by.values():
        assert v["clock"]["method"] == "echo" and v["clock"]["residual_ms"] < 150, v["clock"]
    c1 = by["c1"]
    cut = float(mission_time(rec, np.array([f.marks["cut"]]))[0])
    # the last setpoint PX4 logged (every ~0.2 s) is the cut's; Offboard lost a
    # COM_OF_LOSS_T (1 s) later, into Land; then landed and disarmed by PX4
    assert cut - 0.5 < c1["last_setpoint_s"] < cut + 0.2, (c1["last_setpoint_s"], cut)
    assert 0.5 < c1["left_offboard_s"] - c1["last_setpoint_s"] < 2.0, c1
    assert [m for t, m in c1["modes"] if t >= c1["left_offboard_s"]][0] == "LAND", c1["modes"]
    assert c1["disarmed_s"] is not None and c1["disarmed_s"] > c1["left_offboard_s"]
    assert "never reached PX4" in lines[0] and lines[0].startswith("c1"), lines
    # c2, late but not cut: PX4 had a setpoint of ours at least every second
    c2 = by["c2"]["longest_without_setpoint_s"]
    assert c2[1] - c2[0] < 1.0, by["c2"]
    for name in ("c3", "c4", "target"):
        # swarmcap px4's logging: every command PX4 got is in its log (loopback: all)
        assert by[name]["commands_logged"] > 0.97 * by[name]["commands_sent"] > 300, by[name]
        assert by[name]["estimate_vs_truth_m"]["median"] < 1.0
        assert by[name]["tilt_deg"]["max"] < by[name]["tilt_deg"]["limit"]
    assert (tmp_path / "px4_timeline.png").stat().st_size > 1000


def test_second_flight_flee_captured_then_killed_every_px4_lands_by_itself(px4):
    f = _get(px4, "flee")
    assert f.rc == -signal.SIGKILL and f.summary is None
    # the second flight armed and flew every instance again
    flown = _between(px4, f.marks["start"], f.marks["kill"])
    assert any(all(v["armed"] and v["position_enu"][2] > 1.0 for v in s["vehicles"])
               for s in flown)
    # the recorder's process finished the file the kill did not reach
    rec = read_recording(f.recording)
    assert not rec.truncated and rec.captured.any(), "the fleeing target was not captured"
    assert rec.config["mission"]["target"]["strategy"] == "flee"
    # PX4's failsafes alone: every vehicle down, disarmed, never above the fence top
    assert px4["flee_landed"], px4["truth"][-1]
    after = _between(px4, f.marks["kill"], f.marks["landed"])
    top = px4["config"].geofence[1][2]
    assert max(v["position_enu"][2] for s in after for v in s["vehicles"]) <= top
    assert_safe_ending(after, px4["config"])


def test_a_landed_vehicles_log_downloads_over_mavlink_and_is_the_flights(px4):
    p = px4.get("logs")
    assert p is not None, px4.get("error")
    assert p.returncode == 0, p.stderr[-2000:]
    got = sorted((px4["swarm"].tmp / "logs" / "c3").glob("*.ulg"))
    assert len(got) == 1, p.stdout
    from gcs.log.px4_review import align
    from gcs.log.ulog import read_ulog

    # the newest log is the flee flight's: its commands are in it
    log = read_ulog(got[0])
    assert log.sysid == 3 and not log.truncated
    al, why = align(read_recording(_get(px4, "flee").recording), 2, log)
    assert al is not None and al.method == "echo" and al.matched > 100, why


def test_the_harness_stops_every_instance_on_sigterm(px4):
    assert px4["stop_rc"] == 0
    text = px4["swarm"].log.read_text()
    assert "all instances stopped" in text
    ulogs = json.loads(text.split("ULogs: ", 1)[1].splitlines()[0])
    assert sorted(ulogs) == [str(i) for i in range(1, N + 2)] and all(ulogs.values())


# -- the stand-in held to PX4 -----------------------------------------------------------

def _standin(tmp: Path) -> Path:
    """Flight 2's scenario up to the cut (RING_S s of mission), on our simulated
    vehicles; its recording."""
    cfg, rec = tmp / "swarm.toml", tmp / "game.mcap"
    sitl = subprocess.Popen([*SWARMCAP, "sitl", "--vehicles", str(N + 1), "--base-port",
                             str(free_base_port(N + 1)), "--config-out", str(cfg)],
                            stdout=(tmp / "sitl.log").open("w"), stderr=subprocess.STDOUT,
                            cwd=tmp)
    try:
        assert wait_for(cfg.exists, 60), (tmp / "sitl.log").read_text()
        p = subprocess.run([*SWARMCAP, "fly", str(cfg), "--set-params", "--headless",
                            "--json", "--duration", f"{RING_S:g}", "--record", str(rec)],
                           capture_output=True, text=True, timeout=180, cwd=tmp)
        assert p.returncode == 0, p.stderr[-2000:]
    finally:
        sitl.send_signal(signal.SIGINT)
        sitl.wait(30)
    return rec


FIT = ["c3", "c4"]  # c1 was cut, c2 made late: their commands did not arrive as sent


def test_the_simulated_vehicles_fly_the_scenario_as_px4_does(px4):
    f = _get(px4, "game")
    if "standin" not in px4:
        raise AssertionError(f"the stand-in's flight: {px4.get('standin_error')!r}")
    standin = px4["standin"]
    on_px4 = flight_figures(f.recording, until=f.marks["cut"], fit_vehicles=FIT)
    on_sim = flight_figures(standin, fit_vehicles=FIT)
    print(json.dumps({"px4": on_px4, "sim": on_sim}))
    # The machine's load shows in two figures: telemetry age (PX4 36.5 ms p99 in a CI
    # rehearsal, 21 ms alone), left to benchmarks/bench_standin.py; and the step fitted to
    # one flight's commands (PX4 t50 1.0 s and the stand-in's 0.81 s in a CI rehearsal,
    # 0.65-0.77 alone), held here to three times the bench's bounds (a stand-in with a
    # wrong model is off by more)
    tolerances = {k: (dataclasses.replace(t, abs=3 * t.abs)
                      if k.startswith("step_") else t)
                  for k, t in sitl_tolerances().items() if k != "telemetry_age_p99_ms"}
    report = compare(on_px4, on_sim, tolerances)
    bad = [r for r in report if not r["ok"]]
    assert not bad, "\n".join(f"{r['figure']}: PX4 {r['px4']:.3g}, simulated {r['sim']:.3g}, "
                              f"allowed {r['allowed']}" for r in bad)
