"""Shared fixtures, and the numba warm-up beside the first tests.

A fresh clone (CI) has no numba cache: the mission step compiles in ~70 s on a 2-core
machine and the simulator's episode loop in ~35 s, each once, in whichever test first
needs it, while the machine's other core idles. So the session starts a process of its
own that compiles both into the cache (`WARM`), runs first the modules that need neither
(`LIGHT`: measured, with an empty cache, to compile neither kernel; ~130 s here), and
has every other test wait for that process before it starts (once).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"
LIGHT = frozenset({
    "test_analysis_truth.py", "test_architecture.py", "test_assign.py", "test_capture.py",
    "test_config_reference.py", "test_evader.py", "test_game.py", "test_mocap_frames.py",
    "test_params.py", "test_pipeline.py", "test_safety_reference.py", "test_setpoints.py",
    "test_tracker.py", "test_tracking.py", "test_vehicle.py", "test_web_scene.py",
    "test_gcs_config.py", "test_timing.py", "test_sitl_px4.py", "test_sitl_autopilot.py",
    "test_episodes.py"})
WARM = """
from conftest_sitl import warm_up_numba
from mission.params import MissionParams
from mission.sim import SimOptions, run_episode
warm_up_numba(wait=False)
run_episode(MissionParams(), 2, 1, SimOptions(timeout=0.5))
"""
_warm: dict = {}


def pytest_sessionstart(session) -> None:
    if os.environ.get("SWARMCAP_NO_WARM"):
        return
    _warm["process"] = subprocess.Popen(
        [sys.executable, "-c", WARM], cwd=Path(__file__).parent, stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def pytest_collection_modifyitems(session, config, items) -> None:
    items.sort(key=lambda item: Path(str(item.fspath)).name not in LIGHT)  # stable


def wait_for_warm_up() -> None:
    """Until the session's numba warm-up process is done (at most 5 minutes)."""
    p = _warm.pop("process", None)
    if p is not None:
        try:
            p.wait(300)
        except subprocess.TimeoutExpired:
            p.kill()


def pytest_runtest_setup(item) -> None:
    if Path(str(item.fspath)).name not in LIGHT:
        wait_for_warm_up()


def pytest_sessionfinish(session) -> None:
    p = _warm.pop("process", None)
    if p is not None and p.poll() is None:
        p.kill()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def px4_csv() -> Path:
    """The recorded PX4 SITL velocity response (copy of shared/data)."""
    return DATA / "px4-sih-velocity-steps.csv"


def ring_positions(n: int, r: float, centre=(0.0, 0.0, 2.0), phase: float = 0.0):
    """n points evenly on a horizontal circle."""
    a = phase + 2 * np.pi * np.arange(n) / n
    c = np.asarray(centre, float)
    return np.stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a), np.full(n, c[2])], axis=1)


@pytest.fixture(scope="session")
def recorded_flight(tmp_path_factory) -> tuple[Path, dict]:
    """(path, summary) of one recorded flight: `gcs.cli.run.fly` with 3 capture UAVs and the
    target, simulated PX4 vehicles on free loopback ports, until the capture (about 7 s of
    mission; up to 25 s, for a loaded machine: a CI run once took over 14 s)."""
    import asyncio

    from conftest_sitl import free_udp_ports

    from gcs.cli.run import FlyOptions, fly, sim_layout
    from sitl.swarm import SimSwarm

    path = tmp_path_factory.mktemp("recording") / "flight.mcap"
    cfg, specs = sim_layout(3, ports=free_udp_ports(4))
    with SimSwarm(specs):
        summary = asyncio.run(fly(cfg, FlyOptions(duration=25.0, stop_on_capture=True,
                                                  record=path,
                                                  command="pytest"), log=None))
    return path, summary
