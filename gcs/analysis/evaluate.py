"""Evaluation of methods, baselines and ablations over many simulated episodes.

Episodes run in chunks on a dask.distributed cluster: a local one over this machine's
cores by default, or an existing one (`--scheduler tcp://HOST:PORT`). Episode e of a run
with seed s has the scenario seed SeedSequence([s, e]) whatever the method, the chunking
or the number of workers, so results are reproducible and methods are compared on the
same encounters.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from mission.methods import variant_params
from mission.sim import SimOptions, run_episode

CHUNK = 25  # episodes per task: large enough to amortise scheduling, small for the bar


class EvalError(Exception):
    """A bad argument or an unusable cluster: reported in one line."""


def episode_seed(seed: int, episode: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1)[0])


def run_chunk(method: str, n: int, seeds: list[int], overrides: dict[str, Any],
              options: SimOptions) -> list[dict[str, Any]]:
    """Episodes of one method at one N; plain dicts so they travel cheaply."""
    params = variant_params(method, overrides)
    out = []
    for s in seeds:
        r = run_episode(params, n, s, options)
        out.append({
            "seed": s, "success": r.success, "capture_time": r.capture_time,
            "path_mean": float(r.path_lengths.mean()), "path_total": r.path_length,
            "min_sep": r.min_separation, "collisions": r.collisions,
            "first_pipeline": r.first_pipeline_time, "gap_error": r.gap_error,
            "fail": r.fail_reason, "iterations": r.game_iterations,
            "ring_wobble": r.ring_wobble, "hold_filtered": r.hold_filtered,
            "target_speed_mean": r.target_speed_mean, "target_speed_max": r.target_speed_max,
        })
    return out


def _mean_ci(x: np.ndarray) -> tuple[float, float, float]:
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return math.nan, math.nan, math.nan
    m = float(x.mean())
    h = 1.96 * float(x.std(ddof=1)) / math.sqrt(len(x)) if len(x) > 1 else 0.0
    return m, m - h, m + h


def _wilson(k: int, n: int) -> tuple[float, float]:
    if n == 0:
        return math.nan, math.nan
    z = 1.96
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - h), min(1.0, mid + h)


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The figures of one method at one N, with 95 % intervals."""
    n = len(rows)
    ok = np.array([r["success"] for r in rows], bool)
    k = int(ok.sum())
    ct = np.array([r["capture_time"] for r in rows], float)[ok]
    pm = np.array([r["path_mean"] for r in rows], float)[ok]
    pt = np.array([r["path_total"] for r in rows], float)[ok]
    sep = np.array([r["min_sep"] for r in rows], float)
    fails: dict[str, int] = {}
    for r in rows:
        if r["fail"]:
            fails[r["fail"]] = fails.get(r["fail"], 0) + 1
    ct_m, ct_lo, ct_hi = _mean_ci(ct)
    pm_m, pm_lo, pm_hi = _mean_ci(pm)
    pt_m, pt_lo, pt_hi = _mean_ci(pt)
    fp_m, _, _ = _mean_ci(np.array([r["first_pipeline"] for r in rows], float))
    col = lambda key, sel=None: np.array(  # noqa: E731
        [r.get(key, math.nan) for r in rows], float)[ok if sel else slice(None)]
    wob = col("ring_wobble", True)
    wob = wob[np.isfinite(wob)]
    lo, hi = _wilson(k, n)
    return {
        "episodes": n, "successes": k, "success_rate": k / n if n else math.nan,
        "success_rate_ci95": [lo, hi],
        "capture_time_mean_s": ct_m, "capture_time_ci95_s": [ct_lo, ct_hi],
        "capture_time_median_s": float(np.median(ct)) if k else math.nan,
        "path_length_mean_m": pm_m, "path_length_ci95_m": [pm_lo, pm_hi],
        "path_length_total_mean_m": pt_m, "path_length_total_ci95_m": [pt_lo, pt_hi],
        "collisions": int(sum(r["collisions"] for r in rows)),
        "min_separation_m": float(sep.min()) if n else math.nan,
        "min_separation_mean_m": float(sep.mean()) if n else math.nan,
        "first_pipeline_mean_s": fp_m,
        "final_gap_error_mean": float(np.mean([r["gap_error"] for r in rows])),
        "game_iterations_mean": float(np.mean([r["iterations"] for r in rows])),
        # the ring held after the capture (episodes flown with a hold): mean and worst
        "ring_wobble_rms_m": float(wob.mean()) if len(wob) else math.nan,
        "ring_wobble_max_m": float(wob.max()) if len(wob) else math.nan,
        "hold_filter_corrections_mean": float(np.mean(col("hold_filtered", True)))
        if k else math.nan,
        "target_speed_mean_mps": float(np.nanmean(col("target_speed_mean"))) if n else math.nan,
        "target_speed_max_mps": float(np.nanmax(col("target_speed_max"))) if n else math.nan,
        "failures": fails,
        "capture_times_s": ct.tolist(),
    }


