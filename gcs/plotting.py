"""Drawing helpers every swarmcap figure shares (the evaluation's and a recorded
flight's report), so that they look alike: colours, thinning, 3D paths, distance to the
target with the capture band, and saving."""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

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
