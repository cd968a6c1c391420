"""The stand-in held to PX4: one scenario's figures from a flight on real PX4 and from one on
our simulated vehicles (`swarmcap sitl`), side by side, judged against stated tolerances.

The figures of a recording (`flight_figures`): when the target was captured, the ring's
wobble after it (the median UAV's), the closest pair, the telemetry's age, and the
horizontal velocity response of the vehicle model fitted to the flight (`swarmcap fit`,
its horizontal constants): the time to half of a 1 m/s step and the velocity 1 s and 3 s
after it. A fit's parameters trade off against each other (gain against lag); the step
response they give is what the mission feels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gcs.analysis.fit import fit_recordings
from gcs.log.metrics import pair_distances
from gcs.log.reader import read_recording
from mission.vehicle import VehicleModel, VehicleParams

__all__ = ["FIGURES", "Tolerance", "compare", "flight_figures", "sitl_tolerances",
           "step_response"]

FIGURES = ("capture_time_s", "ring_wobble_m", "closest_pair_m", "telemetry_age_p99_ms",
           "step_t50_s", "step_v1_mps", "step_v3_mps")


def step_response(params: VehicleParams, dt: float = 0.002) -> tuple[float, float, float]:
    """(time to 50 %, s; velocity after 1 s and after 3 s, m/s) of the east velocity after
    a 1 m/s step command from hover. PX4's velocity loop rises fast to ~70 % (P against
    drag), then its integrator closes the rest over seconds."""
    m = VehicleModel(params)
    m.reset([[0.0, 0.0, 3.0]])
    v = np.empty(int(3.0 / dt))
    for k in range(len(v)):
        m.step([[1.0, 0.0, 0.0]], dt)
        v[k] = m.vel[0, 0]
    half = np.flatnonzero(v >= 0.5)
    return (float((half[0] + 1) * dt) if len(half) else math.nan,
            float(v[int(1.0 / dt) - 1]), float(v[-1]))


def flight_figures(path, until: float | None = None, fit_vehicles: list[str] | None = None
                   ) -> dict[str, float]:
    """The figures of the recording at `path`, its ticks up to wall-clock `until` (epoch s;
    None: all). The fit uses `fit_vehicles` (default: the capture UAVs the window kept in
    the mission throughout)."""
    rec = read_recording(path)
    wall = rec.wall * 1e-9
    keep = np.array([m == "flying" for m in rec.mode], bool)  # the mission, not the landing
    if until is not None:
        keep &= wall <= until
    cap = np.flatnonzero(rec.captured & keep)
    out = {"capture_time_s": float(rec.t[cap[0]]) if len(cap) else math.nan}
    wobble = math.nan
    if len(cap):
        k = keep & (wall >= wall[cap[0]] + 2.0)
        d = np.linalg.norm(rec.position[k, :rec.n] - rec.position[k, rec.n:], axis=2)
        d = np.where(rec.active[k], d, np.nan)
        # the median UAV's: the worst one is the one the geofence held, when it did
        wobble = float(np.nanmedian(np.nanstd(d, axis=0))) if k.sum() > 10 else math.nan
    out["ring_wobble_m"] = wobble
    _, pd = pair_distances(rec)
    out["closest_pair_m"] = float(np.nanmin(pd[keep])) if np.isfinite(pd[keep]).any() \
        else math.nan
    age = rec.telemetry_age_ms[keep]
    age = age[np.isfinite(age)]
    out["telemetry_age_p99_ms"] = float(np.percentile(age, 99)) if len(age) else math.nan
    names = fit_vehicles or [c for i, c in enumerate(rec.captures)
                             if rec.active[keep, i].all()]
    fitted = fit_recordings([path], vehicles=names, vertical=()).fitted  # horizontal only
    out["step_t50_s"], out["step_v1_mps"], out["step_v3_mps"] = step_response(fitted)
    return out


@dataclass(frozen=True)
class Tolerance:
    """How far the simulated vehicles' figure may be from PX4's: `rel` of PX4's value or
    `abs` in the figure's unit, whichever is larger; `why` says where the bound comes
    from."""

    rel: float
    abs: float
    why: str

    def allowed(self, px4: float) -> float:
        return max(self.rel * abs(px4), self.abs)


def sitl_tolerances() -> dict[str, Tolerance]:
    """The bounds the simulated vehicles are held to, from PX4 against itself: 4 + 1, the
    game target, from the harness's start places, on PX4 SITL (SIH) here
    (benchmarks/bench_standin.py, 3 + 3 flights, and the PX4 tier's flights; the README has
    the table). A single flight of each is compared, so each bound covers PX4's own
    spread over flights."""
    return {
        "capture_time_s": Tolerance(0.3, 1.5, "PX4 4.3-5.9 s over 5 flights from the same "
                                    "start (the game target reacts to tens of ms)"),
        "ring_wobble_m": Tolerance(0.0, 0.06, "PX4 0.034-0.057 m (median UAV), its "
                                   "estimate's noise (SIH's GPS into EKF2) in it; the "
                                   "stand-in, without it by default, 0.008-0.012 m"),
        "closest_pair_m": Tolerance(0.6, 0.6, "decided in the approach: PX4 0.95-1.51 m "
                                    "over 3 flights"),
        "telemetry_age_p99_ms": Tolerance(0.0, 15.0, "both stream LOCAL_POSITION_NED at "
                                          "50 Hz: PX4 20.8-23.3 ms"),
        "step_t50_s": Tolerance(0.0, 0.12, "the fit from one flight: PX4 0.65-0.77 s"),
        "step_v1_mps": Tolerance(0.0, 0.08, "the fit from one flight: PX4 0.61-0.67 m/s"),
        "step_v3_mps": Tolerance(0.0, 0.10, "the fit from one flight: PX4 0.75-0.83 m/s"),
    }


def compare(px4: dict[str, float], sim: dict[str, float],
            tolerances: dict[str, Tolerance]) -> list[dict]:
    """One row per figure: PX4's, the simulated vehicles', the allowed difference, ok."""
    rows = []
    for name, tol in tolerances.items():
        a, b = px4[name], sim[name]
        allowed = tol.allowed(a)
        ok = (math.isnan(a) and math.isnan(b)) or abs(a - b) <= allowed
        rows.append({"figure": name, "px4": a, "sim": b, "allowed": round(allowed, 4),
                     "ok": bool(ok), "why": tol.why})
    return rows