@dataclass(frozen=True)
class Cell:
    """One row of an evaluation: `method` at `n` capture UAVs with these mission
    overrides (e.g. the target) and simulator options (e.g. the vehicle flown)."""

    key: tuple
    method: str
    n: int
    overrides: dict[str, Any]
    options: SimOptions


@dataclass
class Plan:
    methods: list[str]
    pursuers: list[int]
    episodes: int
    seed: int
    overrides: dict[str, Any]
    options: SimOptions
    cells: list[Cell] | None = None  # default: every method at every N, keyed (method, N)

    def all_cells(self) -> list[Cell]:
        if self.cells is not None:
            return self.cells
        return [Cell((m, n), m, n, self.overrides, self.options)
                for n in self.pursuers for m in self.methods]


def _tasks(plan: Plan):
    for c in plan.all_cells():
        for start in range(0, plan.episodes, CHUNK):
            eps = range(start, min(plan.episodes, start + CHUNK))
            yield c, [episode_seed(plan.seed, e) for e in eps]


def _warm_up(plan: Plan) -> None:
    """Compile (or load from numba's cache) once here, before workers load the cache."""
    first = {}
    for c in plan.all_cells():
        first.setdefault(variant_params(c.method, c.overrides).game.solver, c)
    for c in first.values():
        run_chunk(c.method, 2, [0], c.overrides, dataclasses.replace(c.options, timeout=0.3,
                                                                     hold=0.0))


def connect(scheduler: str | None, workers: int):
    """(client, cluster): a local cluster of `workers` single-threaded processes (cluster
    to close), or the existing one at `scheduler` (cluster None); EvalError if it is not
    reachable."""
    from dask.distributed import Client, LocalCluster

    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        return Client(cluster), cluster
    try:
        return Client(scheduler, timeout="5s"), None
    except (OSError, TimeoutError) as e:
        raise EvalError(f"cannot reach scheduler {scheduler}: {e}") from None


def run(plan: Plan, scheduler: str | None = None, workers: int | None = None,
        progress: bool = True) -> dict[tuple, list[dict[str, Any]]]:
    """Every episode of the plan; results keyed by the cells' keys (by default
    (method, N)), in episode order."""
    from tqdm import tqdm

    tasks = list(_tasks(plan))
    total = sum(len(s) for _, s in tasks)
    results: dict[tuple[str, int], list[tuple[int, list]]] = {}
    bar = tqdm(total=total, unit="ep", desc="episodes", disable=not progress, file=sys.stderr)
    _warm_up(plan)
    workers = workers or os.cpu_count() or 1
    if scheduler is None and workers == 1:
        for q, (c, seeds) in enumerate(tasks):
            results.setdefault(c.key, []).append(
                (q, run_chunk(c.method, c.n, seeds, c.overrides, c.options)))
            bar.update(len(seeds))
    else:
        from dask.distributed import as_completed

        cluster = None
        try:
            client, cluster = connect(scheduler, workers)
            with client:
                futs = {}
                for q, (c, seeds) in enumerate(tasks):
                    f = client.submit(run_chunk, c.method, c.n, seeds, c.overrides,
                                      c.options, pure=False)
                    futs[f] = (q, c.key, len(seeds))
                for f in as_completed(futs):
                    q, key, k = futs[f]
                    results.setdefault(key, []).append((q, f.result()))
                    bar.update(k)
        finally:
            if cluster is not None:
                cluster.close()
    bar.close()
    return {k: [r for _, chunk in sorted(v, key=lambda t: t[0]) for r in chunk]
            for k, v in results.items()}


