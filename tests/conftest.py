"""Shared fixtures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"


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
