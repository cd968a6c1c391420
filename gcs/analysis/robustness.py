"""The robustness table (`swarmcap eval --robustness`): one method against every target
strategy, on the fitted vehicle and on three vehicles it was not tuned for, at two swarm
sizes.

The mission always predicts with its own vehicle model (the fitted one, or `--vehicle`);
the vehicles flown are that model or a perturbed copy (mission.vehicle.VehicleParams
.variant): every lag x 1.5, 60 ms more dead time, 80 % of the commanded thrust. Each
episode flies on for `hold` s after the capture so the ring's wobble is measured on the
ring held (worst UAV's RMS of its distance to the target minus its mean), as on PX4.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from gcs.analysis.evaluate import Cell, Plan, summarise
from mission.sim import SimOptions
from mission.vehicle import VehicleParams

__all__ = ["KEYS", "SIZES", "TARGETS", "VEHICLES", "plan", "rows", "table"]

TARGETS = ("game", "flee", "straight", "random")
VEHICLES: tuple[tuple[str, dict[str, float]], ...] = (
    ("fitted", {}),
    ("lag x1.5", {"lag": 1.5}),
    ("delay +60 ms", {"delay": 0.06}),
    ("gain x0.8", {"gain": 0.8}),
)
SIZES = (4, 16)
HOLD = 30.0  # s flown on after the capture; the wobble is measured over all of it
KEYS = ("target", "vehicle", "n", "success_rate", "collisions", "capture_time_mean_s",
        "path_length_mean_m", "ring_wobble_rms_m", "target_speed_mean_mps")


def plan(method: str, episodes: int, seed: int, overrides: dict[str, Any],
         options: SimOptions, vehicle: VehicleParams, sizes=SIZES,
         hold: float = HOLD) -> Plan:
    """Every (target, vehicle, N) cell of the table for `method`."""
    opts = dataclasses.replace(options, hold=hold, wobble_window=hold)
    cells = []
    for n in sizes:
        for target in TARGETS:
            ov = {**overrides, "target": {**overrides.get("target", {}), "strategy": target}}
            for name, change in VEHICLES:
                flown = dataclasses.replace(opts, vehicle=vehicle.variant(**change))
                cells.append(Cell((target, name, n), method, n, ov, flown))
    return Plan([method], list(sizes), episodes, seed, overrides, opts, cells)


def rows(results: dict[tuple, list[dict[str, Any]]], p: Plan) -> list[dict[str, Any]]:
    """One row per cell, in the plan's order: KEYS first, then the other figures."""
    out = []
    for c in p.all_cells():
        s = summarise(results[c.key])
        target, vehicle, n = c.key
        row = {"target": target, "vehicle": vehicle, "n": n}
        row.update({k: s[k] for k in KEYS[3:]})
        row.update({
            "episodes": s["episodes"], "success_rate_ci95": s["success_rate_ci95"],
            "min_separation_m": s["min_separation_m"],
            "ring_wobble_max_m": s["ring_wobble_max_m"],
            "hold_filter_corrections_mean": s["hold_filter_corrections_mean"],
            "target_speed_max_mps": s["target_speed_max_mps"],
            "failures": s["failures"],
        })
        out.append(row)
    return out


def _f(x: float, d: int = 2) -> str:
    return f"{x:.{d}f}" if isinstance(x, float | int) and math.isfinite(x) else "-"


def table(rs: list[dict[str, Any]], title: str) -> str:
    """The rows as a fixed-width table, the goal's columns first."""
    head = ["target", "vehicle", "N", "success", "collisions", "capture (s)", "path (m)",
            "wobble (m)", "wobble max", "target v (m/s)", "v max", "min sep (m)", "failures"]
    cells = [[r["target"], r["vehicle"], str(r["n"]), _f(r["success_rate"], 3),
              str(r["collisions"]), _f(r["capture_time_mean_s"]), _f(r["path_length_mean_m"], 1),
              _f(r["ring_wobble_rms_m"], 3), _f(r["ring_wobble_max_m"], 3),
              _f(r["target_speed_mean_mps"]), _f(r["target_speed_max_mps"]),
              _f(r["min_separation_m"]),
              ", ".join(f"{k} {v}" for k, v in r["failures"].items()) or "-"] for r in rs]
    w = [max(len(x[c]) for x in [head] + cells) for c in range(len(head))]
    line = lambda r: "  ".join(x.ljust(w[c]) for c, x in enumerate(r)).rstrip()  # noqa: E731
    return "\n".join([title, line(head), line(["-" * x for x in w])] + [line(r) for r in cells])
