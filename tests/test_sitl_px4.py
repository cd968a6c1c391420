"""The PX4 SITL harness, against a stand-in `bin/px4` (PX4 cannot be built here): the
instances' folders, environment and arguments, the configuration it writes, and the
clean stop by process id."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time

from gcs.cli import main
from gcs.config import load_config
from sitl.px4 import px4_build, start_instances, stop_instances

FAKE_PX4 = """#!{python}
import json, os, signal, sys, time
keys = ("PX4_SYS_AUTOSTART", "PX4_SIM_MODEL", "PX4_SIMULATOR", "PX4_SIM_SPEED_FACTOR")
json.dump({{"argv": sys.argv[1:], "cwd": os.getcwd(),
           "env": {{k: os.environ.get(k) for k in keys}},
           "params": {{k[10:]: v for k, v in os.environ.items() if k.startswith("PX4_PARAM_")}}}},
          open("started.json", "w"))
signal.signal(signal.SIGINT, lambda *_: (open("stopped", "w").write("SIGINT"), sys.exit(0)))
print("Startup script returned successfully", flush=True)  # PX4's ready line
while True:
    time.sleep(0.05)
"""


def _fake_build(tmp_path):
    build = tmp_path / "PX4-Autopilot" / "build" / "px4_sitl_default"
    (build / "bin").mkdir(parents=True)
    (build / "etc" / "init.d-posix").mkdir(parents=True)
    px4 = build / "bin" / "px4"
    px4.write_text(FAKE_PX4.format(python=sys.executable))
    px4.chmod(px4.stat().st_mode | stat.S_IEXEC)
    client = build / "bin" / "px4-mavlink"  # the harness quiets links through it
    client.write_text(f"#!{sys.executable}\nimport sys\nsys.exit(0)\n")
    client.chmod(client.stat().st_mode | stat.S_IEXEC)
    return tmp_path / "PX4-Autopilot"


def _wait_for(paths, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not all(p.exists() for p in paths):
        assert time.monotonic() < deadline, f"not written: {paths}"
        time.sleep(0.05)


def test_instances_start_in_their_folders_and_stop_by_pid(tmp_path):
    build = px4_build(str(_fake_build(tmp_path)))
    work = tmp_path / "work"
    (work / "instance_1").mkdir(parents=True)
    (work / "instance_1" / "parameters.bson").write_text("old")
    procs = start_instances(build, 3, work, fresh=True, speed_factor=2.0)
    try:
        _wait_for([work / f"instance_{i}" / "started.json" for i in range(3)])
        assert not (work / "instance_1" / "parameters.bson").exists()  # --fresh cleared it
        for i in range(3):
            info = json.loads((work / f"instance_{i}" / "started.json").read_text())
            assert info["argv"] == ["-i", str(i), "-d", str(build / "etc")]
            assert info["cwd"] == str(work / f"instance_{i}")
            assert info["env"] == {"PX4_SYS_AUTOSTART": "10040", "PX4_SIM_MODEL": "sihsim_quadx",
                                   "PX4_SIMULATOR": "sihsim", "PX4_SIM_SPEED_FACTOR": "2"}
        pids = [int(x) for x in (work / "pids").read_text().split()]
        assert pids == [p.pid for p in procs]
        # each logs every setpoint PX4 got: its own etc, the build's entries linked in
        etc = work / "instance_0" / "etc"
        assert not etc.is_symlink() and (etc / "init.d-posix").resolve() == (
            build / "etc" / "init.d-posix").resolve()
        topics = (etc / "logging" / "logger_topics.txt").read_text()
        assert "\ntrajectory_setpoint 0 0\n" in topics and "vehicle_local_position 10 0" in topics
        assert not (build / "etc" / "logging").exists()  # the user's build is not written
    finally:
        stop_instances(procs)
    # PX4's default profile again: the instance's own etc goes (PX4 links the build's)
    start_instances(build, 1, work, review_logging=False)[0].kill()
    assert not (work / "instance_0" / "etc").exists()
    assert all(p.poll() is not None for p in procs)
    assert all((work / f"instance_{i}" / "stopped").read_text() == "SIGINT" for i in range(3))


def test_cli_writes_the_configuration_for_fly(tmp_path, capsys):
    px4_dir = _fake_build(tmp_path)
    cfg_path = tmp_path / "swarm.toml"
    rc = main(["px4", "--vehicles", "12", "--px4-dir", str(px4_dir), "--work",
               str(tmp_path / "w"), "--config-out", str(cfg_path), "--duration", "1"])
    assert rc == 0 and "all instances stopped" in capsys.readouterr().out
    cfg = load_config(cfg_path)
    assert [v.system_id for v in cfg.vehicles] == list(range(1, 13))
    assert cfg.vehicles[0].url.endswith(":14540") and cfg.vehicles[9].url.endswith(":14549")
    assert cfg.vehicles[11].url.endswith(":14549")  # instances >= 10 share the last port
    assert cfg.target.name == "target" and cfg.vehicles[3].origin == (6.0, 0.0, 0.0)


def test_missing_px4_says_what_to_do(tmp_path, capsys):
    env = {k: v for k, v in os.environ.items() if k != "PX4_DIR"}
    p = subprocess.run([sys.executable, "-m", "gcs.cli", "px4", "--vehicles", "3"], env=env,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "PX4_DIR is not set" in p.stderr and "swarmcap sitl" in p.stderr
    assert main(["px4", "--px4-dir", str(tmp_path / "nope")]) == 2
    assert "make px4_sitl_default" in capsys.readouterr().err


def test_indoor_instances_get_a_labs_parameters_and_the_configuration_its_mocap(tmp_path,
                                                                             capsys):
    px4_dir, work, cfg_path = _fake_build(tmp_path), tmp_path / "w", tmp_path / "lab.toml"
    rc = main(["px4", "--vehicles", "3", "--px4-dir", str(px4_dir), "--work", str(work),
               "--config-out", str(cfg_path), "--duration", "1", "--indoor",
               "--mocap-latency", "0.03", "--mocap-axes", "yup", "--mocap-rate", "200"])
    assert rc == 0 and "indoor: mocap at 200 Hz" in capsys.readouterr().out
    params = json.loads((work / "instance_2" / "started.json").read_text())["params"]
    assert params["SENS_EN_GPSSIM"] == "0" and params["EKF2_GPS_CTRL"] == "0"
    assert params["EKF2_EV_CTRL"] == "11" and params["EKF2_HGT_REF"] == "3"
    assert params["EKF2_EV_DELAY"] == "30" and params["EKF2_BARO_CTRL"] == "0"
    m = load_config(cfg_path).mocap
    assert (m.system, m.host, m.axes, m.rate, m.latency) == ("udp", "127.0.0.1:17900", "yup",
                                                             200.0, 0.03)
    # EKF2_EV_DELAY left at 0 while the mocap is late: the configuration declares 0
    assert main(["px4", "--vehicles", "3", "--px4-dir", str(px4_dir), "--work", str(work),
                 "--config-out", str(cfg_path), "--duration", "1", "--indoor",
                 "--mocap-latency", "0.05", "--ev-delay", "0"]) == 0
    assert load_config(cfg_path).mocap.latency == 0.0
    # outdoors again: the lab's parameters are PX4's to forget (the instance starts from
    # its airframe's), and no PX4_PARAM_ is set
    (work / "instance_0" / "parameters.bson").write_text("lab")
    assert main(["px4", "--vehicles", "3", "--px4-dir", str(px4_dir), "--work", str(work),
                 "--config-out", str(cfg_path), "--duration", "1"]) == 0
    assert not (work / "instance_0" / "parameters.bson").exists()
    assert json.loads((work / "instance_0" / "started.json").read_text())["params"] == {}
    assert load_config(cfg_path).mocap is None
    capsys.readouterr()
    assert main(["px4", "--vehicles", "3", "--px4-dir", str(px4_dir), "--work", str(work),
                 "--fault", "1:unseen@5-8", "--duration", "1"]) == 2
    assert "a mocap fault needs --indoor" in capsys.readouterr().err
