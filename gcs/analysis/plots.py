"""PNG figures of an evaluation: capture times, success against N, one episode in 3D and
its distance-to-target curves (the paper's Fig. 7, 9 and 10). They draw what the
evaluation hands them (gcs.analysis.evaluate runs the episodes); the helpers they share
with a flight's report are gcs.plotting's."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gcs.plotting import (  # noqa: E402
    draw_distance,
    draw_trajectories_3d,
    save,
    vehicle_colours,
)
from mission.sim import EpisodeResult  # noqa: E402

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
    draw_trajectories_3d(ax, ep.positions, ep.target, [f"UAV {i + 1}" for i in range(n)])
    ax.set_title(title)
    if n <= 8:
        ax.legend(fontsize=7, loc="upper left")
    return save(fig, path)


def distance_plot(ep: EpisodeResult, r_l: float, r_x: float, title: str, path: Path) -> Path:
    """Each capture UAV's distance to the target against time, with the capture band."""
    d = np.linalg.norm(ep.positions - ep.target[:, None, :], axis=2)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    draw_distance(ax, ep.times, d, r_l, r_x, ep.capture_time if ep.success else np.nan,
                  [f"UAV {i + 1}" for i in range(d.shape[1])], vehicle_colours(d.shape[1]))
    ax.set_title(title)
    return save(fig, path)


def write_eval_plots(out_dir: str | Path, stats: dict, n0: int,
                     rates: dict[str, list[tuple[int, float]]], episode: EpisodeResult,
                     r_l: float, r_x: float, what: str) -> list[Path]:
    """Every figure of an evaluation into out_dir: capture times at N = n0, success
    against N (`rates`: method -> [(N, rate)]), and one recorded `episode`."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [capture_time_plot(stats, n0, out / "capture_time.png"),
            success_vs_n_plot(rates, out / "success_vs_n.png"),
            trajectory_plot(episode, f"Trajectories: {what}", out / "trajectories_3d.png"),
            distance_plot(episode, r_l, r_x, f"Distance to target: {what}",
                          out / "distance_to_target.png")]
