"""The mocap of PX4 SITL (sitl.mocap_px4.Px4Mocap) and the ground station's UDP mocap source
(gcs.flight.mocap_io.UdpMocap): frames from SIH's truth with a mocap's flaws, over loopback,
read back into the world frame in both axis conventions."""

from __future__ import annotations

import math
import socket
import time
import tomllib

import numpy as np
import pytest

from gcs.config import ConfigError, from_dict
from gcs.flight.mocap import MocapFusion
from gcs.flight.mocap_io import MocapError, MocapTarget, UdpMocap
from mission.frames import mocap_to_enu, quat_from_yaw_enu, quat_mocap_to_enu
from sitl.mocap_px4 import Px4Mocap, parse_mocap_fault


class FakeTruth:
    """sitl.px4.Truth's side the mocap reads: each instance's pose, here a fixed one that
    moves north at 1 m/s from t0."""

    def __init__(self, n: int) -> None:
        self.t0 = time.monotonic()
        self.n = n
        self.polls = 0

    def poll(self) -> None:
        self.polls += 1

    def at(self, i: int, t: float):
        if t < self.t0 - 1.0:
            return None
        return (np.array([2.0 * i, t - self.t0, 1.5]), quat_from_yaw_enu(math.pi / 2))


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.parametrize("axes", ["zup", "yup"])
def test_frames_reach_the_ground_station_in_the_world_frame(axes):
    port = _free_port()
    source = UdpMocap(f"127.0.0.1:{port}")
    truth = FakeTruth(2)
    mocap = Px4Mocap(truth, {"c1": 0, "target": 1}, ("127.0.0.1", port), rate=100.0,
                     noise=0.0, axes=axes).start()
    try:
        source.waitForNextFrame()
        t_read = time.monotonic()
        bodies = source.rigidBodies
        assert set(bodies) == {"c1", "target"}
        b = bodies["target"]
        p = mocap_to_enu(b.position, axes)
        q = quat_mocap_to_enu([b.rotation.w, b.rotation.x, b.rotation.y, b.rotation.z], axes)
        assert p[0] == pytest.approx(2.0) and p[2] == pytest.approx(1.5)
        assert p[1] == pytest.approx(t_read - truth.t0, abs=0.05)  # north, as it moves
        assert np.allclose(np.abs(q), np.abs(quat_from_yaw_enu(math.pi / 2)), atol=1e-5)
        if axes == "yup":  # Motive's: up is y, north is -z (moving north: z falls)
            assert b.position[1] == pytest.approx(1.5) and b.position[2] == pytest.approx(-p[1])
        first = source.frame_number
        source.waitForNextFrame()
        assert source.frame_number > first
    finally:
        mocap.stop()
        source.close()
    assert truth.polls > 0


def test_latency_shows_an_older_pose_and_unseen_hides_a_body():
    truth = FakeTruth(2)
    mocap = Px4Mocap(truth, {"c1": 0, "target": 1}, ("127.0.0.1", 9), noise=0.0,
                     latency=0.05)
    now = time.monotonic()
    f = mocap.frame(now)
    assert f["bodies"]["c1"][1] == pytest.approx(now - 0.05 - truth.t0, abs=1e-4)
    mocap.add(parse_mocap_fault("2:unseen@0-100"))
    assert set(mocap.frame(now)["bodies"]) == {"c1"}
    with pytest.raises(ValueError, match="no body on system id 7"):
        mocap.add(parse_mocap_fault("7:unseen@0-1"))
    with pytest.raises(ValueError, match="KIND must be one of unseen"):
        parse_mocap_fault("1:cut@0-1")
    dropping = Px4Mocap(truth, {"c1": 0}, ("127.0.0.1", 9), drop=1.0)
    assert dropping.frame(now)["bodies"] == {}
    with pytest.raises(ValueError, match="latency"):
        Px4Mocap(truth, {"c1": 0}, ("127.0.0.1", 9), latency=2.0)


