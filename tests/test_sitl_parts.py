"""The SITL building blocks: frames, PX4 modes, parameters, faults, specs and the CLI."""

from __future__ import annotations

import argparse
import math
import random

import numpy as np
import pytest
from conftest_sitl import free_udp_ports
from pymavlink.dialects.v20 import common as mav

from gcs.cli import sitl as cli
from mission.frames import GeoRef, enu_to_ned, euler_from_accel, ned_to_enu, quaternion_from_euler
from sitl.failsafe import DISARM, battery_action, data_link_loss_action, offboard_loss_action
from sitl.faults import Faults, LinkGate
from sitl.modes import Mode, base_mode, custom_mode
from sitl.params import INT32, ParamStore, decode_value, encode_value
from sitl.spec import VehicleSpec, px4_specs
from sitl.swarm import SimSwarm


def test_enu_ned_swap():
    assert enu_to_ned([1.0, 2.0, 3.0]).tolist() == [2.0, 1.0, -3.0]
    v = np.random.default_rng(0).normal(size=(5, 3))
    assert np.array_equal(ned_to_enu(enu_to_ned(v)), v)


def test_georef_round_trip_and_scale():
    g = GeoRef()
    lat, lon, alt = g.to_geodetic([100.0, 200.0, 10.0])
    assert alt == pytest.approx(498.0)
    assert g.to_enu(lat, lon, alt) == pytest.approx([100.0, 200.0, 10.0], abs=1e-6)
    assert (lat - g.lat_deg) * 111_000 == pytest.approx(200.0, rel=0.01)  # ~111 km/deg
    with pytest.raises(ValueError, match="lat_deg"):
        GeoRef(lat_deg=95.0)


def test_attitude_signs():
    roll, pitch, _ = euler_from_accel([2.0, 0.0, 0.0], 0.0)  # accelerate north, facing north
    assert pitch < 0 and abs(roll) < 1e-12  # nose down
    roll, pitch, _ = euler_from_accel([2.0, 0.0, 0.0], math.pi / 2)  # facing east
    assert roll < 0 and abs(pitch) < 1e-12  # north is to the left: roll left
    assert quaternion_from_euler(0.0, 0.0, 0.0) == pytest.approx((1.0, 0.0, 0.0, 0.0))


def test_px4_custom_modes():
    assert int(Mode.OFFBOARD) == 6 << 16
    assert int(Mode.HOLD) == 4 << 16 | 3 << 24
    assert Mode.from_main_sub(4, 5) is Mode.RTL
    assert Mode.from_main_sub(6, 3) is Mode.OFFBOARD  # sub mode ignored outside AUTO
    assert Mode.from_main_sub(4, 0) is Mode.MISSION
    with pytest.raises(ValueError):
        Mode.from_main_sub(4, 99)
    assert custom_mode(4, 6) == int(Mode.LAND)
    flags = base_mode(Mode.OFFBOARD, armed=True)
    assert flags & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and flags & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert not base_mode(Mode.HOLD, armed=False) & mav.MAV_MODE_FLAG_SAFETY_ARMED


def test_params_bytewise_and_validation():
    carried = encode_value(INT32, 3)
    assert decode_value(INT32, carried) == 3 and carried != 3.0  # bits, not the value
    store = ParamStore({"COM_OF_LOSS_T": 0.5})
    assert store["COM_OF_LOSS_T"] == 0.5 and store["COM_OBL_RC_ACT"] == 0
    name, value, ptype, count, index = store.wire("COM_OBL_RC_ACT")
    assert ptype == INT32 and count == len(store) and store.name_at(index) == "COM_OBL_RC_ACT"
    assert store.set_carried("COM_OBL_RC_ACT", encode_value(INT32, 4))
    assert store["COM_OBL_RC_ACT"] == 4
    assert not store.set_carried("NO_SUCH_PARAM", 1.0)
    with pytest.raises(ValueError, match="unknown parameter 'NOPE'"):
        ParamStore({"NOPE": 1})
    with pytest.raises(ValueError, match="COM_OBL_RC_ACT"):
        ParamStore({"COM_OBL_RC_ACT": 1.5})
    with pytest.raises(ValueError, match="COM_OF_LOSS_T"):
        store.set("COM_OF_LOSS_T", -1.0)


def test_failsafe_actions_from_params():
    p = ParamStore()
    assert offboard_loss_action(p) is Mode.RTL  # Position needs RC: NAV_RCL_ACT = Return
    assert offboard_loss_action(ParamStore({"COM_OBL_RC_ACT": 7})) == DISARM
    assert offboard_loss_action(ParamStore({"NAV_RCL_ACT": 0})) is Mode.LAND
    assert data_link_loss_action(p) is None
    assert data_link_loss_action(ParamStore({"NAV_DLL_ACT": 1})) is Mode.HOLD
    assert battery_action(2, p) is None and battery_action(3, p) is None  # warn only
    three = ParamStore({"COM_LOW_BAT_ACT": 3})
    assert (battery_action(2, three), battery_action(3, three)) == (Mode.RTL, Mode.LAND)


def test_faults_schedule_and_validation():
    f = Faults(cut_at=2.0, restore_at=5.0)
    assert [f.link_dead(t) for t in (1.9, 2.0, 4.9, 5.0)] == [False, True, True, False]
    assert Faults(cut=True).link_dead(0.0)
    assert Faults(cut_at=1.0).link_dead(1e9)
    for bad, match in (({"loss": 1.5}, "loss"), ({"latency": -0.1}, "latency"),
                       ({"restore_at": 1.0}, "needs cut_at"),
                       ({"cut_at": 3.0, "restore_at": 2.0}, "after"),
                       ({"mute": 1}, "mute"), ({"battery_drain": math.nan}, "battery_drain")):
        with pytest.raises(ValueError, match=match):
            Faults(**bad)


