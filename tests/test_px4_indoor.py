"""The indoor lab on real PX4 SITL: no GPS, every vehicle's position from motion capture
fused by PX4's EKF2, the target seen only by the mocap. Run when `$PX4_DIR` names a PX4
build (the PX4 tier, tests/test_px4.py), skipped otherwise.

One swarm of 4 + 1 instances as a lab's (`swarmcap px4 --indoor`: SIH's GPS off, EKF2 on
vision for position, height and yaw; SIH's true poses served as a mocap in OptiTrack's y-up
axes, 100 Hz, 20 ms late, EKF2_EV_DELAY matched) and one `swarmcap fly --set-params`:

- pre-flight tells each PX4 where its origin is on the earth (without it PX4 refuses Hold,
  so arming) and checks that EKF2 fuses the poses; the swarm arms and flies;
- the game target is captured; the ring holds; PX4's estimate against SIH's truth, and a
  vehicle that moves north moves north in PX4's frame as in the mocap's (y-up converted);
- the target's body lost for 2 s: the mission holds (capture UAVs hover, the target held),
  then resumes;
- c1's body lost for good: the ground station lands it at once, PX4 lands it on dead
  reckoning and stays armed on the floor (it detects no landing without a position) until
  the ground station stops its motors (`mocap.blind_disarm`, 8 s here); the others fly on;
- SIGTERM: every vehicle on the ground, disarmed, inside the fence.
"""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest
from conftest_sitl import (
    Flight,
    Swarm,
    all_on_ground,
    assert_safe_ending,
    fly_px4,
    px4_dir,
    px4_up,
    read_states,
    wait_for,
    warm_up_numba,
)

from gcs.analysis.truth import estimate_error, north_check
from gcs.config import load_config
from gcs.log.reader import read_recording

pytestmark = pytest.mark.skipif(px4_dir() is None, reason="no PX4 SITL build: set PX4_DIR "
                                "to one (make px4_sitl_default) to fly the PX4 tier")

N = 4
RING_S = 9.0  # s of mission before the target's body is lost (captured at 4-6 s)
BLIND_DISARM = 8.0  # s: c1 touched down 4-5 s after its body was lost, from 3 m


def _indoor(swarm: Swarm):
    def during(p, marks):
        px4_up(swarm, p, marks)
        time.sleep(RING_S)
        marks["target_lost"] = time.time()
        swarm.fault(f"{N + 1}:unseen@0-2")
        time.sleep(4.5)
        marks["c1_lost"] = time.time()
        swarm.fault("1:unseen@0-600")
        wait_for(lambda: _c1_down(swarm), 30)
        marks["c1_down"] = time.time()
        time.sleep(1.0)
        marks["sigterm"] = time.time()
        p.send_signal(signal.SIGTERM)
    return during


def _c1_down(swarm: Swarm) -> bool:
    s = swarm.truth()[-1:]
    return bool(s) and not s[0]["vehicles"][0]["armed"]


@pytest.fixture(scope="module")
def indoor(tmp_path_factory):
    warm_up_numba()
    tmp = tmp_path_factory.mktemp("px4-indoor")
    swarm = Swarm(tmp, N + 1, ("--indoor", "--mocap-axes", "yup", "--mocap-latency", "0.02"))
    out: dict = {"swarm": swarm}
    try:
        assert swarm.ready(), swarm.log.read_text()[-3000:]
        text = swarm.cfg.read_text()
        assert text.rstrip().splitlines()[-6] == "[mocap]", text  # the last table
        swarm.cfg.write_text(text + f"blind_disarm = {BLIND_DISARM}\n")
        out["flight"] = fly_px4(swarm, "indoor", swarm.cfg, ["--set-params", "--duration", "120"],
                                _indoor(swarm))
        wait_for(lambda: all_on_ground(swarm.states), 40)
        out["flight"].marks["landed"] = time.time()
    except Exception as e:  # noqa: BLE001 (each test reports what it lacks)
        out["error"] = e
    finally:
        out["stop_rc"] = swarm.stop()
    out["config"] = load_config(swarm.cfg)
    out["truth"] = read_states(swarm.states)
    yield out


def _flight(indoor) -> Flight:
    if "flight" not in indoor:
        raise AssertionError(f"not flown: {indoor.get('error')!r}\n"
                             + indoor["swarm"].log.read_text()[-2000:])
    return indoor["flight"]


def _between(indoor, t0: float, t1: float) -> list[dict]:
    return [s for s in indoor["truth"] if t0 <= s["wall"] <= t1]


def test_the_lab_configuration_has_the_mocap_and_no_gps(indoor):
    cfg = indoor["config"]
    assert cfg.mocap.system == "udp" and cfg.mocap.axes == "yup"
    assert cfg.mocap.latency == pytest.approx(0.02)
    log = (indoor["swarm"].tmp / "px4" / "instance_0" / "px4.log").read_text()
    for name, value in (("SENS_EN_GPSSIM", "0"), ("EKF2_GPS_CTRL", "0"),
                        ("EKF2_EV_CTRL", "11"), ("EKF2_HGT_REF", "3"), ("EKF2_EV_DELAY", "20")):
        assert f"{name}: curr:" in log and f"-> new: {value}" in log.split(f"{name}: curr:")[1]
    assert "sensor_gps_sim" not in log


