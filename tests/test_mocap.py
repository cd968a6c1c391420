"""gcs.flight.mocap without vehicles: libmotioncapture's mock backend, known poses in both axis
conventions, stale/lost detection and its safe action (gcs.flight.mocap_health), outlier
rejection, the send rate."""

from __future__ import annotations

import asyncio
import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

from gcs.config import ConfigError, MocapConfig, from_dict
from gcs.flight.mocap import MocapFusion
from gcs.flight.mocap_health import MocapHealth
from gcs.flight.mocap_io import MocapError, open_source, pose_covariance
from mission.frames import (
    enu_to_mocap,
    euler_from_quat_ned,
    quat_enu_to_mocap,
    quat_from_yaw_enu,
    quat_mocap_to_enu,
)


class Sink:
    """Records what would go to PX4."""

    def __init__(self) -> None:
        self.sent: list[tuple[int, np.ndarray, np.ndarray, int]] = []

    def send(self, time_usec, pos_ned, q_ned_frd, reset_counter) -> None:
        self.sent.append((time_usec, np.array(pos_ned), np.array(q_ned_frd), reset_counter))


def body(name, pos, q):
    w, x, y, z = q
    return SimpleNamespace(name=name, position=np.asarray(pos, float),
                           rotation=SimpleNamespace(w=w, x=x, y=y, z=z))


def mock_string(bodies: dict) -> str:
    return ";".join(f"{n}({','.join(f'{c:.7f}' for c in (*p, *q))})"
                    for n, (p, q) in bodies.items())


def wait_for(pred, timeout=3.0):
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


@pytest.mark.parametrize("axes", ["zup", "yup"])
def test_mock_backend_known_poses_to_world_and_px4(axes):
    """Static bodies from libmotioncapture's mock (name(x,y,z,qw,qx,qy,qz)) in either axis
    convention come out at their world ENU poses, and PX4 gets local NED about the
    vehicle's origin with the body-FRD attitude: facing east is NED yaw +90 deg (the
    classic slip gives 0), facing north is 0."""
    world = {"c1": ((1.0, 2.0, 3.0), quat_from_yaw_enu(0.0)),  # facing east
             "c2": ((-4.0, 0.5, 1.0), quat_from_yaw_enu(math.pi / 2))}  # facing north
    in_mocap = {n: (enu_to_mocap(p, axes), quat_enu_to_mocap(q, axes))
                for n, (p, q) in world.items()}
    cfg = MocapConfig(system="mock", axes=axes, mock_bodies=mock_string(in_mocap))
    f = MocapFusion(cfg, open_source(cfg), {"c1": "c1", "c2": "c2"})
    sinks = {"c1": Sink(), "c2": Sink()}
    origins = {"c1": np.zeros(3), "c2": np.array([-4.0, -1.5, 0.0])}
    for n in sinks:
        f.attach(n, sinks[n], lambda n=n: origins[n])
    f.start()
    try:
        wait_for(lambda: all(len(s.sent) >= 5 for s in sinks.values()))
    finally:
        f.stop()
    for n, (p, q) in world.items():
        _, pos, quat = f.pose(n)
        assert pos == pytest.approx(p, abs=1e-6)
        assert quat == pytest.approx(q, abs=1e-6)
    _, ned, q_frd, reset = sinks["c1"].sent[-1]
    assert ned == pytest.approx([2.0, 1.0, -3.0], abs=1e-6) and reset == 0
    assert np.degrees(euler_from_quat_ned(q_frd)) == pytest.approx([0, 0, 90], abs=1e-3)
    _, ned, q_frd, _ = sinks["c2"].sent[-1]
    assert ned == pytest.approx([2.0, 0.0, -1.0], abs=1e-6)  # about its origin
    assert np.degrees(euler_from_quat_ned(q_frd)) == pytest.approx([0, 0, 0], abs=1e-3)


def test_yup_known_pose_by_hand():
    """OptiTrack (y up): Motive (1, 3, -2) is ENU (1, 2, 3); a yaw of +90 deg about
    Motive's y (up) is a turn to the left: facing north."""
    cfg = MocapConfig(system="mock", axes="yup", mock_bodies="x")
    f = MocapFusion(cfg, None, {"b": "b"})
    s = math.sqrt(0.5)
    f.process(0.0, {"b": body("b", (1.0, 3.0, -2.0), (s, 0.0, s, 0.0))})
    _, p, q = f.pose("b")
    assert p == pytest.approx([1.0, 2.0, 3.0])
    assert q == pytest.approx(quat_from_yaw_enu(math.pi / 2), abs=1e-9)
    assert quat_mocap_to_enu((1.0, 0, 0, 0), "yup") == pytest.approx([1, 0, 0, 0])


