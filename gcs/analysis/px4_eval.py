"""`swarmcap eval --backend px4`: the evaluation's episodes flown on PX4 SITL swarms.

Each Dask worker owns one swarm (gcs.analysis.px4_swarm), started with its first episode
(again after a failure) and stopped with the worker (`Px4Worker`, a worker plugin);
every episode is a task. Episode e of seed s is the embedded evaluation's episode e
(the same SeedSequence([s, e]), start positions, target strategy and success rule), so
the two backends compare on the same encounters. A worker whose swarm fails under an
episode (a PX4 instance exits, the flight is held or faulted, the worker dies) is a
failed worker, not a failed capture: its swarm is stopped and the episode is run again
on whichever worker is free (at most RETRIES times). On one machine a local cluster of
`workers` swarms (default one: a 2-core machine holds one at real time); `--scheduler`
an existing cluster whose machines have a PX4 build at `px4_dir` (workers started with
DASK_DISTRIBUTED__WORKER__DAEMON=False: a swarm starts processes of its own).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from gcs.analysis.evaluate import EvalError, Plan, _warm_up, connect, episode_seed
from mission.methods import variant_params

__all__ = ["PLUGIN", "Px4Options", "Px4Worker", "px4_episode", "run_px4"]

PLUGIN = "swarmcap-px4"
RETRIES = 3  # runs of one episode on failed workers before the evaluation gives up


@dataclass(frozen=True)
class Px4Options:
    """Where the workers find PX4 and what they keep."""

    px4_dir: str
    speed_factor: float | None = None
    recordings: str | None = None  # folder of each episode's MCAP (None: not recorded)
    work: str | None = None  # folder of the swarms' instances (default: a temporary one)


class Px4Worker(WorkerPlugin):
    """The Dask worker plugin: the worker's swarm, started on demand, closed at teardown."""

    name = PLUGIN

    def __init__(self, options: Px4Options) -> None:
        self.options = options
        self.swarm = None
        self.starts = 0

    def setup(self, worker) -> None:
        self.worker_name = str(worker.name)

    def teardown(self, worker) -> None:  # the evaluation landed it already, or Ctrl-C
        self.close(land=False, wait=5.0)

    def swarm_for(self, pursuers: int, arena, warm: tuple = ()):
        from gcs.analysis.px4_swarm import Px4Swarm
        from sitl.px4 import px4_build

        s = self.swarm
        if s is not None and (s.pursuers != pursuers or s.arena != arena or s.alive()):
            self.close(land=False)
        if self.swarm is None:
            build = px4_build(self.options.px4_dir)
            root = Path(self.options.work or tempfile.gettempdir())
            work = root / f"swarmcap-eval-{os.getpid()}-{self.starts}"
            self.starts += 1
            swarm = Px4Swarm(build, pursuers, arena, work, self.options.speed_factor,
                             warm=warm)
            swarm.start()
            self.swarm = swarm
        return self.swarm

    def close(self, land: bool = True, wait: float = 90.0) -> None:
        if self.swarm is not None:
            swarm, self.swarm = self.swarm, None
            swarm.close(land=land, wait=wait)


def kill_children() -> None:
    """SIGKILL every process this one started, and theirs (a local cluster's nannies and
    workers; a worker's PX4 instances, which also die with it: PR_SET_PDEATHSIG)."""
    import signal

    parents: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            with contextlib.suppress(OSError, ValueError, IndexError):
                stat = Path(f"/proc/{d}/stat").read_text()
                parents[int(d)] = int(stat.rsplit(")", 1)[1].split()[1])
    ours, grew = {os.getpid()}, True
    while grew:
        more = {p for p, pp in parents.items() if pp in ours and p not in ours}
        ours |= more
        grew = bool(more)
    for p in ours - {os.getpid()}:
        with contextlib.suppress(OSError):
            os.kill(p, signal.SIGKILL)


def _land_swarm(dask_worker=None) -> None:
    """On a worker: land its swarm and stop its PX4 (the evaluation's end)."""
    plugin = dask_worker.plugins.get(PLUGIN) if dask_worker is not None else None
    if plugin is not None:
        plugin.close()


class WorkerFailed(RuntimeError):
    """The worker's swarm failed under an episode (not the method's failure)."""


def px4_episode(method: str, n: int, seed: int, index: int, overrides: dict[str, Any],
                timeout: float | None, hold: float, window: float, min_spacing: float,
                recordings: str | None, methods: tuple[str, ...] = ()) -> dict:
    """One episode on this worker's swarm; its row (the embedded evaluation's keys, and
    reposition_s, wall_s, recording, worker)."""
    from distributed import get_worker

    from gcs.flight.episodes import Episode, SwarmLost

    worker = get_worker()
    plugin: Px4Worker = worker.plugins[PLUGIN]
    params = variant_params(method, overrides).sized_for(n)
    warm = tuple(variant_params(m, overrides).sized_for(n) for m in methods or (method,))
    target = params.target.strategy
    record = (str(Path(recordings) / f"{method}-{target}-n{n}-ep{index:04d}.mcap")
              if recordings else None)
    ep = Episode(method, seed, params, timeout if timeout is not None
                 else params.capture.timeout, hold, window, min_spacing, record)
    try:
        swarm = plugin.swarm_for(n, params.arena, warm)
        row = swarm.episode(ep)
    except SwarmLost as e:
        plugin.close(land=False)
        raise WorkerFailed(f"worker {worker.name}: {e}") from None
    row["worker"] = str(worker.name)
    return row


