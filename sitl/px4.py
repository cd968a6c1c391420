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

import argparse
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from gcs.config import swarm_config_text, swarm_vehicles

AIRFRAME = "10040"  # 10040_sihsim_quadx
BASE_PORT = 14540
SHARED_FROM = 10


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


def offboard_port(i: int, base: int = BASE_PORT) -> int:
    return base + min(i, SHARED_FROM - 1)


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


def write_config(path: Path, n: int, spacing: float, host: str = "127.0.0.1") -> None:
    """The ground station's configuration: instance i offset i * spacing m east."""
    spawns = [(i * spacing, 0.0, 0.0) for i in range(n)]
    urls = [f"udpin://{host}:{offboard_port(i)}" for i in range(n)]
    path.write_text(swarm_config_text(swarm_vehicles(spawns, [i + 1 for i in range(n)], urls)))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicles", type=int, default=5, help="instances (the last: the target)")
    p.add_argument("--px4-dir", default=os.environ.get("PX4_DIR"),
                   help="PX4-Autopilot checkout (default: $PX4_DIR)")
    p.add_argument("--work", default="px4-sitl", help="folder of the instance_i folders")
    p.add_argument("--fresh", action="store_true", help="clear each instance's parameters/logs")
    p.add_argument("--spacing", type=float, default=2.0, help="m between places, east")
    p.add_argument("--speed-factor", type=float, default=None, help="PX4_SIM_SPEED_FACTOR")
    p.add_argument("--config-out", default="swarm.toml", help="configuration to write")
    p.add_argument("--duration", type=float, default=None, help="stop after this many s")


def main(args: argparse.Namespace) -> int:
    if not 2 <= args.vehicles <= 254:
        print(f"swarmcap px4: --vehicles {args.vehicles}: must be in 2..254", file=sys.stderr)
        return 2
    try:
        build = px4_build(args.px4_dir)
    except Px4NotFound as e:
        print(f"swarmcap px4: {e}", file=sys.stderr)
        return 2
    work = Path(args.work)
    procs = start_instances(build, args.vehicles, work, args.fresh, args.speed_factor)
    write_config(Path(args.config_out), args.vehicles, args.spacing)
    print(f"{args.vehicles} PX4 SITL instances in {work}/instance_*; configuration: "
          f"{args.config_out}; Ctrl-C stops them", flush=True)
    stop = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while not stop.wait(0.5):
            if deadline is not None and time.monotonic() >= deadline:
                break
            dead = [i for i, p in enumerate(procs) if p.poll() is not None]
            if dead:
                print(f"swarmcap px4: instance {dead[0]} exited (see "
                      f"{work}/instance_{dead[0]}/px4.log)", file=sys.stderr)
                break
    finally:
        signal.signal(signal.SIGINT, previous)
        stop_instances(procs)
    print("all instances stopped")
    return 0
