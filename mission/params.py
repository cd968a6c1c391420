"""Mission parameters: every symbol of SPEC.md as declared, validated settings.

`load_params(path)` reads a TOML file whose tables mirror the dataclasses
(`[pipeline]`, `[game]`, `[safety]`, `[capture]`, `[target]`, `[arena]`, plus top-level
`method` and `dt`); unknown keys and out-of-range values are refused with a message
that names the field, its value and the allowed range (mission.declare). A named method
(`method = "paper"`) presets some fields (METHOD_PRESETS) before the file's own values.
`MissionParams.kernel()` flattens the whole set into the named tuple the compiled mission
step reads (`KernelParams`, generated from the declarations).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from mission.declare import SettingError, Settings, build, kernel_type, kernel_values, setting
from mission.game import GameWeights, conjugate_time
from mission.tracker import tracker_gains
from mission.vehicle import VehicleParams

METHODS = ("paper", "swarmcap")
SPACING = ("paper", "equalise", "slots")
ASSIGNMENT = ("greedy", "cyclic")
CENTRE = ("predicted", "current")
SOLVERS = ("riccati", "iterative")
PURSUIT_LAWS = ("game", "pure", "pn")
RING_LAWS = ("pipeline", "field")
TUBE_LAWS = ("paper", "linear")
TARGET_STRATEGIES = ("game", "flee", "straight", "random", "scripted", "still")

ParamError = SettingError  # the refusal of a mission parameter


@dataclass(frozen=True)
class PipelineParams(Settings):
    """Geometry and gains of the closed circular pipeline (SPEC.md section 2)."""

    r_s: float = setting(0.15, unit="m", gt=0, doc="safety radius (pairs stay 2 r_s apart)")
    r_a: float = setting(0.6, unit="m", gt=0, doc="avoidance radius, > r_s")
    r_c: float = setting(5.0, unit="m", gt=0,
                         doc="pursuit -> capture switch, from the ring centre")
    r_l: float = setting(2.0, unit="m", gt=0,
                         doc="ring (centreline) radius (the paper's flight: 1.5)")
    r_x: float = setting(0.5, unit="m", gt=0, doc="tube radius, r_s < r_x < r_l")
    v_max: float = setting(5.0, unit="m/s", gt=0, doc="capture UAV top speed")
    v_e: float = setting(0.5, unit="m/s", gt=0, doc="circulation speed along the ring")
    k1: float = setting(1.0, ge=0, doc="gain of u1, circulation")
    k2: float = setting(3.0, ge=0, doc="gain of u2, avoidance")
    k3: float = setting(0.5, ge=0, doc="gain of u3, back into the tube")
    k4: float = setting(1.0, ge=0, doc="gain of u4, spacing")
    alpha: float = setting(1.5, gt=1, doc="spacing band of the paper's u4")
    spacing: str = setting("slots", choices=SPACING, kernel="index",
                           doc="u4: as printed, linear gap-equalising, or even slots in "
                               "azimuth order")
    spacing_arc: float = setting(1.0, unit="m", ge=0, le=10.0,
                                 doc="slots: the arc over which u4 rises to 1 is at least "
                                     "this long (0: half a slot)")
    k_approach: float = setting(1.5, unit="1/s", gt=0,
                                doc="gain towards the assigned point in the approach")
    approach_arc: float = setting(math.pi / 3, unit="rad", gt=0, le=math.pi,
                                  doc="largest azimuth step of the approach's via point")
    feedforward: bool = setting(True, doc="add the target velocity estimate (SPEC [fix])")
    ring_spacing: float = setting(1.2, unit="m", ge=0, kernel=False,
                                  doc="centreline per UAV: r_l grows with N (0: fixed)")
    k_vel: float = setting(0.0, ge=0, doc="ring phases: cmd += k_vel (cmd - v), 0: off")
    tube: str = setting("linear", choices=TUBE_LAWS, kernel="index",
                        doc="u3: the paper's smooth step, or linear in the offset (1 at "
                            "r_x - r_s)")
    deficit_ff: bool = setting(True,
                               doc="ring phases: add what PX4's predicted velocity "
                                   "integrator lacks against the drag (needs predict; "
                                   "vertical only while track_q > 0)")
    accel_ff: float = setting(0.2, unit="s", ge=0, le=5.0,
                              doc="ring phases: feed the target's acceleration forward, "
                                  "v_target + accel_ff a_target")
    track_q: float = setting(1000.0, ge=0, le=1e4,
                             doc="ring phases: weight of the velocity error in the "
                                 "model-based velocity tracker (mission.tracker; needs "
                                 "predict), 0: off")
    accel_tau: float = setting(0.05, unit="s", gt=0, le=5.0,
                               doc="filter time of the target's acceleration estimate")
    accel_coherence: float = setting(0.4, unit="s", ge=0, le=10.0,
                                     doc="feed forward only the share of the target's "
                                         "acceleration that persisted over this time "
                                         "(‖mean a ‖a‖‖ / mean ‖a‖²), 0: all of it")

    def rules(self):
        yield "r_a", self.r_a > self.r_s, f"must be > r_s ({self.r_s})"
        yield "r_x", self.r_x < self.r_l, f"must be < r_l ({self.r_l})"
        yield "r_x", self.r_x > self.r_s, f"must be > r_s ({self.r_s})"
        yield "r_c", self.r_c > self.r_l + self.r_x, f"must be > r_l + r_x ({self.r_l + self.r_x})"
        yield "v_e", self.v_e < self.v_max, f"must be < v_max ({self.v_max})"


@dataclass(frozen=True)
class GameParams(GameWeights):
    """The pursuit game (SPEC.md section 1): its weights, horizon and solver, and how its
    answer becomes a command."""

    horizon: float = setting(2.0, unit="s", gt=0,
                             doc="receding horizon: time-to-go is always the full horizon")
    grid_dt: float = setting(0.03, unit="s", gt=0, kernel=False,
                             doc="node spacing of the iterative solver's control grid")
    solver: str = setting("riccati", choices=SOLVERS, kernel="index",
                          doc="closed form, or the paper's iterative RK4 sweeps")
    tol: float = setting(1e-6, gt=0, doc="iterative solver: gradient norm to stop at")
    max_iter: int = setting(100, ge=1, doc="iterative solver: iterations per tick")
    lead: float = setting(0.0, unit="s", ge=0,
                          doc="ring centre = target predicted this far ahead")
    accel_time: float = setting(0.5, unit="s", gt=0,
                                doc="pursuit command = v + a_p accel_time, saturated")

    @property
    def weights(self) -> GameWeights:
        return GameWeights(self.s1, self.s2, self.s3, self.rp, self.re)

    @property
    def steps(self) -> int:
        return max(2, round(self.horizon / self.grid_dt))

    def kernel_extra(self) -> dict[str, Any]:
        return {"steps": self.steps}

    def rules(self):
        yield ("s1", self.s1 >= 0, "must be >= 0")
        yield ("s3", self.s3 >= 0, "must be >= 0")
        yield ("s2", self.s2 * self.s2 <= self.s1 * self.s3,
               f"must satisfy s2^2 <= s1*s3 ({self.s1 * self.s3}) so the terminal cost is "
               "positive semi-definite")
        yield ("grid_dt", self.grid_dt <= self.horizon / 2,
               f"must be in (0, horizon/2 = {self.horizon / 2}]")
        yield "lead", self.lead <= self.horizon, f"must be <= horizon ({self.horizon})"
        t_star = conjugate_time(self.weights)
        yield ("horizon", t_star > self.horizon,
               f"must be < {t_star:.4g} s, the conjugate time of these weights (no saddle "
               "point exists beyond it; raise re above rp or shorten the horizon)")


@dataclass(frozen=True)
class SafetyParams(Settings):
    """The separation filter and the geofence on top of either method."""

    separation_filter: bool = setting(True, doc="the control-barrier separation filter")
    separation: float = setting(0.55, unit="m", ge=0,
                                doc="the least distance the filter keeps between any two "
                                    "vehicles, the target included (never below 2 r_s; 0: "
                                    "2 r_s)")
    obstacle_accel: float = setting(4.0, unit="m/s^2", ge=0, le=20.0,
                                    doc="an obstacle the filter cannot steer (the target) "
                                        "may brake or turn toward a UAV closing on it at "
                                        "this much within the UAV's dead time")
    a_max: float = setting(4.5, unit="m/s^2", gt=0,
                           doc="braking the filter and the fence count on")
    tau: float = setting(0.75, unit="s", ge=0,
                         doc="velocity response lag the filter and the fence allow for")
    predicted: bool = setting(True,
                              doc="the filter and the geofence act on each vehicle's state "
                                  "predicted over its delay (mission.predict), not on the "
                                  "telemetry as it is")
    geofence: bool = setting(True, doc="limit commands so vehicles stop inside the arena")
    fence_margin: float = setting(1.0, unit="m", ge=0,
                                  doc="vehicles are held this far inside the arena box")


@dataclass(frozen=True)
class CaptureParams(Settings):
    """The success test (Eq. 1 + even gaps, held) and the phase switches."""

    gap_tolerance: float = setting(0.2, gt=0, lt=1,
                                   doc="every ring gap within +- this of 2 pi / N")
    dwell: float = setting(1.0, unit="s", ge=0, doc="time the condition must hold")
    timeout: float = setting(60.0, unit="s", gt=0, kernel=False,
                             doc="an evaluation episode fails after this")
    hysteresis: float = setting(1.0, unit="m", ge=0,
                                doc="beyond r_c before capture falls back to pursuit")
    detection_radius: float = setting(10.0, unit="m", gt=0,
                                      doc="search -> pursuit when the target is unknown")


@dataclass(frozen=True)
class TargetParams(Settings):
    """The target UAV when we fly or simulate it: its own capability and strategy."""

    v_max: float = setting(2.5, unit="m/s", gt=0, doc="the target's top speed")
    a_max: float = setting(4.0, unit="m/s^2", gt=0, doc="the target's acceleration limit")
    accel_time: float = setting(0.55, unit="s", gt=0, le=5.0,
                                doc="game: command = v + a_e accel_time, a_e within a_max "
                                    "(its own: ~1 / PX4's MPC_XY_VEL_P_ACC, so PX4's P loop "
                                    "realises a_e)")
    strategy: str = setting("game", choices=TARGET_STRATEGIES, kernel="index",
                            doc="how it moves (mission.evader)")
    heading: float = setting(0.0, unit="rad", doc="initial heading of straight and random")
    turn_rate_std: float = setting(0.6, unit="rad/s", ge=0, doc="random walk of random")
    waypoints: tuple[tuple[float, float, float], ...] = setting(
        (), unit="m", kernel=False, doc="scripted: world ENU points flown in a loop")

    def rules(self):
        yield ("waypoints", self.strategy != "scripted" or len(self.waypoints) >= 2,
               'must hold at least 2 points for strategy "scripted"')


@dataclass(frozen=True)
class ArenaParams(Settings):
    """The arena box (world ENU, metres): scenarios, target limits and geofence."""

    lo: tuple[float, float, float] = setting((-10.0, -10.0, 0.5), unit="m",
                                             doc="lower corner")
    hi: tuple[float, float, float] = setting((10.0, 10.0, 5.5), unit="m",
                                             doc="upper corner, >= 2 m above lo on each axis")

    def rules(self):
        for k, axis in enumerate("xyz"):
            yield ("hi", self.hi[k] - self.lo[k] >= 2.0,
                   f"must exceed lo by >= 2 m on {axis} (lo = {list(self.lo)})")


@dataclass(frozen=True)
class MissionParams(Settings):
    """Everything the mission step needs. `method` presets the named variants."""

    method: str = setting("swarmcap", choices=METHODS, kernel=False,
                          doc="the named method whose preset the rest starts from")
    dt: float = setting(0.03, unit="s", gt=0, le=0.2, doc="control period")
    assignment: str = setting("cyclic", choices=ASSIGNMENT, kernel="index",
                              doc="capture points: greedy (Algorithm 1) or order-preserving")
    centre: str = setting("predicted", choices=CENTRE, kernel="index",
                          doc="ring centre: the game's predicted target, or the target")
    pursuit: str = setting("game", choices=PURSUIT_LAWS, kernel="index",
                           doc="pursuit law (baselines: pure pursuit, proportional nav.)")
    ring: str = setting("pipeline", choices=RING_LAWS, kernel="index",
                        doc="ring law (baseline: a potential-field ring)")
    pn_gain: float = setting(3.0, gt=0, doc="navigation constant of pn")
    k_field: float = setting(1.5, unit="1/s", gt=0, doc="radial and repulsion gain of field")
    predict: bool = setting(True,
                            doc="predict each capture UAV over its delay (telemetry age + "
                                "vehicle.delay_h) with the vehicle model (mission.predict)")
    telemetry_age: float = setting(0.02, unit="s", ge=0, le=0.5,
                                   doc="least age of the telemetry the mission acts on "
                                       "(a flight adds what a measurement is older)")
    bias_tau: float = setting(0.5, unit="s", ge=0, le=30.0,
                              doc="estimate each vehicle's velocity-estimate bias (its "
                                  "velocity minus its position's rate) over this time and "
                                  "fly it out (0: off)")
    predict_ahead: float = setting(0.0, unit="s", ge=0, le=1.0,
                                   doc="predict this much further (the last command held)")
    vehicle: VehicleParams = setting(factory=VehicleParams, kernel=False,
                                     doc="the vehicle model the mission predicts with "
                                         "(swarmcap fit --out writes one)")
    pipeline: PipelineParams = setting(factory=PipelineParams)
    game: GameParams = setting(factory=GameParams)
    safety: SafetyParams = setting(factory=SafetyParams)
    capture: CaptureParams = setting(factory=CaptureParams)
    target: TargetParams = setting(factory=TargetParams, kernel=False)
    arena: ArenaParams = setting(factory=ArenaParams)

    @classmethod
    def for_method(cls, method: str, **overrides: Any) -> MissionParams:
        """The named method's preset; `overrides` use the same keys as the TOML file."""
        return from_dict({"method": method, **overrides})

    def sized_for(self, n: int) -> MissionParams:
        """These parameters for a swarm of n: with `ring_spacing` > 0 the ring's radius
        grows to n * ring_spacing / (2 pi) when that is larger than r_l (so that N UAVs
        fit outside each other's avoidance band), r_c by as much, and the velocity-error
        boost k_vel shrinks by r_l / the new radius (measured: at N = 32 the full boost
        unsettles the spacing, 0.97 success against 1.00 at a third of it)."""
        p = self.pipeline
        r_l = n * p.ring_spacing / (2 * math.pi)
        if r_l <= p.r_l:
            return self
        return replace(self, pipeline=replace(p, r_l=r_l, r_c=p.r_c + r_l - p.r_l,
                                              k_vel=p.k_vel * p.r_l / r_l))

    def rules(self):
        sep, p = self.safety.separation, self.pipeline
        yield ("safety.separation", sep < p.r_l - p.r_x,
               f"must be < {p.r_l - p.r_x:g} m, r_l - r_x: the ring's inner edge is that far "
               "from the target")
        if p.ring_spacing > 0:
            yield ("safety.separation", sep < p.ring_spacing,
                   f"must be < pipeline.ring_spacing ({p.ring_spacing:g} m), the ring per "
                   "UAV: neighbours on the ring could not keep it")
        a, m = self.arena, self.safety.fence_margin
        side = min(h - lo for lo, h in zip(a.lo, a.hi, strict=True))
        yield ("safety.fence_margin", m < side / 2,
               f"must be < {side / 2:g} m, half the arena's smallest side (arena "
               f"{list(a.lo)}..{list(a.hi)}): the held box would be empty")

    def kernel_extra(self) -> dict[str, Any]:
        k = tracker_gains(self.vehicle, self.dt, self.pipeline.track_q)
        return dict(zip(("track_kv", "track_ki", "track_kf", "track_kr"), k, strict=True))

    def replace(self, **changes: Any) -> MissionParams:
        """A copy with `changes` (same keys as the TOML file), validated."""
        return from_dict(changes, base=self)

    def kernel(self):
        """The flat KernelParams tuple of the compiled kernels."""
        return kernel_values(self, KernelParams)


