"""EKF2's vision parameters (gcs.flight.ekf): the rules, and the check and fix over MAVLink on
simulated vehicles (PX4's parameter protocol through MAVSDK's param plugin)."""

from __future__ import annotations

import asyncio
import dataclasses

import numpy as np
import pytest
from conftest_sitl import free_udp_ports

from gcs.cli.run import sim_layout
from gcs.config import MocapConfig
from gcs.flight.ekf import EV_HPOS, EV_VEL, EV_VPOS, EV_YAW, mocap_rules
from gcs.flight.link import close_all, connect
from gcs.flight.px4params import ParamRule, check_vehicles
from sitl.swarm import SimSwarm


def test_rules_follow_the_config():
    rules = {r.name: r for r in mocap_rules(MocapConfig(system="sim", latency=0.02), 0.001)}
    ev = rules["EKF2_EV_CTRL"]
    assert ev.want == EV_HPOS | EV_VPOS | EV_YAW and ev.check == "bits"
    assert ev.ok(EV_HPOS | EV_VPOS | EV_YAW | EV_VEL) and not ev.ok(EV_HPOS | EV_VPOS)
    assert ev.fixed(EV_VEL) == EV_HPOS | EV_VPOS | EV_YAW | EV_VEL  # other bits kept
    assert rules["EKF2_HGT_REF"].want == 3 and rules["EKF2_GPS_CTRL"].want == 0
    d = rules["EKF2_EV_DELAY"]
    assert d.want == 21.0 and d.ok(15.0) and not d.ok(40.0)
    no_yaw = {r.name: r for r in mocap_rules(MocapConfig(system="sim", yaw=False))}
    assert no_yaw["EKF2_EV_CTRL"].want == EV_HPOS | EV_VPOS
    assert no_yaw["EKF2_EV_DELAY"].tolerance == 5.0


def test_mismatches_reported_then_fixed_on_simulated_vehicles():
    ports = free_udp_ports(2)
    cfg, specs = sim_layout(1, ports=ports)
    # c1 as it boots (GPS, baro height, no vision); the target already set for vision.
    vision = {"EKF2_GPS_CTRL": 0, "EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3, "EKF2_EV_DELAY": 20.0}
    specs[1] = dataclasses.replace(specs[1], params={**specs[1].params, **vision})
    rules = mocap_rules(MocapConfig(system="sim", latency=0.02))

    async def go():
        instances, links = await connect(cfg)
        try:
            found = await check_vehicles(links, rules)
            assert {m.vehicle for m in found} == {"c1"}
            assert {m.rule.name: m.value for m in found} == {
                "EKF2_EV_CTRL": 0, "EKF2_HGT_REF": 1, "EKF2_GPS_CTRL": 7, "EKF2_EV_DELAY": 0}
            text = {m.rule.name: m.text() for m in found}
            assert text["EKF2_HGT_REF"] == ("EKF2_HGT_REF = 1, a mocap flight needs 3 "
                                            "(height from vision)")
            assert "EKF2_EV_DELAY = 0, a mocap flight needs 20 +- 10" in text["EKF2_EV_DELAY"]
            assert await check_vehicles(links, rules, write=True) == []
            assert await check_vehicles(links, rules) == []
            bad = [ParamRule("EKF2_NO_SUCH", "int", "equal", 1)]
            (m,) = await check_vehicles(links, bad, names={"c1"})
            assert m.value is None and "cannot read" in m.text()
        finally:
            await close_all(instances, links)

    with SimSwarm(specs) as swarm:
        asyncio.run(go())
        p = swarm.vehicle(specs[0].sysid).params
        assert (p["EKF2_GPS_CTRL"], p["EKF2_EV_CTRL"], p["EKF2_HGT_REF"]) == (0, 11, 3)
        assert p["EKF2_EV_DELAY"] == pytest.approx(20.0)


def test_a_float_parameter_is_judged_as_px4_stores_it_float32():
    """--set-params wrote 81.2 m, PX4 (float32) read it back as 81.19999695: pre-flight
    refused its own write and a 16 + 1 sim never took off."""
    for check in ("min", "max", "equal"):
        rule = ParamRule("GF_MAX_HOR_DIST", "float", check, 81.2)
        assert rule.ok(float(np.float32(81.2))), check
    assert not ParamRule("GF_MAX_HOR_DIST", "float", "min", 81.2).ok(81.1)
    assert not ParamRule("GF_MAX_HOR_DIST", "float", "max", 81.2).ok(81.3)
