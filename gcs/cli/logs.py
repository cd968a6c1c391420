"""`swarmcap logs CONFIG [--out DIR] [--last N]`: each vehicle's newest PX4 logs (ULog)
downloaded over MAVLink after landing (MAVSDK's LogFiles plugin: PX4's log list, then the
file), into DIR/<name>/, for `swarmcap report FLIGHT.mcap --ulog DIR`.

Only from a disarmed vehicle: a download shares the link a flight needs, so an armed one
is refused. A vehicle not found, refused or whose download fails is named in one line
and the others are still downloaded (exit status 2 if any was missed). Never sends a
command: it reads the log list and files PX4 offers.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
from pathlib import Path

__all__ = ["add_logs_arguments", "main_logs"]


def add_logs_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="the swarm's configuration (what swarmcap fly flew)")
    p.add_argument("--out", default="logs", metavar="DIR",
                   help="where to write them: DIR/<vehicle>/<PX4's date>.ulg (default logs)")
    p.add_argument("--last", type=int, default=1, metavar="N",
                   help="the newest N logs of each vehicle (default 1: the last flight's)")
    p.add_argument("--vehicles", nargs="+", metavar="NAME", default=None,
                   help="only these vehicles (default: every vehicle with a link)")
    p.add_argument("--timeout", type=float, default=15.0,
                   help="s to find the vehicles (default 15)")


def _safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "-" for c in text).strip("-") or "log"


async def _download(link, out: Path, last: int, say) -> list[Path]:
    """The newest `last` logs of one vehicle into out/; [] after saying why not."""
    from mavsdk.plugins.log_files import LogFiles, LogFilesError, LogFilesResult
    from tqdm import tqdm

    if link.armed:
        say(f"{link.name}: armed: not downloading while it may fly (land and disarm first)")
        return []
    plugin = LogFiles(link.system)
    loop = asyncio.get_running_loop()
    try:
        entries = await loop.run_in_executor(None, plugin.get_entries)
    except LogFilesError as e:
        say(f"{link.name}: PX4 gave no log list ({e})")
        return []
    if not entries:
        say(f"{link.name}: PX4 has no log")
        return []
    got = []
    out.mkdir(parents=True, exist_ok=True)
    # newest last: by the date PX4 gives (its ids need not follow the time)
    for entry in sorted(entries, key=lambda e: (e.date, e.id))[-last:]:
        path = out / f"{_safe(entry.date)}.ulg"
        done: asyncio.Future = loop.create_future()
        bar = tqdm(total=entry.size_bytes, unit="B", unit_scale=True, file=sys.stderr,
                   desc=f"{link.name} log {entry.id}", leave=False)

        def progress(result, data, _ud=None, bar=bar, done=done):
            if result == LogFilesResult.NEXT:
                n = int(data.progress * bar.total) if math.isfinite(data.progress) else 0
                loop.call_soon_threadsafe(bar.update, max(0, n - bar.n))
            elif not done.done():
                loop.call_soon_threadsafe(
                    lambda r=result: done.done() or done.set_result(r))

        plugin.download_log_file_async(entry, str(path), progress)
        try:
            result = await done
        finally:
            bar.close()
        if result == LogFilesResult.SUCCESS and path.exists():
            got.append(path)
        else:
            say(f"{link.name}: log {entry.id} ({entry.date}) not downloaded: {result.name}")
            path.unlink(missing_ok=True)
    return got


def main_logs(args: argparse.Namespace) -> int:
    from gcs.config import ConfigError, load_config
    from gcs.flight.link import LinkError, close_all, connect

    if args.last < 1:
        print(f"swarmcap logs: --last {args.last}: must be >= 1", file=sys.stderr)
        return 2
    try:
        cfg = load_config(args.config)
    except (ConfigError, OSError) as e:
        print(f"swarmcap logs: {e}", file=sys.stderr)
        return 2
    names = [v.name for v in cfg.linked]
    unknown = [v for v in args.vehicles or [] if v not in names]
    if unknown:
        print(f"swarmcap logs: no vehicle {', '.join(unknown)} with a link in {args.config} "
              f"(has {', '.join(names)})", file=sys.stderr)
        return 2
    missed = []

    def say(text: str) -> None:
        missed.append(text)
        print(f"swarmcap logs: {text}", file=sys.stderr)

    async def run() -> None:
        t0 = time.monotonic()
        try:
            instances, links = await connect(cfg, args.timeout)
        except LinkError as e:
            say(str(e))
            return
        try:
            await asyncio.sleep(1.0)  # the first heartbeats: armed or not
            for name in args.vehicles or names:
                for p in await _download(links[name], Path(args.out) / name, args.last, say):
                    print(f"{name}: {p} ({p.stat().st_size / 1e6:.1f} MB)")
        finally:
            await close_all(instances, links)
        print(f"{time.monotonic() - t0:.0f} s; swarmcap report FLIGHT.mcap --ulog {args.out}")

    asyncio.run(run())
    return 2 if missed else 0