KernelParams = kernel_type(MissionParams(), "KernelParams", __name__)

# What each named method changes from the dataclass defaults (which are `swarmcap`'s).
METHOD_PRESETS: dict[str, dict[str, Any]] = {
    "swarmcap": {},
    "paper": {
        "assignment": "greedy",
        "predict": False,
        "bias_tau": 0.0,
        "pipeline": {"r_l": 1.5, "r_c": 4.5, "spacing": "paper", "ring_spacing": 0.0,
                     "k_vel": 0.0, "k3": 2.0,
                     "tube": "paper", "deficit_ff": False, "accel_ff": 0.0,
                     "track_q": 0.0, "spacing_arc": 0.0},
        "game": {"solver": "iterative", "accel_time": 0.03, "lead": 0.1},
        "safety": {"separation": 0.0, "obstacle_accel": 0.0},
    },
}


def merge_dicts(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        nested = isinstance(v, dict) and isinstance(out.get(k), dict)
        out[k] = merge_dicts(out[k], v) if nested else v
    return out


def from_dict(data: Any, base: MissionParams | None = None,
              prefix: str = "") -> MissionParams:
    """Parameters from a nested dict (a parsed TOML file); refused with ParamError.
    Without `base`, the named method's preset comes first."""
    if not isinstance(data, dict):
        raise ParamError(f"parameters: expected a table, got {type(data).__name__}")
    if base is None:
        method = data.get("method", "swarmcap")
        if method not in METHODS:
            raise ParamError(f"{prefix}method = {method!r}: must be one of "
                             f"{', '.join(METHODS)}")
        data = merge_dicts(METHOD_PRESETS[method], data)
        base = MissionParams()
    return build(MissionParams, data, base, prefix)


def read_toml(path: str | Path, error: type[Exception] = ParamError) -> dict[str, Any]:
    """A TOML file's table; `error` says in one line what kept it from being read."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"{path}: cannot be read ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise error(f"{path}: not valid TOML ({e})") from None


def load_params(path: str | Path) -> MissionParams:
    """Parameters from a TOML file (the mission tables of a ground-station config too)."""
    data = read_toml(path)
    try:
        return from_dict(data)
    except ParamError as e:
        raise ParamError(f"{path}: {e}") from None
