"""The simulated mocap stream (sitl.mocap_sim.SimMocap) watching a running SimSwarm."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from conftest_sitl import free_udp_ports

from mission.frames import (
    mocap_to_enu,
    quat_enu_flu_to_ned_frd,
    quat_mocap_to_enu,
    yaw_from_quat_ned,
)
from sitl.mocap_sim import SimMocap
from sitl.spec import VehicleSpec
from sitl.swarm import SimSwarm


@pytest.fixture
def swarm():
    """Two idle vehicles: id 1 at (1, 2, 0) facing north-east (yaw 30 deg), id 2 at
    (-3, 0, 0); they send to a free port nobody listens on."""
    port = free_udp_ports(1)[0]
    specs = [VehicleSpec(instance=0, remote_port=port, local_port=0, spawn=(1.0, 2.0, 0.0),
                         yaw_deg=30.0),
             VehicleSpec(instance=1, remote_port=port, local_port=0, spawn=(-3.0, 0.0, 0.0))]
    with SimSwarm(specs) as s:
        time.sleep(0.05)
        yield s


def frames(mc: SimMocap, n: int) -> list[dict]:
    out = []
    for _ in range(n):
        mc.waitForNextFrame()
        out.append({name: (b.position.copy(), b.rotation.as_array(), mc.frame_time)
                    for name, b in mc.rigidBodies.items()})
    return out


def test_rate_and_interface(swarm):
    mc = SimMocap(swarm, {"a": 1, "b": 2}, rate=100.0, noise=0.0)
    mc.waitForNextFrame()
    t0, w0 = mc.frame_time, time.monotonic()
    n0 = mc.frame_number
    times = [f["a"][2] for f in frames(mc, 50)]
    wall = time.monotonic() - w0
    assert wall == pytest.approx(0.5, abs=0.08)  # it blocks for each frame
    assert np.allclose(np.diff([t0] + times), 0.01, atol=1e-9)  # one frame per period
    assert mc.frame_number == n0 + 50
    b = mc.rigidBodies["a"]
    assert b.name == "a" and b.position.shape == (3,)
    assert {"w", "x", "y", "z"} <= set(dir(b.rotation))
    assert np.allclose(b.position, [1.0, 2.0, 0.0]) and sorted(mc.rigidBodies) == ["a", "b"]
    time.sleep(0.1)  # a slow consumer gets the newest frame, not the backlog
    mc.waitForNextFrame()
    assert swarm.elapsed() - mc.frame_time < 0.012


def test_noise_statistics(swarm):
    mc = SimMocap(swarm, {"a": 1}, rate=500.0, noise=0.01, seed=3)
    mc.set_static("m", (0.5, -0.5, 1.0))
    pos = np.array([f["m"][0] for f in frames(mc, 400)])
    assert np.allclose(pos.mean(axis=0), [0.5, -0.5, 1.0], atol=0.002)
    assert np.allclose(pos.std(axis=0), 0.01, rtol=0.15)
    quiet = SimMocap(swarm, {"a": 1}, noise=0.0)
    quiet.waitForNextFrame()
    assert np.array_equal(quiet.rigidBodies["a"].position, [1.0, 2.0, 0.0])


def _drop_from(swarm, sysid: int, height: float) -> None:
    """Lift a disarmed vehicle to `height` and let it fall (motors off)."""
    ap = swarm.vehicle(sysid).autopilot

    def lift():
        ap.landed = False
        ap.model.pos[0, 2] = height
        ap.model.vel[0] = 0.0
    swarm.call(lift)


def test_latency(swarm):
    latency = 0.05
    mc = SimMocap(swarm, {"a": 1}, rate=100.0, noise=0.0, latency=latency)
    v = swarm.vehicle(1)
    _drop_from(swarm, 1, 50.0)
    time.sleep(0.5)  # falling at about 5 m/s
    for _ in range(5):
        mc.waitForNextFrame()
        z, t = mc.rigidBodies["a"].position[2], mc.frame_time
        time.sleep(0.03)  # the truth at the frame's time is recorded by now
        then, at_frame = v.truth_at(t - latency), v.truth_at(t)
        assert z == pytest.approx(then.position[2], abs=1e-6)
        speed = -0.5 * (then.velocity[2] + at_frame.velocity[2])  # mean over the latency
        assert speed > 3.0
        assert then.position[2] - at_frame.position[2] == pytest.approx(speed * latency,
                                                                        rel=0.05)
    assert mc.latency == latency


def test_yup_agrees_with_zup(swarm):
    zup = SimMocap(swarm, {"a": 1, "b": 2}, axes="zup", noise=0.0)
    yup = SimMocap(swarm, {"a": 1, "b": 2}, axes="yup", noise=0.0)
    zup.waitForNextFrame()
    yup.waitForNextFrame()
    for name in ("a", "b"):
        pz, py = zup.rigidBodies[name].position, yup.rigidBodies[name].position
        assert np.allclose(mocap_to_enu(py, "yup"), pz, atol=1e-9)
        qz = zup.rigidBodies[name].rotation.as_array()
        qy = quat_mocap_to_enu(yup.rigidBodies[name].rotation.as_array(), "yup")
        assert abs(abs(qz @ qy) - 1.0) < 1e-9
    # Motive: y up, so vehicle a at (1, 2, 0) ENU is at (1, 0, -2); its heading 30 deg.
    assert np.allclose(yup.rigidBodies["a"].position, [1.0, 0.0, -2.0], atol=1e-9)
    q = quat_enu_flu_to_ned_frd(zup.rigidBodies["a"].rotation.as_array())
    assert math.degrees(yaw_from_quat_ned(q)) == pytest.approx(30.0, abs=1e-6)


def test_occlusion_drop_and_jump(swarm):
    mc = SimMocap(swarm, {"a": 1, "b": 2}, rate=100.0, noise=0.0)
    mc.occlude("a", 0.1)
    seen = [("a" in f, "b" in f) for f in frames(mc, 20)]
    missing = [i for i, (a, _) in enumerate(seen) if not a]
    assert all(b for _, b in seen)
    assert 8 <= len(missing) <= 11 and missing == list(range(len(missing)))  # then back

    mc.jump("b", (0.0, 1.0, 0.0), frames=2)
    got = [f["b"][0] for f in frames(mc, 4)]
    assert np.allclose(got[0], [-3.0, 1.0, 0.0]) and np.allclose(got[1], [-3.0, 1.0, 0.0])
    assert np.allclose(got[2], [-3.0, 0.0, 0.0]) and np.allclose(got[3], [-3.0, 0.0, 0.0])

    lossy = SimMocap(swarm, {"a": 1}, rate=500.0, noise=0.0, drop=0.3, seed=1)
    present = np.mean(["a" in f for f in frames(lossy, 300)])
    assert present == pytest.approx(0.7, abs=0.08)
    with pytest.raises(KeyError):
        mc.occlude("nobody", 1.0)
    with pytest.raises(ValueError):
        SimMocap(swarm, {"a": 1}, axes="xup")
