"""`swarmcap px4`: N PX4 SITL instances, headless, with the SIH quadrotor (no Gazebo).

From a user's PX4-Autopilot build (`PX4_DIR`, built with `make px4_sitl_default`), each
instance i runs in its own working folder `instance_i` (PX4 keeps its parameters and logs
there; `--fresh` clears them) as

    PX4_SYS_AUTOSTART=10040 PX4_SIM_MODEL=sihsim_quadx PX4_SIMULATOR=sihsim \\
        build/px4_sitl_default/bin/px4 -i i -d build/px4_sitl_default/etc

It has system id i + 1 and sends to the offboard API port 14540 + i (instances 10 and up
all share 14549, told apart by system id). Every SIH instance starts at the same place;
since SIH vehicles cannot touch each other, each gets its own place as an offset in the
ground station's configuration this writes (`--config-out`, default swarm.toml): `swarmcap
fly swarm.toml` flies the swarm as it is. About 5 s from start to healthy; lockstep at
real time unless `--speed-factor` (PX4_SIM_SPEED_FACTOR) speeds it up, which compresses
every wall-clock timing on the ground too. All instances stop by their process ids on
Ctrl-C or after `--duration`.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

AIRFRAME = "10040"  # 10040_sihsim_quadx


class Px4NotFound(RuntimeError):
    pass


def px4_build(px4_dir: str | None) -> Path:
    """The build folder of a PX4-Autopilot checkout, or Px4NotFound saying what to do."""
    if not px4_dir:
        raise Px4NotFound("PX4_DIR is not set: point it (or --px4-dir) at a PX4-Autopilot "
                          "checkout built with `make px4_sitl_default`; without PX4, "
                          "`swarmcap sitl` runs simulated vehicles on the same ports")
    build = Path(px4_dir).expanduser() / "build" / "px4_sitl_default"
    binary = build / "bin" / "px4"
    if not binary.is_file() or not os.access(binary, os.X_OK):
        raise Px4NotFound(f"no PX4 SITL binary at {binary}: run `make px4_sitl_default` in "
                          f"{px4_dir} first (or use `swarmcap sitl` without PX4)")
    return build


def start_instances(build: Path, n: int, work: Path, fresh: bool = False,
                    speed_factor: float | None = None) -> list[subprocess.Popen]:
    """Start n instances, each in work/instance_i; returns their processes."""
    procs = []
    for i in range(n):
        folder = work / f"instance_{i}"
        if fresh and folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "PX4_SYS_AUTOSTART": AIRFRAME, "PX4_SIM_MODEL": "sihsim_quadx",
               "PX4_SIMULATOR": "sihsim"}
        if speed_factor:
            env["PX4_SIM_SPEED_FACTOR"] = f"{speed_factor:g}"
        log = open(folder / "px4.log", "ab")  # noqa: SIM115 (lives as long as the process)
        procs.append(subprocess.Popen(
            [str(build / "bin" / "px4"), "-i", str(i), "-d", str(build / "etc")], cwd=folder,
            env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            start_new_session=True))
    (work / "pids").write_text("".join(f"{p.pid}\n" for p in procs))
    return procs


def stop_instances(procs: list[subprocess.Popen], grace: float = 5.0) -> None:
    """SIGINT (PX4 shuts down cleanly), then SIGTERM, then SIGKILL, by process id."""
    for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
        alive = [p for p in procs if p.poll() is None]
        if not alive:
            return
        for p in alive:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and any(p.poll() is None for p in alive):
            time.sleep(0.05)
