"""PNG figures of an evaluation: capture times, success against N, one episode in 3D and
its distance-to-target curves (the paper's Fig. 7, 9 and 10)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mission.methods import variant_params  # noqa: E402
from mission.sim import EpisodeResult, SimOptions, run_episode  # noqa: E402

SWEEP_N = (4, 8, 16, 32)


def capture_time_plot(stats: dict[tuple[str, int], dict[str, Any]], n: int, path: Path) -> Path:
    methods = [m for (m, k) in stats if k == n]
    data = [stats[(m, n)]["capture_times_s"] or [np.nan] for m in methods]
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(methods) + 2), 4.5))
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(methods) + 1), methods, rotation=30, ha="right")
    for k, m in enumerate(methods, 1):
        ax.text(k, ax.get_ylim()[1], f"{stats[(m, n)]['success_rate']:.0%}", ha="center",
                va="bottom", fontsize=8)
    ax.set_ylabel("capture time (s)")
    ax.set_title(f"Capture time of successful episodes, N = {n} (success rate on top)",
                 pad=18)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def success_vs_n_plot(rates: dict[str, list[tuple[int, float]]], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for m, pts in rates.items():
        ns, r = zip(*pts, strict=True)
        ax.plot(ns, r, "o-", label=m)
    ax.set_xscale("log", base=2)
    ax.set_xticks(SWEEP_N, [str(n) for n in SWEEP_N])
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlabel("capture UAVs N")
    ax.set_ylabel("success rate")
    ax.set_title("Success rate against swarm size")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def trajectory_plot(ep: EpisodeResult, title: str, path: Path) -> Path:
    """3D trajectories of one episode, like the paper's Fig. 7."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    n = ep.positions.shape[1]
    for i in range(n):
        p = ep.positions[:, i]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.2, label=f"UAV {i + 1}")
        ax.scatter(*p[0], marker="o", s=15)
    t = ep.target
    ax.plot(t[:, 0], t[:, 1], t[:, 2], "k--", lw=1.5, label="target")
    ax.scatter(*t[-1], color="k", marker="*", s=80)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.set_title(title)
    if n <= 8:
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def distance_plot(ep: EpisodeResult, r_l: float, r_x: float, title: str, path: Path) -> Path:
    """Each capture UAV's distance to the target against time, with the capture band."""
    d = np.linalg.norm(ep.positions - ep.target[:, None, :], axis=2)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.axhspan(r_l - r_x, r_l + r_x, color="tab:green", alpha=0.15, label="r_l +- r_x")
    ax.axhline(r_l, color="tab:green", lw=0.8)
    for i in range(d.shape[1]):
        ax.plot(ep.times, d[:, i], lw=1.1, label=f"UAV {i + 1}" if d.shape[1] <= 8 else None)
    if ep.success:
        ax.axvline(ep.capture_time, color="k", ls=":", label=f"captured {ep.capture_time:.1f} s")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance to target (m)")
    ax.set_ylim(0, min(float(d.max()) * 1.05, 25))
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_eval_plots(out_dir: str | Path, plan, stats, sweep_episodes: int = 100,
                     scheduler: str | None = None, workers: int | None = None) -> list[Path]:
    """Every figure of an evaluation into out_dir; runs the N sweep it needs."""
    from gcs.evaluate import Plan, run, summarise

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n0 = plan.pursuers[0]
    paths = [capture_time_plot(stats, n0, out / "capture_time.png")]
    have = {n for (_, n) in stats}
    todo = [n for n in SWEEP_N if n not in have]
    sweep = dict(stats)
    if todo:
        extra = Plan(plan.methods, todo, min(plan.episodes, sweep_episodes), plan.seed,
                     plan.overrides, plan.options)
        sweep.update({k: summarise(v) for k, v in run(extra, scheduler, workers).items()})
    rates = {m: sorted((n, s["success_rate"]) for (mm, n), s in sweep.items()
                       if mm == m and n in SWEEP_N) for m in plan.methods}
    paths.append(success_vs_n_plot(rates, out / "success_vs_n.png"))
    from gcs.evaluate import episode_seed

    m = plan.methods[0]
    params = variant_params(m, plan.overrides).sized_for(n0)
    opts = SimOptions(timeout=plan.options.timeout, noise_std=plan.options.noise_std,
                      gust_std=plan.options.gust_std, record_every=1)
    seed = episode_seed(plan.seed, 0)
    ep = run_episode(params, n0, seed, opts)
    what = f"{m}, N = {n0}, episode 0 (seed {seed})"
    paths.append(trajectory_plot(ep, f"Trajectories: {what}", out / "trajectories_3d.png"))
    paths.append(distance_plot(ep, params.pipeline.r_l, params.pipeline.r_x,
                               f"Distance to target: {what}", out / "distance_to_target.png"))
    return paths