def test_indoor_px4_arms_on_the_mocap_and_captures_with_the_ring_holding(indoor):
    f = _flight(indoor)
    ev = "\n".join(f.summary["events"])
    assert "armed 5 vehicles" in ev, f.summary.get("failure")
    rec = read_recording(f.recording)
    assert rec.captured.any(), "not captured"
    cap = rec.wall[np.flatnonzero(rec.captured)[0]] * 1e-9
    assert cap < f.marks["target_lost"] - 2.0
    k = (rec.wall * 1e-9 >= cap + 2.0) & (rec.wall * 1e-9 <= f.marks["target_lost"])
    wobble = []
    for i in range(N):
        d = np.linalg.norm(rec.position[k, i] - rec.position[k, -1], axis=1)
        wobble.append(float(np.sqrt(np.mean((d - d.mean()) ** 2))))
    assert np.median(wobble) < 0.15, wobble  # measured 0.05-0.08
    assert f.summary["mocap_frames"] > 0 and min(f.summary["mocap_sent_per_vehicle"].values())


def test_px4s_estimate_is_the_mocaps_and_north_is_north(indoor):
    f = _flight(indoor)
    rec = read_recording(f.recording)
    window = (f.marks["up"], f.marks["target_lost"])
    err = estimate_error(rec, indoor["truth"], *window)
    caps = [err[c] for c in rec.captures]
    # measured 0.05 m median, 0.10 m p95 (GPS outdoors: 0.3 m median)
    assert max(e["median"] for e in caps) < 0.15, err
    assert max(e["p95"] for e in caps) < 0.3, err
    north = north_check(rec, indoor["truth"], *window)
    assert len(north) == N and all(v["moved_m"] > 1.0 for v in north.values()), north
    # a turned frame shows as a slope near 0 or -1 and a turn of 90 or 180 degrees; lag and
    # noise take a few percent of the slope (0.93 seen for a UAV that moved 1.8 m), a loaded
    # CI machine's timing jitter the correlation (0.90 seen, slope 0.998)
    assert all(abs(v["slope"] - 1.0) < 0.1 and abs(v["turn_deg"]) < 10.0
               and v["correlation"] > 0.8 for v in north.values()), north


def test_the_targets_body_lost_the_mission_holds_then_resumes(indoor):
    f = _flight(indoor)
    ev = "\n".join(f.summary["events"])
    assert "mocap: target target lost" in ev and "the mission holds" in ev, ev[-3000:]
    assert "the capture UAVs hover until it is fresh, the target is held" in ev
    assert "its state is fresh again: pursuit resumes" in ev
    assert f.summary["blind_holds"] >= 1
    held = _between(indoor, f.marks["target_lost"], f.marks["c1_lost"])
    assert held and all(v["armed"] and v["mode"] == "OFFBOARD" and v["position_enu"][2] > 1.0
                        for s in held for v in s["vehicles"])


def test_a_capture_uavs_body_lost_it_lands_blind_its_motors_stopped_the_rest_fly_on(indoor):
    f = _flight(indoor)
    ev = "\n".join(f.summary["events"])
    assert "mocap: c1 lost" in ev and "land c1, out of the mission" in ev, ev[-3000:]
    after = _between(indoor, f.marks["c1_lost"], f.marks["sigterm"])
    c1 = [s["vehicles"][0] for s in after]
    assert not c1[-1]["armed"] and c1[-1]["position_enu"][2] < 0.3, c1[-1]
    # PX4 was on the floor, armed, in Land, when its motors were stopped
    on_floor = [v for s, v in zip(after, c1, strict=True) if v["position_enu"][2] < 0.1
                and s["wall"] < f.marks["c1_down"] - 1.0]
    assert on_floor and all(v["armed"] and v["mode"] == "LAND" for v in on_floor), c1
    assert "c1 landed blind and PX4 is still armed" in ev and "stopping its motors" in ev
    z0 = c1[0]["position_enu"][2]
    assert max(v["position_enu"][2] for v in c1) < z0 + 0.5, "c1 climbed without its mocap"
    assert all(v["armed"] and v["mode"] == "OFFBOARD" for s in after for v in s["vehicles"][1:])


def test_sigterm_lands_every_indoor_vehicle(indoor):
    f = _flight(indoor)
    assert f.rc in (0, 3), f.stderr[-2000:]
    assert "Traceback" not in f.stderr
    out = {o["name"]: o["state"] for o in f.summary["outcomes"]}
    assert all(out[n] == "landed" for n in ("c2", "c3", "c4", "target")), out
    assert_safe_ending(_between(indoor, f.marks["sigterm"], f.marks["landed"]),
                       indoor["config"])
    assert indoor["stop_rc"] == 0
