"""Fit the vehicle model to the PX4 SIH step log, report its error and kernel cost, and
plot model against data.

usage: python benchmarks/fit_vehicle.py [png_path]   (default /tmp/vehicle_fit.png)
"""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict
from pathlib import Path

import matplotlib
import numpy as np
from numba import njit

from mission.vehicle import (
    N_STATE,
    VehicleParams,
    fit,
    load_log,
    replay,
    vehicle_init_state,
    vehicle_step,
)

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

LOG = Path(__file__).resolve().parents[1] / "tests" / "data" / "px4-sih-velocity-steps.csv"
AXES = ("east", "north", "up")


@njit(cache=True)
def _loop(pos, vel, state, cmd, wind, dt, p, steps):
    for _ in range(steps):
        vehicle_step(pos, vel, state, cmd, wind, dt, p)


def kernel_cost(params: VehicleParams, n: int, dt: float = 0.03) -> tuple[float, float]:
    """Seconds per vehicle-step at dt: inside an njit loop, and per call from Python."""
    rng = np.random.default_rng(0)
    pos, vel = np.zeros((n, 3)), np.zeros((n, 3))
    state = np.zeros((n, N_STATE))
    cmd, wind = rng.uniform(-4, 4, (n, 3)), rng.normal(0, 1, (n, 3))
    p = params.packed()
    vehicle_init_state(vel, state, p)
    _loop(pos, vel, state, cmd, wind, dt, p, 10)
    steps = max(200, 400_000 // n)
    t0 = time.perf_counter()
    _loop(pos, vel, state, cmd, wind, dt, p, steps)
    inside = (time.perf_counter() - t0) / (steps * n)
    calls = max(200, 40_000 // n)
    t0 = time.perf_counter()
    for _ in range(calls):
        vehicle_step(pos, vel, state, cmd, wind, dt, p)
    python = (time.perf_counter() - t0) / (calls * n)
    return inside, python


def rms(err: np.ndarray) -> tuple[float, np.ndarray]:
    return float(np.sqrt(np.mean(err**2))), np.sqrt(np.mean(err**2, axis=0))


def plot(path: str, t, cmd, vel, model, params: VehicleParams) -> None:
    fig, axs = plt.subplots(4, 1, figsize=(14, 11), sharex=True)
    for k, ax in enumerate(axs[:3]):
        ax.plot(t, cmd[:, k], "k--", lw=1, label="command")
        ax.plot(t, vel[:, k], ".", ms=2, color="tab:blue", label="PX4 SIH")
        ax.plot(t, model[:, k], "-", lw=1.2, color="tab:red", label="model")
        ax.set_ylabel(f"v {AXES[k]} (m/s)")
        ax.grid(alpha=0.4)
    axs[0].legend(loc="upper left", ncol=3)
    err = model - vel
    for k in range(3):
        axs[3].plot(t, err[:, k], lw=0.8, label=AXES[k])
    axs[3].set_ylabel("model - data (m/s)")
    axs[3].set_xlabel("t (s)")
    axs[3].legend(loc="upper left", ncol=3)
    axs[3].grid(alpha=0.4)
    total, _ = rms(err)
    fig.suptitle(
        f"vehicle model vs PX4 SIH velocity steps (ENU), rms {total:.3f} m/s\n"
        f"tau_h {params.tau_h:.3f} s, deficit_h {params.deficit_h:.3f}, "
        f"t_int_h {params.t_int_h:.1f} s, lag_h {params.lag_h:.3f} s, "
        f"tau_v {params.tau_v:.3f} s, lag_v {params.lag_v:.4f} s, a_max {params.a_max:.2f}"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("png", nargs="?", default="/tmp/vehicle_fit.png")
    ap.add_argument("--log", default=str(LOG))
    args = ap.parse_args()

    t, cmd, vel = load_log(args.log)
    t0 = time.perf_counter()
    fitted = fit(args.log)
    t_fit = time.perf_counter() - t0
    default = VehicleParams()
    print(f"fit ({t_fit:.2f} s incl. compile):")
    for name, value in asdict(fitted).items():
        print(f"  {name:10s} {value:10.4g}   default {getattr(default, name):.4g}")
    for label, params in (("fitted", fitted), ("default", default)):
        total, per = rms(replay(params, t, cmd, vel[0]) - vel)
        per_s = ", ".join(f"{a} {e:.4f}" for a, e in zip(AXES, per, strict=True))
        print(f"velocity rms error, {label}: {total:.4f} m/s ({per_s})")
    model = replay(fitted, t, cmd, vel[0])
    plot(args.png, t, cmd, vel, model, fitted)
    print(f"wrote {args.png}")
    for n in (4, 256):
        inside, python = kernel_cost(default, n)
        print(
            f"vehicle_step, N = {n:3d}, dt 0.03 s: {inside * 1e9:6.1f} ns per vehicle-step in "
            f"njit, {python * 1e9:7.1f} ns per vehicle-step called from Python"
        )


if __name__ == "__main__":
    main()