def test_link_gate_loss_and_latency():
    gate = LinkGate(seed=1)
    fates = [gate.admit(Faults(loss=0.3, latency=0.05), 0.0) for _ in range(4000)]
    lost = sum(f is None for f in fates) / len(fates)
    assert lost == pytest.approx(0.3, abs=0.03)
    assert {f for f in fates if f is not None} == {0.05}
    assert gate.admit(Faults(cut=True), 0.0) is None


def test_px4_port_layout():
    specs = px4_specs(12)
    assert [s.sysid for s in specs] == list(range(1, 13))
    assert [s.remote for s in specs] == [14540 + i for i in range(10)] + [14549, 14549]
    assert [s.local for s in specs] == [14580 + i for i in range(12)]
    assert specs[3].spawn == (6.0, 0.0, 0.0)
    s = VehicleSpec(instance=2, base_port=20000)
    assert (s.remote, s.local, s.sysid) == (20002, 20042, 3)


@pytest.mark.parametrize("kw, match", [
    ({"instance": -1}, "instance"), ({"spawn": (0, 0)}, "spawn"),
    ({"system_id": 0}, "system_id"), ({"remote_port": 70000}, "remote_port"),
    ({"host": "localhost"}, "host"), ({"physics_rate": 5}, "physics_rate"),
    ({"rates": {"NOPE": 1}}, "unknown message"), ({"params": {"X": 1}}, "unknown parameter"),
    ({"first_mode_ack": 2}, "first_mode_ack"),
])
def test_spec_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        VehicleSpec(**kw)


def test_swarm_refuses_duplicates():
    with pytest.raises(ValueError, match="duplicate system ids"):
        SimSwarm([VehicleSpec(instance=0), VehicleSpec(instance=1, system_id=1)])
    with pytest.raises(ValueError, match="at least one"):
        SimSwarm([])


def test_swarm_reports_a_taken_port():
    port = free_udp_ports(1)[0]
    with SimSwarm([VehicleSpec(local_port=port, remote_port=port)]):
        with pytest.raises(OSError):
            SimSwarm([VehicleSpec(local_port=port, remote_port=port)]).start()


def test_runtime_cut_and_restore():
    port = free_udp_ports(1)[0]
    with SimSwarm([VehicleSpec(local_port=0, remote_port=port)]) as swarm:
        v = swarm.vehicle(1)
        v.cut_link()
        assert v.faults.link_dead(swarm.elapsed())
        v.restore_link()
        assert not v.faults.link_dead(swarm.elapsed())
        v.set_faults(cut_at=0.0)  # a scheduled cut that is on now, and a manual one
        v.cut_link()
        v.restore_link()
        assert not v.faults.link_dead(swarm.elapsed())
        with pytest.raises(ValueError, match="loss"):
            v.set_faults(loss=2.0)
        with pytest.raises(KeyError, match="system id 9"):
            swarm.vehicle(9)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    return p


def test_cli_runs_and_stops(capsys):
    base = 15000 + random.Random().randrange(0, 40000, 100)
    args = _parser().parse_args(["--vehicles", "2", "--base-port", str(base), "--duration",
                                 "0.3", "--param", "COM_OF_LOSS_T=0.5"])
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert f"udpin://127.0.0.1:{base + 1}" in out and "stopped after" in out


def test_cli_bad_input(capsys):
    assert cli.main(_parser().parse_args(["--vehicles", "0"])) == 2
    assert cli.main(_parser().parse_args(["--param", "NOPE=1"])) == 2
    assert "unknown parameter" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _parser().parse_args(["--param", "COM_OF_LOSS_T"])


def test_messages_for_another_vehicle_on_a_shared_port_are_dropped_unparsed():
    from pymavlink.dialects.v20 import common as mav

    from sitl.sim_vehicle import _for_another

    m = mav.MAVLink(None, srcSystem=245, srcComponent=190)
    sp = mav.MAVLink_set_position_target_local_ned_message(
        1, 7, 1, 1, 0b0000111111000111, 0, 0, 0, 1.0, 2.0, 0.5, 0, 0, 0, 0, 0).pack(m)
    cmd = mav.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m)
    everyone = mav.MAVLink_command_long_message(0, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m)
    hb = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(m)
    assert _for_another(sp, 3) and _for_another(cmd, 3)
    assert not (_for_another(sp, 7) or _for_another(cmd, 7) or _for_another(everyone, 3)
                or _for_another(hb, 3) or _for_another(sp + cmd, 3))


def test_ekf_wander_reaches_the_simulated_vehicles_from_the_command_line():
    """`swarmcap sitl --ekf-wander` (and a spec's ekf_wander) gives every vehicle PX4
    SIH's wandering velocity estimate; without it the estimate is exact."""
    from gcs.cli import build_parser
    from gcs.cli.sitl import _specs
    from sitl.sim_vehicle import SimVehicle

    on = _specs(build_parser().parse_args(["sitl", "--vehicles", "2", "--ekf-wander"]))
    off = _specs(build_parser().parse_args(["sitl", "--vehicles", "2"]))
    assert all(s.ekf_wander for s in on) and not any(s.ekf_wander for s in off)
    from mission.frames import GeoRef

    g = GeoRef(47.0, 8.0, 400.0)
    assert np.any(SimVehicle(on[0], g, lambda: 0.0).autopilot.velocity_error != 0)
    assert not np.any(SimVehicle(off[0], g, lambda: 0.0).autopilot.velocity_error)
