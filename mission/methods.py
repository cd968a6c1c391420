"""The named methods, baselines and ablations the evaluation compares.

Each is a `MissionParams` override on top of the method preset (`mission.params`), so
every variant runs the one mission step; only its switches differ.

Methods
- `paper`: the paper's method with only the fixes SPEC.md marks [fix]: the game solved by
  the paper's iterative forward/backward RK4 sweeps (GMRES step rule, warm-started), the
  command v + a_p dt, greedy assignment (Algorithm 1), u4 as printed, the smooth step
  and tube term corrected, the target-velocity feed-forward, the safety filter.
- `swarmcap`: ours: the closed-form game, the pursuit command v + a_p * 0.5 s (it reaches
  the saddle-point acceleration through the vehicle's lag), order-preserving (cyclic)
  assignment, even slots in azimuth order, the safety filter; and, for PX4's 0.24 s
  velocity dead time (issue 15): every vehicle's state predicted over its delay with the
  vehicle model (mission.predict), the estimator's velocity bias estimated and flown
  out, a linear tube term, the ring law's velocity followed through a model-based tracker
  (mission.tracker: the LQR of PX4's velocity and attitude loops on the predicted state,
  instead of a velocity-error boost), the target's acceleration fed forward, slots no
  stiffer than 1 m of arc, a 2 m ring (the paper's is 1.5 m: a fleeing target circles
  inside the ring by its own lag, and the gap test allows a third more of that on 2 m)
  grown to 1.2 m of ring per UAV; its separation filter keeps 0.55 m between any two
  vehicles (PX4's goal: no pair under 0.5 m) and allows the target to brake or turn at
  4 m/s^2 toward a UAV closing on it; the other methods keep 2 r_s and take the target
  to keep its velocity.
- `swarmcap-recorded`: `swarmcap` as it flew PX4 SIH in issue 15 (no prediction, the
  paper's 1.5 m ring and tube term, the velocity-error boost k_vel 1.5, lead 0.1 s, the
  filter on the telemetry as it is and keeping 2 r_s): the wobble the vehicle model must
  reproduce.

Baselines (the paper's "Flux Guidance" and "Least Squares" are not specified, so these
are what a user would otherwise reach for; both use swarmcap's ring size, capture test
and filter)
- `pursuit-field`: pure pursuit (full speed at the target) into a potential-field ring
  (radial spring to r_l, circulation, pairwise repulsion to the even-spacing chord).
- `pn-field`: proportional navigation (full speed along the line of sight plus
  N Vc Omega x los, N = 3) into the same potential-field ring.

Ablations (each changes one switch of a method)
- `paper-noff`: `paper` without the target-velocity feed-forward (its command as printed).
- `swarmcap-greedy`: `swarmcap` with greedy instead of order-preserving assignment.
- `paper-cyclic`: `paper` with order-preserving instead of greedy assignment.
- `swarmcap-paper-u4`: `swarmcap` with the paper's spacing term instead of its even
  slots.
- `paper-equalise`: `paper` with the gap-equalising spacing law.
- `swarmcap-current`: `swarmcap` with the ring centred on the current target, not the
  game's prediction.
- `swarmcap-nofilter`, `paper-nofilter`: without the separation safety filter.
- `paper-faithful`: the paper as printed: its law, its RK4 solver, greedy assignment, no
  target-velocity feed-forward, no safety filter, no geofence (only SPEC.md's [fix] of
  u3, without which u3 is undefined at the centreline).
"""

from __future__ import annotations

from typing import Any

from mission.params import MissionParams, from_dict, merge_dicts

# `swarmcap` as the issue-15 PX4 flights flew it (before the delay-robust controller).
RECORDED: dict[str, Any] = {
    "predict": False,
    "bias_tau": 0.0,
    "pipeline": {"r_l": 1.5, "r_c": 4.5, "k3": 2.0, "k_vel": 1.5, "tube": "paper",
                 "deficit_ff": False, "track_q": 0.0,
                 "accel_ff": 0.0, "spacing_arc": 0.0, "ring_spacing": 0.9},
    "game": {"lead": 0.1},
    "safety": {"predicted": False, "separation": 0.0, "obstacle_accel": 0.0},
}

# swarmcap's ring as it flew before the velocity tracker (a `[mission.pipeline]` table):
# PX4's own velocity loop with its drag deficit cancelled, and a 0.7 s acceleration lead
# (all of the target's acceleration).
UNTRACKED_RING: dict[str, Any] = {"track_q": 0.0, "accel_ff": 0.7, "accel_coherence": 0.0}

VARIANTS: dict[str, dict[str, Any]] = {
    "paper": {"method": "paper"},
    "swarmcap": {"method": "swarmcap"},
    "swarmcap-recorded": {"method": "swarmcap", **RECORDED},
    "pursuit-field": {"method": "swarmcap", "pursuit": "pure", "ring": "field"},
    "pn-field": {"method": "swarmcap", "pursuit": "pn", "ring": "field"},
    "paper-noff": {"method": "paper", "pipeline": {"feedforward": False}},
    "swarmcap-greedy": {"method": "swarmcap", "assignment": "greedy"},
    "paper-cyclic": {"method": "paper", "assignment": "cyclic"},
    "swarmcap-paper-u4": {"method": "swarmcap", "pipeline": {"spacing": "paper"}},
    "paper-equalise": {"method": "paper", "pipeline": {"spacing": "equalise"}},
    "swarmcap-current": {"method": "swarmcap", "centre": "current"},
    "swarmcap-nofilter": {"method": "swarmcap", "safety": {"separation_filter": False}},
    "paper-nofilter": {"method": "paper", "safety": {"separation_filter": False}},
    "paper-faithful": {"method": "paper", "pipeline": {"feedforward": False},
                       "safety": {"separation_filter": False, "geofence": False}},
}
MAIN = ("paper", "swarmcap")


def variant_params(name: str, overrides: dict[str, Any] | None = None) -> MissionParams:
    """The parameters of a named variant, with `overrides` (TOML-style keys) on top."""
    if name not in VARIANTS:
        raise ValueError(f"unknown method {name!r} (known: {', '.join(VARIANTS)})")
    return from_dict(merge_dicts(VARIANTS[name], overrides or {}))
