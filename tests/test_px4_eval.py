"""The PX4 tier of the evaluation: `swarmcap eval --backend px4` flies its episodes on a
real PX4 SITL swarm (SIH) that a Dask worker owns. Skipped without `$PX4_DIR`.

1. Two episodes of the paper's scenario (swarmcap, the game target, seed 1) with one PX4
   instance killed under the first: the worker is counted failed (not the capture), its
   swarm stopped and started again, the episode flown again; both episodes flown end to
   end from the embedded evaluation's seeds and start positions, each with a recording
   that reads back, the evaluation's JSON, no PX4 left running.
2. Ctrl-C (SIGINT to the evaluation's process group) once the swarm flies: every PX4 it
   started stops.

PX4's ports are fixed: run alone, like tests/test_px4.py.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest_sitl import SWARMCAP, px4_dir, wait_for

pytestmark = pytest.mark.skipif(px4_dir() is None, reason="PX4_DIR names no PX4 SITL build")


def _eval(tmp: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*SWARMCAP, "eval", "--backend", "px4", "--px4-dir", os.environ["PX4_DIR"],
         "--px4-work", str(tmp / "work"), "--method", "swarmcap", "--seed", "1", "--json",
         *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)


def _swarms(tmp: Path) -> list[Path]:
    return sorted((tmp / "work").glob("swarmcap-eval-*"), key=lambda p: p.stat().st_mtime)


def _flying(swarm: Path) -> bool:
    log = swarm / "ground.log"
    return log.exists() and "offboard started" in log.read_text()


def _pids(tmp: Path) -> list[int]:
    return [int(x) for s in _swarms(tmp) if (s / "pids").exists()
            for x in (s / "pids").read_text().split()]


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_two_px4_episodes_end_to_end_with_a_worker_failed_under_one(tmp_path):
    from gcs.analysis.evaluate import episode_seed
    from gcs.log.reader import read_recording
    from mission.methods import variant_params
    from mission.sim import scenario

    killed: list[int] = []

    def kill_one_instance() -> None:  # c2's PX4, once the first swarm is in Offboard
        if wait_for(lambda: bool(_swarms(tmp_path)) and _flying(_swarms(tmp_path)[0]), 240):
            time.sleep(2.0)
            pid = int((_swarms(tmp_path)[0] / "pids").read_text().split()[1])
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    threading.Thread(target=kill_one_instance, daemon=True).start()
    p = _eval(tmp_path, "--episodes", "2", "--hold", "2", "--timeout", "30",
              "--recordings", str(tmp_path / "rec"))
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, err[-3000:]
    assert killed, "the first swarm never flew"
    res = json.loads(out)
    px4 = res["px4"]
    assert res["backend"] == "px4" and res["results"][0]["episodes"] == 2
    # the killed instance: a failed worker, its swarm stopped and a new one started
    assert px4["failed_workers"] >= 1
    assert "PX4 instance 1 exited" in px4["failures"][0] or "worker died" in px4["failures"][0]
    assert len(_swarms(tmp_path)) >= 2
    rows = px4["episodes"]["swarmcap n4"]
    assert [r["seed"] for r in rows] == [episode_seed(1, 0), episode_seed(1, 1)]
    params = variant_params("swarmcap", {}).sized_for(4)
    for r in rows:
        assert r["fail"] in ("", "timeout", "collision", "geofence")
        rec = read_recording(r["recording"])
        assert bool(rec.captured.any()) == r["success"]
        if r["success"]:
            assert rec.capture_time == pytest.approx(r["capture_time"], abs=0.05)
            assert r["capture_time"] < 30.0
        # flown from the embedded evaluation's start positions (settled within 0.35 m)
        pos0, tpos0 = scenario(r["seed"], 4, params)
        start = np.vstack([pos0, tpos0[None]])
        assert np.linalg.norm(rec.position[0] - start, axis=1).max() < 0.6
        assert r["reposition_s"] > 0 and r["wall_s"] > r["reposition_s"]
    assert res["methods"]["swarmcap"]["successes"] == sum(r["success"] for r in rows)
    assert wait_for(lambda: not any(_running(q) for q in _pids(tmp_path)), 20), \
        "PX4 instances left running"


def test_ctrl_c_stops_every_px4_the_evaluation_started(tmp_path):
    p = _eval(tmp_path, "--episodes", "20")
    try:
        assert wait_for(lambda: bool(_swarms(tmp_path)) and _flying(_swarms(tmp_path)[0]),
                        240), "the swarm never flew"
        pids = _pids(tmp_path)
        assert len(pids) == 5 and all(_running(q) for q in pids)
        os.killpg(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=90)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode != 0
    assert "interrupted" in err
    assert wait_for(lambda: not any(_running(q) for q in pids), 20), "PX4 left running"
