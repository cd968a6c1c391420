"""The recorder's cost per control tick (its own thread, but it holds the GIL the control
loop and MAVSDK's callbacks need): every tick of a recording written again.

    python benchmarks/bench_recorder.py FILE.mcap   (a `swarmcap sim --record` flight)
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path


def main(argv: list[str]) -> int:
    from gcs.cli.run import sim_layout
    from gcs.log.reader import read_recording
    from gcs.log.replay import Replay
    from gcs.log.writer import Recorder

    rec = read_recording(argv[0])
    rp = Replay(rec)
    ticks = [rp._record(i) for i in range(len(rec.t))]
    n = len(rec.captures)
    cfg, _ = sim_layout(n, ports=list(range(1, n + 2)))  # the sim's names: c1.., target
    with tempfile.TemporaryDirectory() as d:
        w = Recorder(Path(d) / "again.mcap", cfg, log=None)
        t0 = time.perf_counter()
        for r in ticks:  # the recorder's thread writes them as fast as it can
            w.on_tick(r)
        w.close()
        wall = time.perf_counter() - t0
    per = 1e3 * wall / len(ticks)
    print(f"{n} + 1 vehicles, {len(ticks)} ticks: {per:.2f} ms of writing per tick "
          f"({100 * per / (1e3 * rec.dt):.0f} % of a {1e3 * rec.dt:.0f} ms tick)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
