"""Every way a flight can end, one flight per fault: `swarmcap sitl` (the simulated PX4
vehicles, with the fault) and `swarmcap fly` (the ground station) as separate processes,
judged from the vehicles' ground truth (`swarmcap sitl --states`): every vehicle ends
disarmed on the ground, never leaves the geofence by more than its margin, the recording
is complete (readable up to the kill when the ground station is killed), and the summary
names what happened.

The flights run two at a time in one module fixture (each test reads its own result);
faults mid-flight go in through `swarmcap sitl --faults-from-stdin` once the ground truth
shows the vehicles airborne in Offboard.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from conftest_sitl import (
    all_airborne,
    all_on_ground,
    assert_safe_ending,
    free_base_port,
    read_states,
    wait_for,
    warm_up_numba,
)

from gcs.config import load_config
from gcs.log.reader import read_recording

SWARMCAP = [sys.executable, "-m", "gcs.cli"]
FAST = ["--param", "MPC_LAND_SPEED=1.5", "--param", "COM_DISARM_LAND=0.5",
        "--boot-time", "0.3"]
# A 2-core machine runs two flights (four processes) at a time here: the watchdog's
# 0.25 s would hold flights for the machine's stalls, not for the faults under test.
FLIGHT = ("\n[flight]\ntakeoff_altitude = 2.0\ntakeoff_timeout = 12.0\nlanding_timeout = 25.0\n"
          "watchdog_timeout = 0.5\n")


@dataclass
class Scenario:
    name: str
    vehicles: int = 3
    sitl: list[str] = field(default_factory=list)  # extra `swarmcap sitl` arguments
    fly: list[str] = field(default_factory=lambda: ["--set-params"])
    duration: float = 6.0
    fault: str | None = None  # SYSID:KIND given mid-mission
    signals: list[str] = field(default_factory=list)  # sent to the ground station mid-flight
    stop: bool = False  # SIGSTOP / SIGCONT the ground station (a stalled machine)
    kill: bool = False  # SIGKILL the ground station mid-flight
    second: bool = False  # then fly the same swarm again
    flight: str = FLIGHT


@dataclass
class Result:
    scenario: Scenario
    rc: int | None
    summary: dict | None
    stderr: str
    states: list[dict]
    config: object
    recording: Path
    second: dict | None = None
    second_rc: int | None = None
    seconds: float = 0.0




def _fly(sc: Scenario, cfg: Path, rec: Path, tmp: Path, states: Path, sitl,
         tag: str = "") -> tuple[int | None, dict | None, str]:
    out, err = tmp / f"fly{tag}.json", tmp / f"fly{tag}.err"
    args = [*SWARMCAP, "fly", str(cfg), "--headless", "--json", "--duration",
            str(sc.duration), "--record", str(rec), *sc.fly]
    with out.open("w") as fo, err.open("w") as fe:
        p = subprocess.Popen(args, stdout=fo, stderr=fe, stdin=subprocess.DEVNULL, cwd=tmp)
        if sc.fault or sc.signals or sc.stop or sc.kill:
            if wait_for(lambda: all_airborne(states, sc.vehicles) or p.poll() is not None, 60):
                time.sleep(1.5)  # into the mission
                if sc.fault:
                    sitl.stdin.write(sc.fault + "\n")
                    sitl.stdin.flush()
                if sc.stop:
                    p.send_signal(signal.SIGSTOP)
                    time.sleep(0.75)
                    p.send_signal(signal.SIGCONT)
                if sc.kill:
                    time.sleep(1.0)
                    p.kill()
                for i, name in enumerate(sc.signals):
                    time.sleep(1.0 if i == 0 else 0.8)
                    p.send_signal(getattr(signal, name))
        try:
            rc = p.wait(timeout=150)
        except subprocess.TimeoutExpired:
            p.kill()
            rc = None
    text = out.read_text()
    try:
        summary = json.loads(text) if text.strip() else None
    except json.JSONDecodeError:
        summary = None
    return rc, summary, err.read_text()


def run(sc: Scenario, tmp: Path) -> Result:
    t0 = time.monotonic()
    tmp.mkdir(parents=True, exist_ok=True)
    base = free_base_port(sc.vehicles)
    cfg, states = tmp / "swarm.toml", tmp / "states.jsonl"
    sitl = subprocess.Popen(
        [*SWARMCAP, "sitl", "--vehicles", str(sc.vehicles), "--base-port", str(base),
         "--config-out", str(cfg), "--states", str(states), "--faults-from-stdin",
         *FAST, *sc.sitl], stdin=subprocess.PIPE, stdout=(tmp / "sitl.log").open("w"),
        stderr=subprocess.STDOUT, text=True, cwd=tmp)
    try:
        ready = wait_for(lambda: cfg.exists() and states.exists(), 90)
        assert ready, (tmp / "sitl.log").read_text()
        cfg.write_text(cfg.read_text() + sc.flight)
        rec = tmp / "flight.mcap"
        rc, summary, err = _fly(sc, cfg, rec, tmp, states, sitl)
        second = second_rc = None
        if sc.second:
            wait_for(lambda: all_on_ground(states), 30)
            second_rc, second, _ = _fly(Scenario("again"), cfg, tmp / "again.mcap", tmp,
                                        states, sitl, "2")
        # whatever the ground station did, PX4's own failsafes may still be landing some
        wait_for(lambda: all_on_ground(states), 40)
    finally:
        sitl.send_signal(signal.SIGINT)
        try:
            sitl.wait(20)
        except subprocess.TimeoutExpired:
            sitl.kill()
    return Result(sc, rc, summary, err, read_states(states), load_config(cfg), rec, second,
                  second_rc, time.monotonic() - t0)


SCENARIOS = [  # the longest first: two at a time, they pack tighter
    Scenario("signals_then_second_flight", signals=["SIGTERM", "SIGINT"], duration=30.0,
             second=True),
    Scenario("deaf_mid_flight", fault="1:deaf", duration=8.0),
    Scenario("battery", fault="1:battery", duration=14.0),
    Scenario("weak", sitl=["--fault", "1:weak@0"]),
    Scenario("link_cut", fault="1:cut"),
    Scenario("target_silent", fault="3:cut"),
    Scenario("watchdog_stall", stop=True, duration=6.0),
    Scenario("mute", fault="1:mute"),
    Scenario("origin_offset", sitl=["--alt-bias", "1.0", "-1.0", "0.6"]),
    Scenario("gcs_killed", kill=True, duration=30.0),
    Scenario("deaf_from_start", sitl=["--fault", "1:deaf@0"], duration=4.0),
    Scenario("unsafe_px4_params", fly=[], duration=3.0),
]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    warm_up_numba()
    tmp = tmp_path_factory.mktemp("faults")
    with ThreadPoolExecutor(2) as pool:
        futs = {sc.name: pool.submit(run, sc, tmp / sc.name) for sc in SCENARIOS}
        out = {}
        for name, f in futs.items():
            try:
                out[name] = f.result()
            except Exception as e:  # noqa: BLE001 (this scenario's test reports it)
                out[name] = e
        return out


def _get(results, name: str) -> Result:
    r = results[name]
    if isinstance(r, Exception):
        raise AssertionError(f"{name}: the flight could not be run: {r!r}")
    return r


def _outcomes(r: Result) -> dict[str, dict]:
    assert r.summary is not None, r.stderr[-2000:]
    return {o["name"]: o for o in r.summary["outcomes"]}


def _events(r: Result) -> str:
    return "\n".join(r.summary["events"])


def _recording_complete(r: Result) -> None:
    rec = read_recording(r.recording)
    assert not rec.truncated and len(rec.events) > 0


def test_a_vehicle_deaf_from_the_start_keeps_every_vehicle_on_the_ground(results):
    r = _get(results, "deaf_from_start")
    assert_safe_ending(r.states, r.config)
    assert r.rc == 1, r.stderr[-2000:]  # could not start, all on the ground
    assert "c1" in r.summary["failure"] and "did not answer" in r.summary["failure"]
    assert {o["state"] for o in _outcomes(r).values()} == {"disarmed"}
    assert not any(v["armed"] for line in r.states for v in line["vehicles"])


def test_a_vehicle_deaf_to_land_is_handed_to_its_failsafe_and_lands(results):
    r = _get(results, "deaf_mid_flight")
    assert_safe_ending(r.states, r.config)
    c1 = _outcomes(r)["c1"]
    assert "refused land" in c1["what"] and "offboard-loss failsafe" in c1["what"]
    assert "c1 refuses land" in _events(r)
    _recording_complete(r)


def test_a_cut_link_leaves_that_vehicle_to_its_failsafe_which_lands_it(results):
    r = _get(results, "link_cut")
    assert_safe_ending(r.states, r.config)
    out = _outcomes(r)
    assert out["c1"]["state"] == "left to failsafe" and r.rc == 3
    assert out["c2"]["state"] == out["target"]["state"] == "landed"
    assert "c1 left the mission" in _events(r)
    _recording_complete(r)


def test_a_mute_vehicle_still_lands_on_the_land_it_cannot_acknowledge(results):
    r = _get(results, "mute")
    assert_safe_ending(r.states, r.config)
    assert _outcomes(r)["c1"]["state"] in ("left to failsafe", "unknown") and r.rc == 3
    assert "land sent" in _outcomes(r)["c1"]["what"]
    _recording_complete(r)


def test_a_weak_vehicle_fails_the_take_off_and_every_vehicle_lands(results):
    r = _get(results, "weak")
    assert_safe_ending(r.states, r.config)
    assert r.rc == 1 and "take-off: not at 2 m" in r.summary["failure"]
    assert "c1" in r.summary["failure"]
    assert not r.summary["started"]
    _recording_complete(r)


def test_a_draining_battery_lands_that_vehicle_and_the_others_go_on(results):
    r = _get(results, "battery")
    assert_safe_ending(r.states, r.config)
    assert r.rc == 0, r.stderr[-2000:]
    assert "c1: battery" in _events(r) and "c1" in r.summary.get("faulted", [])
    assert "battery" in _outcomes(r)["c1"]["what"]
    _recording_complete(r)


def test_a_silent_target_stops_the_chase_and_is_named(results):
    r = _get(results, "target_silent")
    assert_safe_ending(r.states, r.config)
    assert "target target lost" in _events(r)
    assert _outcomes(r)["target"]["state"] == "left to failsafe" and r.rc == 3
    rec = read_recording(r.recording)
    assert not rec.truncated


def test_killing_the_ground_station_leaves_px4s_failsafe_landing_in_the_fence(results):
    r = _get(results, "gcs_killed")
    assert r.rc == -signal.SIGKILL and r.summary is None
    assert_safe_ending(r.states, r.config)
    # the recorder's process, which the kill does not reach, finished the file
    rec = read_recording(r.recording)
    assert not rec.truncated and len(rec) > 30


def test_sigterm_lands_a_second_signal_reports_and_a_second_flight_arms(results):
    r = _get(results, "signals_then_second_flight")
    assert_safe_ending(r.states, r.config)
    assert r.rc == 0, r.stderr[-2000:]
    ev = _events(r)
    assert "SIGTERM: landing all" in ev and "SIGINT again: still landing" in ev
    assert "Traceback" not in r.stderr
    _recording_complete(r)
    # PX4 returned to Offboard after landing; the second flight puts it in Hold and arms
    assert r.second_rc == 0, r.second
    assert "switching to Hold so it can arm" in "\n".join(r.second["events"])
    assert {o["state"] for o in r.second["outcomes"]} == {"landed"}


def test_a_watchdog_hold_never_resumed_is_in_the_summary(results):
    r = _get(results, "watchdog_stall")
    assert_safe_ending(r.states, r.config)
    assert r.summary["watchdog_hold_unresolved"], _events(r)
    assert r.summary["watchdog_holds"] >= 1 and r.rc == 0
    _recording_complete(r)


def test_take_off_is_judged_above_home_whatever_the_local_origin(results):
    r = _get(results, "origin_offset")
    assert_safe_ending(r.states, r.config)
    assert r.rc == 0 and r.summary["started"], r.summary["failure"]


def test_px4s_default_failsafes_are_refused_naming_the_parameter(results):
    r = results["unsafe_px4_params"]
    assert r.rc == 1
    f = r.summary["failure"]
    assert "RTL_RETURN_ALT = 60" in f and "COM_OBL_RC_ACT = 0" in f and "--set-params" in f
    assert not any(v["armed"] for line in r.states for v in line["vehicles"])


def test_take_off_above_the_fence_is_refused_before_anything_connects(tmp_path):
    cfg = tmp_path / "swarm.toml"
    cfg.write_text('[[vehicle]]\nname = "c1"\nrole = "capture"\nurl = "udpin://127.0.0.1:1"\n'
                   'system_id = 1\n[[vehicle]]\nname = "t"\nrole = "target"\n'
                   'url = "udpin://127.0.0.1:2"\nsystem_id = 2\n[flight]\n'
                   "takeoff_altitude = 50\n")
    p = subprocess.run([*SWARMCAP, "fly", str(cfg), "--headless"], capture_output=True,
                       text=True, timeout=60, cwd=tmp_path)
    assert p.returncode == 2 and "flight.takeoff_altitude = 50.0" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