def test_no_frames_or_bad_datagrams_are_errors_that_name_the_port():
    port = _free_port()
    source = UdpMocap(f"127.0.0.1:{port}", timeout=0.2)
    try:
        with pytest.raises(MocapError, match=f"no frame on udp 127.0.0.1:{port}"):
            source.waitForNextFrame()
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.sendto(b"not json", ("127.0.0.1", port))
        with pytest.raises(MocapError, match="not a mocap frame"):
            source.waitForNextFrame()
        s.close()
        with pytest.raises(MocapError, match="cannot listen"):
            UdpMocap(f"127.0.0.1:{port}")  # taken
    finally:
        source.close()


CFG = """
[[vehicle]]
name = "c1"
role = "capture"
url = "udpin://127.0.0.1:14540"
system_id = 1
[[vehicle]]
name = "target"
role = "target"
url = "udpin://127.0.0.1:14541"
system_id = 2
[mocap]
system = "udp"
host = "{host}"
"""


def load_config_text(text: str):
    return from_dict(tomllib.loads(text))


def test_udp_host_must_be_host_and_port():
    assert load_config_text(CFG.format(host="127.0.0.1:17900")).mocap.system == "udp"
    with pytest.raises(ConfigError, match="mocap.host.*HOST:PORT"):
        load_config_text(CFG.format(host="127.0.0.1"))
    with pytest.raises(ConfigError, match="target_hold.*at least mocap.lost"):
        load_config_text(CFG.format(host="127.0.0.1:1") + "target_hold = 0.1\n")


def test_a_lost_target_holds_the_mission_then_is_gone_after_target_hold():
    cfg = load_config_text(CFG.format(host="127.0.0.1:1") + "target_hold = 2.0\n")
    now = [100.0]
    fusion = MocapFusion.from_config(cfg, source=None, clock=lambda: now[0])

    class Body:
        def __init__(self, p):
            self.position = np.array(p, float)
            self.rotation = type("R", (), {"w": 1.0, "x": 0.0, "y": 0.0, "z": 0.0})()

    for k in range(20):
        now[0] = 100.0 + 0.01 * k
        fusion.process(now[0], {"target": Body([1.0, 2.0, 1.0])})
    target = MocapTarget(fusion)
    _, _, known = target.estimate(now[0])
    assert known and target.age(now[0]) == 0.0
    later = now[0] + 1.0  # lost (0.5 s), within target_hold: known, but as old as unseen
    _, v, known = target.estimate(later)
    assert known and target.age(later) == pytest.approx(1.0) and not v.any()
    assert not target.estimate(now[0] + 2.5)[2]  # past target_hold: gone


def test_the_stand_in_serves_the_same_mocap_with_swarmcap_sitl_indoor(tmp_path):
    """`swarmcap sitl --indoor`: our simulated vehicles as a lab's, their truth streamed as
    `swarmcap px4 --indoor` streams SIH's, the same [mocap] table written, a body hidden."""
    import subprocess
    import sys

    from conftest_sitl import free_base_port

    from gcs.config import load_config

    port, cfg = _free_port(), tmp_path / "lab.toml"
    source = UdpMocap(f"127.0.0.1:{port}", timeout=20.0)  # (numba's first compile)
    run = subprocess.Popen([
        sys.executable, "-m", "gcs.cli", "sitl", "--vehicles", "3", "--base-port",
        str(free_base_port(3)), "--indoor", "--mocap-port", str(port), "--mocap-axes", "yup",
        "--mocap-latency", "0.01", "--fault", "2:unseen@0-100", "--config-out", str(cfg),
        "--duration", "4"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        seen: set[str] = set()
        for _ in range(50):
            source.waitForNextFrame()
            seen |= set(source.rigidBodies)
        assert seen == {"c1", "target"}  # c2 hidden
        up = mocap_to_enu(source.rigidBodies["target"].position, "yup")
        assert up[0] == pytest.approx(4.0, abs=0.05) and abs(up[2]) < 0.05  # spawn, floor
    finally:
        out, _ = run.communicate(timeout=60)
        source.close()
    assert run.returncode == 0, out
    m = load_config(cfg).mocap
    assert (m.system, m.host, m.axes, m.latency) == ("udp", f"127.0.0.1:{port}", "yup", 0.01)
