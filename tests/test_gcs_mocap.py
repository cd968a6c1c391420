"""The mocap path end to end: simulated mocap (sitl.mocap_sim: noise, latency, dropouts)
through gcs.flight.mocap and MAVSDK's mocap plugin to simulated vehicles that fly on vision.

One flight carries the long checks: 3 capture UAVs on vision capture a target nobody
links to (an "adversary" ground station flies it in a circle; we only see it in the
mocap), the target filter tracks it, an outlier jump is rejected, then one capture UAV's
body is occluded: it is landed and the mission goes on without it. Shorter tests:
pre-flight with and without mocap, EKF2 mismatches and --set-params, and
`swarmcap sim --mocap` from the CLI.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import subprocess
import sys
import time

import numpy as np
from conftest_sitl import Watch, free_base_port, free_udp_ports, ground_station
from mavsdk.asyncio.plugins.offboard import VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode

from gcs.cli.run import SIM_MOCAP, sim_layout
from gcs.flight.lifecycle import Flight
from gcs.flight.link import close_all, connect_isolated
from gcs.flight.mocap import MocapFusion
from gcs.flight.mocap_health import watch
from gcs.flight.mocap_io import ObservedTarget
from mission.capture import LOST
from mission.frames import quat_enu_flu_to_ned_frd
from sitl.mocap_sim import SimMocap
from sitl.swarm import SimSwarm


def _mocap_flight(cfg, links, source, set_params=False, target=None):
    """What `swarmcap sim/fly` does with [mocap]: the fusion started and feeding every
    vehicle we fly, a Flight (with a Watch) whose target, health and pre-flight come from
    it: (fusion, health, flight, watch)."""
    fusion = MocapFusion.from_config(cfg, source).attach_links(cfg, links).start()
    flight = Flight(cfg, links, log=None, target=target and target(fusion))
    flight.set_params = set_params
    w = Watch()
    flight.observe(w)
    health = watch(flight, fusion, set_params)
    return fusion, health, flight, w


def _observed_layout(pursuers: int, lost_action: str = "land"):
    """sim_layout with mocap, the target only observed (no link from the ground station);
    the target vehicle keeps GPS (it is not ours), flown by an adversary on its port."""
    ports = free_udp_ports(pursuers + 1)
    mocap = dataclasses.replace(SIM_MOCAP, lost_action=lost_action)
    cfg, specs = sim_layout(pursuers, ports=ports, mocap=mocap)
    t = cfg.vehicles[-1]
    target = dataclasses.replace(t, url=None, system_id=None, target_mode="observe")
    cfg = dataclasses.replace(cfg, vehicles=cfg.vehicles[:-1] + (target,))
    specs[-1] = dataclasses.replace(specs[-1], params={})
    # EKF2_EV_DELAY: the mocap's 5 ms and about 5 ms of ours (the frame's forwarding, which
    # in this one process shares the GIL with the vehicles' simulation); pre-flight checks
    # it against the delay it measures
    delay = 1000 * (mocap.latency + 0.005)
    specs[:-1] = [dataclasses.replace(s, params={**s.params, "EKF2_EV_DELAY": delay})
                  for s in specs[:-1]]
    return cfg, specs, ports[-1]


async def _adversary(port: int, sysid: int, ready: asyncio.Event, stop: asyncio.Event):
    """Someone else's ground station: arm the target, climb to 3 m and fly a 2 m circle at
    0.8 m/s (world centre (4, 0); it starts at (6, 0)), all in offboard velocity."""
    async with ground_station([port], [sysid]) as links:
        link = links[sysid]
        deadline = time.monotonic() + 40
        while not (await link.telemetry.health()).is_armable:
            assert time.monotonic() < deadline, "adversary: not armable"
            await asyncio.sleep(0.2)
        for i in range(10):
            try:
                await link.action.arm()
                break
            except Exception:  # noqa: BLE001 (MAVSDK's ActionError: refused, retry)
                assert i < 9, "adversary: arming refused"
                await asyncio.sleep(0.3)
        for _ in range(5):
            await link.offboard.set_velocity_ned(VelocityNedYaw(0, 0, -1.0, 0))
        await link.offboard.start()
        t0, w, r = None, 0.4, 2.0
        while not stop.is_set():
            down = (await link.telemetry.position_velocity_ned()).position.down_m
            vd = max(-1.0, min(1.0, 1.5 * (-3.0 - down))) if math.isfinite(down) else -1.0
            if t0 is None and down < -2.7:
                t0 = time.monotonic()
                ready.set()
            a = 0.0 if t0 is None else w * (time.monotonic() - t0)
            ve, vn = (-w * r * math.sin(a), w * r * math.cos(a)) if t0 else (0.0, 0.0)
            await link.offboard.set_velocity_ned(VelocityNedYaw(vn, ve, vd, 0.0))
            await asyncio.sleep(0.05)
        await link.action.land()


def test_capture_of_an_observed_target_on_vision_and_a_lost_body_landed():
    cfg, specs, adv_port = _observed_layout(3)
    cfg = dataclasses.replace(cfg, mocap=dataclasses.replace(cfg.mocap, blind_disarm=4.0))
    tgt_id = specs[-1].sysid

    async def go(swarm, mc):
        ready, stop = asyncio.Event(), asyncio.Event()
        adversary = asyncio.create_task(_adversary(adv_port, tgt_id, ready, stop))
        instances, links = await connect_isolated(cfg)  # the linked vehicles only
        fusion, health, flight, w = _mocap_flight(
            cfg, links, mc, target=lambda fu: ObservedTarget(fu, cfg.target))
        try:
            assert "target" not in links and flight.target.name == "target"
            assert flight.flown_names() == ["c1", "c2", "c3"]  # the target is not ours
            assert await flight.preflight(20.0) == []
            await asyncio.wait_for(ready.wait(), 45)
            await flight.arm()
            await flight.takeoff()
            await flight.start_offboard()
            errs = []

            async def truth():  # the filter against the truth at the same instant
                while True:
                    await asyncio.sleep(0.1)
                    now = time.monotonic()
                    est = fusion.target_estimate(now)
                    tr = swarm.vehicle(tgt_id).truth_at(now - swarm._t0)
                    errs.append((np.linalg.norm(est[0] - tr.position),
                                 np.linalg.norm(est[1] - tr.velocity)))

            checker = asyncio.create_task(truth())
            # 1. Capture (SPEC.md's success) of the observed, moving target within 60 s.
            await flight.fly(90.0, stop_on_capture=True)
            checker.cancel()
            assert flight.metrics.captured, flight.summary()
            assert w.last.out.captured and w.last.target_known
            e = np.array(errs)
            assert np.sqrt(np.mean(e[:, 0] ** 2)) < 0.03, e[:, 0].max()
            # Velocity: typically RMS 0.13, p90 0.17 m/s; under the full suite's load a
            # late frame thread makes spikes (one run: RMS 0.34, max 1.6): the median
            # judges the filter, the RMS only a gross failure.
            assert np.median(e[:, 1]) < 0.15, np.percentile(e[:, 1], [50, 90, 100])
            assert np.sqrt(np.mean(e[:, 1] ** 2)) < 0.5, e[:, 1].max()
            s = {**flight.summary(), **fusion.summary()}
            # every vehicle was forwarded its poses (how fast is the benchmarks' to say:
            # benchmarks/bench_gcs.py; no test bounds a rate)
            assert set(s["mocap_sent_per_vehicle"]) == {"c1", "c2", "c3"}
            assert min(s["mocap_sent_per_vehicle"].values()) > 0
            assert np.isfinite(s["mocap_latency_p50_ms"])
            for v in links.values():  # each vehicle got its own poses, and only those
                sim = swarm.vehicle(v.cfg.system_id)
                assert sim.vision_samples <= fusion.tracks[v.name].sent + 5  # (in flight)
                assert sim.vision_samples > 0.95 * fusion.tracks[v.name].sent
                # (moving at ~1 m/s: 0.3 m is 0.3 s of telemetry age on a busy machine)
                assert np.linalg.norm(v.position - sim.truth().position) < 0.3
            # 2. c2's body jumps 0.5 m for 3 frames: rejected, PX4 never sees it.
            mc.jump("c2", (0.5, 0.0, 0.0), frames=3)
            await flight.fly(1.0)
            # 3 jumped frames; a frame or two more when frames bunch on a busy machine
            assert 1 <= fusion.tracks["c2"].outliers <= 6
            assert any("mocap: c2:" in t and "rejected" in t for t in w.texts())
            assert w.last.active.all()
            c2 = swarm.vehicle(links["c2"].cfg.system_id)
            assert np.linalg.norm(links["c2"].position - c2.truth().position) < 0.3
            # 3. c1's body lost for good: lost after 0.5 s, landed, out of the mission; on
            # the floor PX4 stays armed without a position (as SIH's PX4): after
            # mocap.blind_disarm its motors are stopped.
            mc.occlude("c1", 600.0)
            await flight.fly(4.0)
            texts = w.texts()
            assert any("mocap: c1 stale" in t for t in texts), texts
            assert any(t.startswith("mocap: c1 lost (") and
                       t.endswith(": land c1, out of the mission") for t in texts), texts
            assert any("c1 left the mission (mocap lost); re-assigning" in t
                       for t in texts), texts
            assert flight.faulted == {"c1": "mocap lost"} and not w.last.active[0]
            assert w.last.out.phase[0] == LOST
            assert links["c1"].flight_mode == FlightMode.LAND, {
                n: v.flight_mode_name() for n, v in links.items()}
            assert w.last.active[1:].all()
            c1 = swarm.vehicle(links["c1"].cfg.system_id)
            for _ in range(10):
                if not links["c1"].armed:
                    break
                await flight.fly(1.0)
            assert not links["c1"].armed and c1.truth().position[2] < 0.1
            assert any(t.startswith("mocap: c1 landed blind and PX4 is still armed")
                       for t in w.texts()), w.texts()[-10:]
            # 4. Land all: every vehicle we fly ends on the ground, disarmed.
            await flight.land_all()
            await flight.safe_ending()
            assert {o.name: o.state for o in flight.outcomes} == {
                "c1": "landed", "c2": "landed", "c3": "landed"}, flight.outcomes
            assert not any(v.armed for v in links.values())
        finally:
            stop.set()
            flight.close()
            health.stop()
            fusion.stop()
            try:
                await asyncio.wait_for(adversary, 20)
            finally:
                await close_all(instances, links)

    with SimSwarm(specs) as swarm:
        mc = SimMocap(swarm, {v.rigid_body: s.sysid for v, s in zip(cfg.vehicles, specs,
                                                                      strict=True)},
                      noise=0.001, latency=0.005, drop=0.02, seed=1)
        asyncio.run(go(swarm, mc))


def test_preflight_needs_the_mocap_and_set_params_fixes_ekf2():
    """Vehicles booted for GPS and a mocap that sees nothing: pre-flight lists EKF2's
    mismatches and the unseen bodies. With the mocap live and --set-params the
    parameters are written, vision becomes the vehicles' position source and pre-flight
    passes; when the mocap stops, it fails again (vision lost: not armable). Here the mocap
    is OptiTrack-like (y up) and the poses go as ODOMETRY (elsewhere z up and
    VISION_POSITION_ESTIMATE)."""
    mocap = dataclasses.replace(SIM_MOCAP, message="odometry", axes="yup")
    cfg, specs = sim_layout(1, ports=free_udp_ports(2), mocap=mocap, vision_params=False)

    async def go(swarm):
        instances, links = await connect_isolated(cfg)
        quiet = SimMocap(swarm, {"c1": 1, "target": 2}, drop=1.0)  # sees nothing
        fusion, health, flight, _ = _mocap_flight(cfg, links, quiet)
        flights = [(fusion, health, flight)]
        try:
            problems = await flight.preflight(timeout=1.0)
            text = "\n".join(f"{n} {p}" for n, p in problems)
            for name in ("c1", "target"):
                for param in ("EKF2_EV_CTRL = 0", "EKF2_HGT_REF = 1", "EKF2_GPS_CTRL = 7"):
                    assert f"{name} {param}, a mocap flight needs" in text, text
                assert f"{name} mocap body '{name}' never seen" in text
            assert "COM_OBL_RC_ACT" not in text  # sim_layout boots them with safe failsafes
            flight.close()
            health.stop()
            fusion.stop()
            live = SimMocap(swarm, {"c1": 1, "target": 2}, noise=0.001, latency=0.005,
                            axes="yup")
            fusion, health, flight, _ = _mocap_flight(cfg, links, live, set_params=True)
            flights.append((fusion, health, flight))
            assert await flight.preflight(timeout=10) == []
            p = swarm.vehicle(1).params
            assert (p["EKF2_GPS_CTRL"], p["EKF2_EV_CTRL"], p["EKF2_HGT_REF"]) == (0, 11, 3)
            assert 2.0 < p["EKF2_EV_DELAY"] < 15.0  # the mocap's 5 ms and ours
            wrote = [e.text for e in flight.events if "--set-params" in e.text]
            assert "--set-params: c1 EKF2_GPS_CTRL 7 -> 0" in wrote, wrote
            assert len(wrote) == 8  # 4 parameters on each of c1 and target (failsafes safe)
            assert swarm.vehicle(1).vision_samples > 20 and swarm.vehicle(1).vision_ignored == 0
            for v in links.values():  # PX4 believes what the mocap says, converted right
                truth = swarm.vehicle(v.cfg.system_id).truth()
                assert np.linalg.norm(v.position - truth.position) < 0.02
                assert np.allclose(v.attitude, quat_enu_flu_to_ned_frd(truth.quaternion),
                                   atol=0.01)
            fusion.stop()

            def c1_not_armable(problems) -> bool:
                return any(n == "c1" and p.startswith("not armable") for n, p in problems)

            for _ in range(40):  # health comes at PX4's 1 Hz or so
                await asyncio.sleep(0.1)
                if c1_not_armable(flight.problems()):
                    break
            problems = await flight.preflight(timeout=0.5)
            assert c1_not_armable(problems), problems
            assert any(n == "c1" and "mocap body 'c1' unseen" in p for n, p in problems)
        finally:
            for fu, he, fl in flights:
                fl.close()
                he.stop()
                fu.stop()
            await close_all(instances, links)

    with SimSwarm(specs) as swarm:
        asyncio.run(go(swarm))


def test_cli_sim_mocap_flies_on_the_simulated_mocap():
    out = subprocess.run([sys.executable, "-m", "gcs.cli", "sim", "--mocap", "--pursuers",
                          "2", "--headless", "--duration", "3", "--json", "--no-record",
                          "--base-port", str(free_base_port(3))],
                         capture_output=True, text=True, timeout=120)
    try:
        s = json.loads(out.stdout)
    except json.JSONDecodeError:
        s = {}
    assert out.returncode == 0, (out.stderr[-3000:], s.get("failure"), s.get("outcomes"))
    # every body forwarded and fresh to the end (a frame rate too low for the health
    # limits would show here as stale or lost; the rate itself is a benchmark's figure)
    assert set(s["mocap_sent_per_vehicle"]) == {"c1", "c2", "target"}
    assert min(s["mocap_sent_per_vehicle"].values()) > 0
    assert s["mocap_state"] == {"c1": "ok", "c2": "ok", "target": "ok"}
    # every vehicle flew and is down, disarmed (exit code 0 says the same)
    assert s["started"] and s["failure"] is None
    assert [(o["name"], o["state"]) for o in s["outcomes"]] == [
        ("c1", "landed"), ("c2", "landed"), ("target", "landed")], s["outcomes"]