def _fmt(x: float, ci: list[float] | None = None, digits: int = 2) -> str:
    if not math.isfinite(x):
        return "-"
    s = f"{x:.{digits}f}"
    if ci is not None and all(math.isfinite(c) for c in ci):
        s += f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"
    return s


def table(stats: dict[str, dict[str, Any]], title: str) -> str:
    """The paper's Table 2 layout: indicators as rows, methods as columns."""
    rows = [
        ("capture success rate", lambda s: _fmt(s["success_rate"], s["success_rate_ci95"], 3)),
        ("capture time (s)", lambda s: _fmt(s["capture_time_mean_s"], s["capture_time_ci95_s"])),
        ("path length per UAV (m)",
         lambda s: _fmt(s["path_length_mean_m"], s["path_length_ci95_m"])),
        ("total path length (m)",
         lambda s: _fmt(s["path_length_total_mean_m"], s["path_length_total_ci95_m"], 1)),
        ("collisions", lambda s: str(s["collisions"])),
        ("min separation (m)", lambda s: _fmt(s["min_separation_m"])),
        ("target speed mean / max (m/s)",
         lambda s: f"{_fmt(s['target_speed_mean_mps'])} / {_fmt(s['target_speed_max_mps'])}"),
        ("ring wobble RMS, held (m)", lambda s: _fmt(s["ring_wobble_rms_m"], digits=3)),
        ("first pipeline entry (s)", lambda s: _fmt(s["first_pipeline_mean_s"])),
        ("failures", lambda s: ", ".join(f"{k} {v}" for k, v in s["failures"].items()) or "-"),
    ]
    names = list(stats)
    cells = [[label] + [f(stats[m]) for m in names] for label, f in rows]
    head = ["indicator"] + names
    w = [max(len(r[c]) for r in [head] + cells) for c in range(len(head))]
    line = lambda r: "  ".join(x.ljust(w[c]) for c, x in enumerate(r)).rstrip()  # noqa: E731
    return "\n".join([title, line(head), line(["-" * x for x in w])] + [line(r) for r in cells])


def public(s: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in s.items() if k != "capture_times_s"}


__all__ = ["Cell", "EvalError", "Plan", "connect", "episode_seed", "figures", "public", "run",
           "summarise", "table"]


SWEEP_N = (4, 8, 16, 32)


def figures(out_dir, plan: Plan, stats: dict, sweep_episodes: int = 100,
            scheduler: str | None = None, workers: int | None = None) -> list:
    """The evaluation's figures (gcs.analysis.plots) into out_dir: runs the N sweep they
    need and records episode 0 of the first method."""
    from gcs.analysis.plots import write_eval_plots

    n0 = plan.pursuers[0]
    have = {n for (_, n) in stats}
    todo = [n for n in SWEEP_N if n not in have]
    sweep = dict(stats)
    if todo:
        extra = Plan(plan.methods, todo, min(plan.episodes, sweep_episodes), plan.seed,
                     plan.overrides, plan.options)
        sweep.update({k: summarise(v) for k, v in run(extra, scheduler, workers).items()})
    rates = {m: sorted((n, s["success_rate"]) for (mm, n), s in sweep.items()
                       if mm == m and n in SWEEP_N) for m in plan.methods}
    m = plan.methods[0]
    params = variant_params(m, plan.overrides).sized_for(n0)
    opts = dataclasses.replace(plan.options, record_every=1)
    seed = episode_seed(plan.seed, 0)
    ep = run_episode(params, n0, seed, opts)
    what = f"{m}, N = {n0}, episode 0 (seed {seed})"
    return write_eval_plots(out_dir, stats, n0, rates, ep, params.pipeline.r_l,
                            params.pipeline.r_x, what)