EPISODES = "episodes.jsonl"  # in --recordings: every episode's row as it is flown


def _row_key(cell, plan: Plan, e: int) -> str:
    o = plan.options
    return json.dumps([cell.method, cell.n, cell.overrides, plan.seed, e, o.timeout, o.hold,
                       o.wobble_window], sort_keys=True)


def _done(recordings: str | None, plan: Plan) -> dict[str, dict]:
    """The rows of episodes flown before into these recordings (a run cut short goes on
    from where it stopped)."""
    path = Path(recordings) / EPISODES if recordings else None
    out = {}
    if path is not None and path.exists():
        for line in path.read_text().splitlines():
            with contextlib.suppress(ValueError, KeyError, TypeError):
                item = json.loads(line)
                out[item["key"]] = item["row"]
    return out


def _keep(recordings: str | None, key: str, row: dict) -> None:
    if recordings:
        with open(Path(recordings) / EPISODES, "a") as f:
            f.write(json.dumps({"key": key, "row": row}) + "\n")


def run_px4(plan: Plan, options: Px4Options, scheduler: str | None = None,
            workers: int | None = None, progress: bool = True, log=None
            ) -> tuple[dict[tuple, list[dict[str, Any]]], dict[str, Any]]:
    """Every episode of the plan on PX4: (rows keyed by the cells' keys in episode order,
    {failed_workers, failures, swarms}); EvalError when it cannot run."""
    import dask
    from dask.distributed import as_completed
    from tqdm import tqdm

    from sitl.px4 import Px4NotFound, px4_build

    if scheduler is None:
        try:
            px4_build(options.px4_dir)
        except Px4NotFound as e:
            raise EvalError(f"--backend px4: {e}") from None
    if options.recordings:
        Path(options.recordings).mkdir(parents=True, exist_ok=True)
    _warm_up(plan)  # numba's cache on disk before the workers load it
    cells = plan.all_cells()
    opts = plan.options
    failures: list[str] = []
    results: dict[tuple, dict[int, dict]] = {c.key: {} for c in cells}
    done = _done(options.recordings, plan)
    for c in cells:
        for e in range(plan.episodes):
            if (key := _row_key(c, plan, e)) in done:
                results[c.key][e] = done[key]
    tasks = [(c, e) for c in cells for e in range(plan.episodes) if e not in results[c.key]]
    if log and len(tasks) < len(cells) * plan.episodes:
        log(f"{len(cells) * plan.episodes - len(tasks)} episodes already flown: read from "
            f"{Path(options.recordings) / EPISODES}")
    bar = tqdm(total=len(tasks), unit="ep", desc="PX4 episodes", disable=not progress,
               file=sys.stderr)
    cluster = None
    with dask.config.set({"distributed.worker.daemon": False,
                          "distributed.scheduler.allowed-failures": 0}):
        try:
            client, cluster = connect(scheduler, workers or 1)
            with client:
                client.register_plugin(Px4Worker(options), name=PLUGIN)

                def submit(c, e, tries):
                    f = client.submit(px4_episode, c.method, c.n, episode_seed(plan.seed, e),
                                      e, c.overrides, opts.timeout, opts.hold,
                                      opts.wobble_window, opts.min_spacing,
                                      options.recordings, tuple(plan.methods), pure=False)
                    pending[f] = (c, e, tries)
                    return f

                pending: dict = {}
                queue = as_completed([submit(c, e, 1) for c, e in tasks])
                for f in queue:
                    c, e, tries = pending.pop(f)
                    try:
                        results[c.key][e] = f.result()
                        _keep(options.recordings, _row_key(c, plan, e), results[c.key][e])
                        bar.update(1)
                        continue
                    except WorkerFailed as err:
                        why = str(err)
                    except Exception as err:  # noqa: BLE001 (KilledWorker: the worker died)
                        if type(err).__name__ != "KilledWorker":
                            raise
                        why = f"worker died: {err}"
                    failures.append(f"{c.method} episode {e}: {why}")
                    if log:
                        log(f"failed worker ({c.method} episode {e}, run {tries}): {why}")
                    if tries >= RETRIES:
                        raise EvalError(f"{c.method} episode {e}: {RETRIES} workers failed "
                                        f"under it; last: {why}")
                    queue.add(submit(c, e, tries + 1))
                client.run(_land_swarm)  # before the cluster closes (its nannies wait 4 s)
        except KeyboardInterrupt:
            if cluster is not None:  # no orderly close: its nannies would restart workers
                kill_children()
                cluster = None
            raise
        finally:
            bar.close()
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close(timeout=20)
    rows = {k: [v[e] for e in sorted(v)] for k, v in results.items()}
    walls = [r["wall_s"] for v in rows.values() for r in v]
    moves = [r["reposition_s"] for v in rows.values() for r in v]
    info = {"failed_workers": len(failures), "failures": failures,
            "episode_wall_mean_s": sum(walls) / len(walls) if walls else math.nan,
            "reposition_mean_s": sum(moves) / len(moves) if moves else math.nan,
            "recordings": options.recordings}
    return rows, info
