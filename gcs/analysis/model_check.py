"""What the vehicle model predicts beside what the vehicles did: `swarmcap report`'s
"model against the flight" section.

Each vehicle's flight under our commands is cut into consecutive windows (gcs.analysis.fit
.recording_windows, 4 s after 3 s of warm-up); the recorded commands of each window are
replayed open loop through the model (mission.vehicle_fit.replay_window) from the
recorded state and the predicted velocities are set beside the telemetry. The model is
the one the mission predicted with (the recording's [mission.vehicle]), else the default
(the PX4 SIH fit). A large error says the vehicles are not the ones the mission thinks it
flies: `swarmcap fit` the recording.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gcs.analysis.fit import AXES, recording_windows  # noqa: E402
from gcs.log.reader import Recording  # noqa: E402
from gcs.plotting import save, vehicle_colours  # noqa: E402
from mission.declare import SettingError, build  # noqa: E402
from mission.vehicle import VehicleParams  # noqa: E402
from mission.vehicle_fit import replay_window  # noqa: E402

__all__ = ["ModelCheck", "check_model", "markdown_section", "recorded_model",
           "write_model_figure"]

WINDOW = 4.0
WARM = 3.0


@dataclass
class ModelCheck:
    params: VehicleParams
    source: str  # where the model came from
    # vehicle -> list of (t, measured (S, 3), predicted (S, 3)) per window
    windows: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = field(
        default_factory=dict)
    rms: np.ndarray = field(default_factory=lambda: np.full(3, math.nan))  # per axis, m/s

    @property
    def n_windows(self) -> int:
        return sum(len(v) for v in self.windows.values())


def recorded_model(rec: Recording) -> tuple[VehicleParams, str]:
    """The model the recorded mission predicted with, or the default."""
    table = (rec.config or {}).get("mission", {}).get("vehicle")
    if isinstance(table, dict):
        try:
            return (build(VehicleParams, table, None, "mission.vehicle."),
                    "the recording's own model")
        except (SettingError, TypeError, ValueError):
            pass
    return VehicleParams(), "the default model (PX4 SIH fit)"


def check_model(rec: Recording, params: VehicleParams | None = None) -> ModelCheck:
    """Replay every window of the recording through the model (no window: empty check)."""
    src = "given"
    if params is None:
        params, src = recorded_model(rec)
    out = ModelCheck(params, src)
    errs = []
    for w in recording_windows(rec, WINDOW, WINDOW, WARM) if len(rec.t) else []:
        pred = replay_window(params, w)
        meas = w.vel[w.n_warm:]
        out.windows.setdefault(w.label.split("@")[0], []).append(
            (w.t_out[w.n_warm:], meas, pred))
        errs.append(pred - meas)
    if errs:
        e = np.concatenate(errs)
        out.rms = np.sqrt(np.mean(e * e, axis=0))
    return out


def write_model_figure(c: ModelCheck, path: Path, max_rows: int = 6) -> Path:
    """Horizontal speed and vertical velocity per vehicle: telemetry solid, model dashed."""
    names = list(c.windows)[:max_rows]
    fig, axes = plt.subplots(len(names), 1, figsize=(11, 1.9 * len(names) + 0.8),
                             sharex=True, squeeze=False)
    cols = vehicle_colours(len(names))
    for ax, name, col in zip(axes[:, 0], names, cols, strict=True):
        for k, (t, m, p) in enumerate(c.windows[name]):
            first = k == 0
            ax.plot(t, np.hypot(m[:, 0], m[:, 1]), color=col, lw=1.2,
                    label="flown, horizontal speed" if first else None)
            ax.plot(t, np.hypot(p[:, 0], p[:, 1]), color="k", lw=0.9, ls="--",
                    label="model, open loop from each window's start" if first else None)
            ax.plot(t, m[:, 2], color=col, lw=0.8, alpha=0.5,
                    label="flown, up" if first else None)
            ax.plot(t, p[:, 2], color="0.4", lw=0.7, ls=":", label="model, up" if first else None)
        ax.set_ylabel(f"{name}\n(m/s)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=7, ncol=4)
    axes[-1, 0].set_xlabel("mission time (s)")
    rms = " / ".join(f"{x:.3f}" for x in c.rms)
    fig.suptitle(f"{c.source[0].upper() + c.source[1:]} against the flight: {WINDOW:g} s windows, "
                 f"RMS error east / north / up {rms} m/s")
    return save(fig, path)


def markdown_section(c: ModelCheck, image: str) -> str:
    """The report's section: the error per axis and the figure."""
    rows = "\n".join(f"| {a} | {x:.3f} |" for a, x in zip(AXES, c.rms, strict=True))
    return (f"\n## The vehicle model against the flight\n\n"
            f"The recorded commands replayed open loop through {c.source} "
            f"(dead time {c.params.dead_time:.3f} s) over {c.n_windows} windows of "
            f"{WINDOW:g} s, each from the recorded state after {WARM:g} s of warm-up, "
            f"beside the telemetry. A large error: the vehicles are not the ones the "
            f"mission predicts (`swarmcap fit` this recording).\n\n"
            f"| axis | RMS error (m/s) |\n|---|---|\n{rows}\n\n![model]({image})\n")