def test_round_trip_of_random_poses_both_conventions():
    rng = np.random.default_rng(3)
    for axes in ("zup", "yup"):
        q = rng.normal(size=(50, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        q[q[:, 0] < 0] *= -1
        p = rng.normal(size=(50, 3))
        assert quat_mocap_to_enu(quat_enu_to_mocap(q, axes), axes) == pytest.approx(q)
        cfg = MocapConfig(system="mock", axes=axes, mock_bodies="x")
        f = MocapFusion(cfg, None, {"b": "b"})
        for i in range(50):
            f.process(float(i), {"b": body("b", enu_to_mocap(p[i], axes),
                                           quat_enu_to_mocap(q[i], axes))})
            _, pp, qq = f.pose("b")
            assert pp == pytest.approx(p[i]) and qq == pytest.approx(q[i])


def test_missing_body_unseen_then_stale_then_lost():
    cfg = MocapConfig(system="mock", mock_bodies="c1(0,0,1,1,0,0,0)")
    f = MocapFusion(cfg, open_source(cfg), {"c1": "c1", "c2": "c2"}).start()
    try:
        wait_for(lambda: f.frames >= 10)
        assert f.preflight(["c1", "c2"]) == [("c2", "mocap body 'c2' never seen")]
        assert f.state_of("c1") == "ok" and f.frame_rate() > 50
    finally:
        f.stop()
    t0 = f.pose("c1")[0]
    assert f.state_of("c1", t0 + 0.19) == "ok"
    assert f.state_of("c1", t0 + 0.21) == "stale"
    assert f.state_of("c1", t0 + 0.51) == "lost"
    assert f.transitions(t0 + 0.1) == [("c1", "unseen", "ok")]
    assert f.transitions(t0 + 0.3) == [("c1", "ok", "stale")]
    assert f.transitions(t0 + 0.6) == [("c1", "stale", "lost")]
    assert f.preflight(["c1"], t0 + 0.6)[0] == ("c1", "mocap body 'c1' unseen 0.6 s")


class FakeLink:
    """What the flight commands of a vehicle, recorded (no MAVSDK)."""

    armed = True

    def __init__(self, name, calls) -> None:
        self.name, self.calls = name, calls

    def flight_mode_name(self) -> str:
        return "LAND" if f"{self.name} land" in self.calls else "OFFBOARD"

    def send_velocity(self, v) -> None:
        self.calls.append(f"{self.name} zero" if not np.any(v) else f"{self.name} move")

    async def hold(self) -> None:
        self.calls.append(f"{self.name} hold")

    async def land(self) -> None:
        self.calls.append(f"{self.name} land")


@pytest.mark.parametrize("action", ["hold", "land"])
def test_lost_body_holds_or_lands_that_vehicle_only(action):
    """The health observer turns c1's lost body into the flight's fault: c1 (only) gets
    zero velocity and the configured action, and leaves the mission."""
    from gcs.cli.run import sim_layout
    from gcs.flight.lifecycle import Flight
    from gcs.flight.modes import Mode

    cfg, _ = sim_layout(2, ports=[1, 2, 3])
    mocap = MocapConfig(system="mock", mock_bodies="x", lost_action=action)
    f = MocapFusion(mocap, None, {"c1": "c1", "c2": "c2"})
    calls: list[str] = []

    async def go():
        links = {n: FakeLink(n, calls) for n in ("c1", "c2", "target")}
        flight = Flight(cfg, links, log=None)
        for mode in (Mode.ARMING, Mode.TAKEOFF, Mode.OFFBOARD, Mode.FLYING):
            assert flight.machine.to(mode)
        health = MocapHealth(f, flight)
        for k in range(80):  # c1 vanishes after frame 10; c2 stays
            t = k * 0.01
            bodies = {"c2": body("c2", (1, 0, 1), (1, 0, 0, 0))}
            if k < 10:
                bodies["c1"] = body("c1", (0, 0, 1), (1, 0, 0, 0))
            f.process(t, bodies)
            health.check(t)
            await asyncio.sleep(0)
        await asyncio.sleep(0.01)
        return flight

    flight = asyncio.run(go())
    assert flight.faulted == {"c1": "mocap lost"}
    assert calls == ["c1 zero", f"c1 {action}"]
    texts = [e.text for e in flight.events if e.kind == "fault"]
    assert any("c1 stale" in t for t in texts)
    assert any("c1 lost" in t and f"{action} c1" in t for t in texts)
    assert not any("c2" in t for t in texts)
    # the vehicle left the mission: the others fly on
    assert flight.flown_names() == ["c1", "c2", "target"]
    assert not flight.control.in_mission("c1") and flight.control.in_mission("c2")


def test_outliers_rejected_and_reacquisition_after_lost_resets():
    cfg = MocapConfig(system="mock", mock_bodies="x", max_speed=5.0)
    f = MocapFusion(cfg, None, {"c1": "c1"})
    sink = Sink()
    f.attach("c1", sink, lambda: np.zeros(3))
    q = (1.0, 0, 0, 0)
    t = 0.0
    for k in range(20):  # moving at 2 m/s: fine
        t = k * 0.01
        f.process(t, {"c1": body("c1", (0.02 * k, 0, 1), q)})
    for _ in range(3):  # a 1 m jump for 3 frames: 100 m/s, rejected
        t += 0.01
        f.process(t, {"c1": body("c1", (1.4, 0, 1), q)})
    t += 0.01
    f.process(t, {"c1": body("c1", (0.44, 0, 1), q)})
    assert f.tracks["c1"].outliers == 3 and f.tracks["c1"].frames == 21
    assert f.pose("c1")[1] == pytest.approx([0.44, 0, 1])
    assert any("3 outliers" in t or "1 outlier" in t for _, t in f.events())
    t += 1.0  # lost, then seen 3 m away: a new track, PX4 told by the reset counter
    f.process(t, {"c1": body("c1", (3.44, 0, 1), q)})
    assert f.pose("c1")[1] == pytest.approx([3.44, 0, 1]) and sink.sent[-1][3] == 1
    assert all(s[0] == int(round(s[0])) for s in sink.sent)


def test_forward_rate_limited_to_rate_and_stamped_with_capture_time():
    cfg = MocapConfig(system="mock", mock_bodies="x", rate=100.0, latency=0.004)
    f = MocapFusion(cfg, None, {"c1": "c1"})
    sink = Sink()
    f.attach("c1", sink, lambda: np.zeros(3))
    n = 480  # 2 s at 240 Hz
    for k in range(n):
        f.process(10.0 + k / 240.0, {"c1": body("c1", (0, 0, 1), (1, 0, 0, 0))})
    assert len(sink.sent) == pytest.approx(200, abs=3)
    assert sink.sent[0][0] == int((10.0 - 0.004) * 1e6)
    gaps = np.diff([s[0] for s in sink.sent]) / 1e6
    assert gaps.max() < 0.0126  # never more than one 240 Hz frame late
    f2 = MocapFusion(MocapConfig(system="mock", mock_bodies="x", rate=100.0), None,
                     {"c1": "c1"})
    s2 = Sink()
    f2.attach("c1", s2, lambda: np.zeros(3))
    rng = np.random.default_rng(0)
    for k in range(200):  # a 100 Hz mocap with 2 ms jitter: every frame goes out
        f2.process(k / 100.0 + rng.uniform(-0.002, 0.002),
                   {"c1": body("c1", (0, 0, 1), (1, 0, 0, 0))})
    assert len(s2.sent) == 200


def test_target_filter_fed_and_predicted_to_now():
    cfg = MocapConfig(system="mock", mock_bodies="x", noise=0.001)
    f = MocapFusion(cfg, None, {"t": "target"}, target_body="t")
    assert f.target_estimate(0.0) is None
    rng = np.random.default_rng(4)
    for k in range(300):
        t = k * 0.01
        f.process(t, {"t": body("t", (1.5 * t + rng.normal(0, 0.001), 2.0, 3.0),
                                (1, 0, 0, 0))})
    p, v, P = f.target_estimate(3.0)
    assert p == pytest.approx([4.5, 2.0, 3.0], abs=0.01)
    assert v == pytest.approx([1.5, 0.0, 0.0], abs=0.3)
    assert P.shape == (6, 6)
    p, v, _ = f.target_estimate(10.0)  # lost: parked where the track was at `lost`
    assert v.tolist() == [0, 0, 0] and p[0] == pytest.approx(1.5 * 3.49, abs=0.2)


def test_process_cost_five_bodies():
    """A frame of 5 bodies, each converted, checked and forwarded, costs well under a
    millisecond (the mocap thread holds the GIL that long at most per frame)."""
    cfg = MocapConfig(system="mock", mock_bodies="x")
    names = [f"c{i}" for i in range(5)]
    f = MocapFusion(cfg, None, {n: n for n in names})
    for n in names:
        f.attach(n, Sink(), lambda: np.zeros(3))
    for k in range(300):
        f.process(k * 0.01, {n: body(n, (i, 0, 1), (1, 0, 0, 0))
                             for i, n in enumerate(names)})
    med = float(np.median(list(f._process)))
    assert med < 1.5e-3, med


def test_covariance_layout():
    cov = pose_covariance(0.01, 0.1)
    assert len(cov) == 21 and cov[0] == cov[6] == cov[11] == pytest.approx(1e-4)
    assert cov[15] == cov[18] == cov[20] == pytest.approx(1e-2) and sum(cov) == pytest.approx(
        3e-4 + 3e-2)


def test_sources_and_config():
    with pytest.raises(MocapError, match="swarmcap sim --mocap"):
        open_source(MocapConfig(system="sim"))
    base = {"vehicle": [
        {"name": "c1", "role": "capture", "url": "udpin://0.0.0.0:14540", "system_id": 1,
         "body": "cf1"},
        {"name": "t", "role": "target", "target_mode": "observe"}]}
    cfg = from_dict({**base, "mocap": {"system": "vicon", "host": "10.0.0.2", "axes": "zup",
                                       "lost_action": "land", "rate": 120}})
    assert cfg.mocap.rate == 120.0 and cfg.mocap.lost_action == "land"
    assert cfg.vehicles[0].rigid_body == "cf1" and cfg.target.rigid_body == "t"
    assert [v.name for v in cfg.linked] == ["c1"]
    for change, words in [
        ({}, "vehicle[1]: a target without url and system_id needs a [mocap] table"),
        ({"mocap": {"system": "kinect"}}, "mocap.system = 'kinect': must be one of"),
        ({"mocap": {"system": "vicon"}}, "mocap.host: missing"),
        ({"mocap": {"system": "sim", "rate": 20}}, "mocap.rate = 20.0: must be in [50, 1000]"),
        ({"mocap": {"system": "sim", "axes": "xup"}}, "mocap.axes = 'xup'"),
        ({"mocap": {"system": "sim", "lost_action": "kill"}}, "mocap.lost_action = 'kill'"),
        ({"mocap": {"system": "sim", "stale": 0.6}}, "mocap.lost = 0.5: must be greater"),
        ({"mocap": {"system": "sim", "colour": 1}}, "mocap.colour: unknown key"),
        ({"mocap": {"system": "mock"}}, "mocap.mock_bodies: missing"),
    ]:
        data = {**base, **change}
        if not change:  # and without [mocap], a body name has no meaning either
            data = {"vehicle": [{k: v for k, v in base["vehicle"][0].items() if k != "body"},
                                base["vehicle"][1]]}
        with pytest.raises(ConfigError) as e:
            from_dict(data)
        assert words in str(e.value), (words, str(e.value))
    shared = [base["vehicle"][0], {"name": "c2", "role": "capture", "system_id": 2,
                                   "url": "udpin://0.0.0.0:14540"}, base["vehicle"][1]]
    with pytest.raises(ConfigError, match=r"vehicle\[1\].url = 'udpin://0.0.0.0:14540': "
                                          r"shared with vehicle\[0\]; with \[mocap\]"):
        from_dict({"vehicle": shared, "mocap": {"system": "sim"}})
    plain = [{k: v for k, v in d.items() if k != "body"} for d in shared[:2]]
    linked_target = shared[2] | {"url": "udpin://0.0.0.0:14541", "system_id": 3}
    assert len(from_dict({"vehicle": plain + [linked_target]}).vehicles) == 3  # no mocap: fine
    with pytest.raises(ConfigError, match=r"vehicle\[1\].body = 'cf1': duplicate"):
        from_dict({"vehicle": [base["vehicle"][0], base["vehicle"][1] | {"body": "cf1"}],
                   "mocap": {"system": "sim"}})


def test_preflight_names_a_px4_that_does_not_fuse_its_poses():
    """Poses sent to three vehicles: one's PX4 estimate sits where its body is (fused), one
    has no local position, one's estimate is 0.8 m off (a frame or axes mistake): the two
    are named, with PX4's own complaint."""
    mocap = MocapConfig(system="mock", mock_bodies="x")
    f = MocapFusion(mocap, None, {"a": "a", "b": "b", "c": "c"})
    for n in "abc":
        f.attach(n, Sink(), lambda: np.zeros(3))
    for k in range(5):
        f.process(1.0 + 0.01 * k, {n: body(n, (1.0, 2.0, 0.0), (1, 0, 0, 0)) for n in "abc"})

    def link(local_ok, pos, said=()):
        return SimpleNamespace(local_ok=local_ok, position=np.array(pos, float),
                               reasons=lambda least="WARNING": list(said))

    links = {"a": link(True, (1.02, 2.0, 0.01)),
             "b": link(False, (np.nan,) * 3, ["Preflight Fail: heading estimate not stable"]),
             "c": link(True, (1.0, 1.2, 0.0))}
    problems = dict(asyncio.run(f.check_fused(links, ["a", "b", "c"], wait=0.3)))
    assert set(problems) == {"b", "c"}, problems
    assert "no local position" in problems["b"] and "heading estimate not stable" in problems["b"]
    assert "0.80 m from its mocap pose" in problems["c"] and "mocap.axes" in problems["c"]
