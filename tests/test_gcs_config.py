"""The ground station's configuration: what is accepted, and refusals naming the field."""

from __future__ import annotations

import pytest

from gcs.config import ConfigError, load_config

GOOD = """
[[vehicle]]
name = "c1"
role = "capture"
url = "udpin://0.0.0.0:14540"
system_id = 1
origin = [-7.0, 0.0, 0.0]

[[vehicle]]
name = "t"
role = "target"
url = "udpin://0.0.0.0:14541"
system_id = 2

[flight]
takeoff_altitude = 2.5

[mission]
method = "paper"
[mission.pipeline]
v_e = 0.6
r_s = 0.2
[mission.arena]
lo = [-8.0, -8.0, 0.5]
hi = [8.0, 8.0, 5.0]
"""


def test_good_config(tmp_path):
    f = tmp_path / "swarm.toml"
    f.write_text(GOOD)
    cfg = load_config(f)
    assert [v.name for v in cfg.captures] == ["c1"] and cfg.target.name == "t"
    assert cfg.captures[0].origin == (-7.0, 0.0, 0.0)
    assert cfg.mission.method == "paper" and cfg.mission.pipeline.v_e == 0.6
    # The geofence is the mission's arena, one quantity in one place.
    assert cfg.geofence == ((-8.0, -8.0, 0.5), (8.0, 8.0, 5.0))
    assert cfg.mission.pipeline.r_s == 0.2 and cfg.flight.takeoff_altitude == 2.5


@pytest.mark.parametrize("change, words", [
    (('system_id = 2', 'system_id = 1'), "vehicle[1].system_id = 1: duplicate of vehicle[0]"),
    (('role = "target"', 'role = "capture"'), "exactly one vehicle must have role"),
    (('role = "target"', 'role = "chaser"'), "vehicle[1].role = 'chaser'"),
    (('url = "udpin://0.0.0.0:14541"', 'url = "14541"'), "vehicle[1].url = '14541'"),
    (('origin = [-7.0, 0.0, 0.0]', 'origin = [1, 2]'), "vehicle[0].origin"),
    (('takeoff_altitude = 2.5', 'takeoff_altitude = 500'), "flight.takeoff_altitude = 500"),
    (('takeoff_altitude = 2.5', 'altitude = 2'), "flight.altitude: unknown key"),
    # across fields: each one line naming the field and why
    (('takeoff_altitude = 2.5', 'takeoff_altitude = 50'),
     "flight.takeoff_altitude = 50.0: must be inside the held geofence, in [1.5, 4] m"),
    (('[flight]', '[mission.safety]\nfence_margin = 3.0\n[flight]'),
     "mission.safety.fence_margin = 3.0: must be < 2.25 m, half the arena's smallest side"),
    (('takeoff_altitude = 2.5', 'takeoff_altitude = 2.5\nwatchdog_timeout = 2.0'),
     "flight.watchdog_timeout = 2.0: must be < flight.link_timeout (1 s)"),
    (('origin = [-7.0, 0.0, 0.0]', 'origin = [-9.0, 0.0, 0.0]'),
     "vehicle[0].origin = (-9.0, 0.0, 0.0): must be inside the geofence"),
    (('[flight]', '[safety]'), "safety: moved: [safety] is now [flight]"),
    (('v_e = 0.6', 'v_e = 9.0'), "mission.pipeline.v_e = 9.0"),
    (('v_e = 0.6', 'wheel = 1'), "mission.pipeline.wheel: unknown key"),
])
def test_bad_config_is_refused_naming_the_field(tmp_path, change, words):
    f = tmp_path / "bad.toml"
    f.write_text(GOOD.replace(*change))
    with pytest.raises(ConfigError) as e:
        load_config(f)
    assert words in str(e.value) and "bad.toml" in str(e.value)


def test_fly_refuses_a_bad_config_in_one_line(tmp_path, capsys):
    from gcs.cli import main

    f = tmp_path / "bad.toml"
    f.write_text(GOOD.replace("system_id = 2", "system_id = 1"))
    assert main(["fly", str(f), "--headless"]) == 2
    err = capsys.readouterr().err.strip()
    assert "duplicate" in err and len(err.splitlines()) == 1


def test_origin_from_home_needs_the_world_reference(tmp_path):
    f = tmp_path / "home.toml"
    f.write_text(GOOD.replace("origin = [-7.0, 0.0, 0.0]", 'origin = "home"'))
    with pytest.raises(ConfigError, match=r"vehicle\[0\].origin = 'home': needs a \[world\]"):
        load_config(f)
    f.write_text(f.read_text() + "\n[world]\nlat = 47.4\nlon = 8.5\nalt = 488.0\n")
    cfg = load_config(f)
    assert cfg.captures[0].origin == "home" and cfg.world.as_tuple() == (47.4, 8.5, 488.0)
    f.write_text(f.read_text().replace("lat = 47.4", "lat = 147.4"))
    with pytest.raises(ConfigError, match="world.lat"):
        load_config(f)
