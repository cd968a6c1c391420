"""PNG figures of an evaluation: capture times, success against N, one episode in 3D and
its distance-to-target curves (the paper's Fig. 7, 9 and 10); and the drawing helpers they
share with a recorded flight's report (`gcs.report`), so both look alike."""

from __future__ import annotations

import warnings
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


# -- shared helpers (the evaluation's figures and `swarmcap report`) -------------------------

DPI = 120
MAX_POINTS = 4000  # per plotted line: more only slows drawing and fattens the PNG
TARGET_COLOUR = "k"


def save(fig, path: Path, crop: bool = False) -> Path:
    """Lay out, write the PNG, free the figure; `crop` fits the image to what is drawn
    (a legend outside the axes included)."""
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, **({"bbox_inches": "tight", "pad_inches": 0.1} if crop else {}))
    plt.close(fig)
    return Path(path)


def vehicle_colours(n: int) -> list:
    """One colour per capture UAV (the target is black), the same in every figure."""
    if n <= 7:  # tab10 less red (the geofence), green (the capture band), grey
        cmap = plt.get_cmap("tab10")
        return [cmap(i) for i in (0, 1, 4, 5, 6, 8, 9)[:n]]
    cmap = plt.get_cmap("tab20" if n <= 20 else "turbo")
    return [cmap(i % 20) if n <= 20 else cmap(i / max(1, n - 1)) for i in range(n)]


def stride(k: int, max_points: int = MAX_POINTS) -> int:
    """The step that keeps at most about max_points of k samples."""
    return max(1, -(-k // max_points))


def bin_min(x: np.ndarray, step: int) -> np.ndarray:
    """Minimum over consecutive bins of `step` rows (NaN-aware): thinning that keeps the
    closest approaches a plain stride would skip."""
    if step <= 1:
        return x
    k = len(x)
    pad = (-k) % step
    xp = np.concatenate([x, np.full((pad,) + x.shape[1:], np.nan)]) if pad else x
    xp = xp.reshape((-1, step) + x.shape[1:])
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmin(xp, axis=1)


def label_axes_3d(ax) -> None:
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")


def draw_trajectories_3d(ax, positions: np.ndarray, target: np.ndarray,
                         labels: list[str] | None = None, colours: list | None = None,
                         target_label: str = "target") -> None:
    """Capture UAVs' paths ((T, N, 3), a dot at each start) and the target's ((T, 3),
    dashed, a star at its end) on a 3D axis."""
    n = positions.shape[1]
    colours = colours or vehicle_colours(n)
    for i in range(n):
        p = positions[:, i]
        ok = np.isfinite(p).all(1)
        lab = labels[i] if labels else None
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.2, color=colours[i], label=lab)
        if ok.any():
            ax.scatter(*p[np.argmax(ok)], marker="o", s=15, color=colours[i])
    ax.plot(target[:, 0], target[:, 1], target[:, 2], "--", color=TARGET_COLOUR, lw=1.5,
            label=target_label)
    ok = np.isfinite(target).all(1)
    if ok.any():
        ax.scatter(*target[len(ok) - 1 - np.argmax(ok[::-1])], color=TARGET_COLOUR,
                   marker="*", s=80)
    label_axes_3d(ax)


def draw_distance(ax, t: np.ndarray, d: np.ndarray, r_l, r_x, capture_time: float = np.nan,
                  labels: list[str] | None = None, colours: list | None = None) -> None:
    """Distance to the target ((T, N), m) against time with the capture band r_l +- r_x
    (scalars, or per-sample arrays when the radii changed in flight) and the capture."""
    r_l = np.broadcast_to(np.asarray(r_l, float), t.shape)
    r_x = np.broadcast_to(np.asarray(r_x, float), t.shape)
    n = d.shape[1]
    if len(t) and np.ptp(r_l) == 0 and np.ptp(r_x) == 0:
        ax.axhspan(r_l[0] - r_x[0], r_l[0] + r_x[0], color="tab:green", alpha=0.15,
                   label=f"r_l ± r_x ({r_l[0]:g} ± {r_x[0]:g} m)")
        ax.axhline(r_l[0], color="tab:green", lw=0.8)
    elif len(t):
        ax.fill_between(t, r_l - r_x, r_l + r_x, color="tab:green", alpha=0.15, lw=0,
                        label="r_l ± r_x (changed in flight)")
        ax.plot(t, r_l, color="tab:green", lw=0.8)
    colours = colours or [None] * n
    for i in range(n):
        ax.plot(t, d[:, i], lw=1.1, color=colours[i],
                label=(labels[i] if labels else None) if n <= 8 else None)
    if np.isfinite(capture_time):
        ax.axvline(capture_time, color="k", ls=":", label=f"captured {capture_time:.1f} s")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance to target (m)")
    top = np.nanmax(d) if np.isfinite(d).any() else 1.0
    ax.set_ylim(0, min(float(max(top, np.nanmax(r_l + r_x) if len(t) else 0)) * 1.05, 25))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)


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
