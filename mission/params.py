"""Mission parameters: every symbol of SPEC.md as typed, validated dataclasses.

`load_params(path)` reads a TOML file whose tables mirror the dataclasses
(`[pipeline]`, `[game]`, `[safety]`, `[capture]`, `[target]`, `[arena]`, plus top-level
`method` and `dt`); unknown keys and out-of-range values are refused with a message
that names the field, its value and the allowed range. `MissionParams.kernel()` flattens
the whole set into a numba-friendly named tuple for the compiled mission step.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, NamedTuple

from mission.game import GameWeights, conjugate_time

METHODS = ("paper", "swarmcap")
SPACING = ("paper", "equalise", "slots")
ASSIGNMENT = ("greedy", "cyclic")
CENTRE = ("predicted", "current")
SOLVERS = ("riccati", "iterative")
PURSUIT_LAWS = ("game", "pure", "pn")
RING_LAWS = ("pipeline", "field")
TARGET_STRATEGIES = ("game", "flee", "straight", "random", "scripted", "still")


class ParamError(ValueError):
    """A parameter is missing, unknown, of the wrong type or out of range."""


def _check(ok: bool, name: str, value: Any, allowed: str) -> None:
    if not ok:
        raise ParamError(f"{name} = {value!r}: {allowed}")


def _positive(name: str, value: float) -> None:
    _check(math.isfinite(value) and value > 0, name, value, "must be > 0")


def _nonneg(name: str, value: float) -> None:
    _check(math.isfinite(value) and value >= 0, name, value, "must be >= 0")


def _choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    _check(value in allowed, name, value, f"must be one of {', '.join(allowed)}")


@dataclass(frozen=True)
class PipelineParams:
    """Geometry and gains of the closed circular pipeline (SPEC.md section 2)."""

    r_s: float = 0.15  # safety radius
    r_a: float = 0.6  # avoidance radius, > r_s
    r_c: float = 4.5  # pursuit -> capture switch, measured from the ring centre
    r_l: float = 1.5  # centreline radius
    r_x: float = 0.5  # tube radius, < r_l
    v_max: float = 5.0  # capture UAV top speed
    v_e: float = 0.5  # circulation speed along the ring
    k1: float = 1.0
    k2: float = 3.0
    k3: float = 2.0
    k4: float = 1.0
    alpha: float = 1.5  # spacing band of the paper's u4, > 1
    # u4: "paper" (as printed), "equalise" (linear in the neighbour gap difference) or
    # "slots" (towards evenly spaced slots kept in the UAVs' azimuth order)
    spacing: str = "slots"
    k_approach: float = 1.5  # 1/s, gain towards the assigned point in the approach
    approach_arc: float = math.pi / 3  # largest azimuth step of the approach's via point
    feedforward: bool = True  # add the target velocity estimate (SPEC [fix])
    ring_spacing: float = 0.9  # m of centreline per UAV: r_l grows with N (0: fixed r_l)
    # Ring phases (approach, pipeline, captured): cmd += k_vel (cmd - v), measured v;
    # shortens the vehicle's effective velocity lag by 1 + k_vel. 0: off (the paper).
    k_vel: float = 1.5

    def validate(self, prefix: str = "pipeline") -> None:
        for name in ("r_s", "r_a", "r_c", "r_l", "r_x", "v_max", "v_e", "k_approach"):
            _positive(f"{prefix}.{name}", getattr(self, name))
        for name in ("k1", "k2", "k3", "k4", "k_vel"):
            _nonneg(f"{prefix}.{name}", getattr(self, name))
        _check(self.r_a > self.r_s, f"{prefix}.r_a", self.r_a, f"must be > r_s ({self.r_s})")
        _check(self.r_x < self.r_l, f"{prefix}.r_x", self.r_x, f"must be < r_l ({self.r_l})")
        _check(self.r_x > self.r_s, f"{prefix}.r_x", self.r_x, f"must be > r_s ({self.r_s})")
        _check(self.r_c > self.r_l + self.r_x, f"{prefix}.r_c", self.r_c,
               f"must be > r_l + r_x ({self.r_l + self.r_x})")
        _check(self.v_e < self.v_max, f"{prefix}.v_e", self.v_e,
               f"must be < v_max ({self.v_max})")
        _check(self.alpha > 1, f"{prefix}.alpha", self.alpha, "must be > 1")
        _check(0 < self.approach_arc <= math.pi, f"{prefix}.approach_arc", self.approach_arc,
               "must be in (0, pi]")
        _choice(f"{prefix}.spacing", self.spacing, SPACING)
        _nonneg(f"{prefix}.ring_spacing", self.ring_spacing)


@dataclass(frozen=True)
class GameParams:
    """The pursuit game (SPEC.md section 1) and how its answer becomes a command."""

    s1: float = 10.0
    s2: float = 0.0
    s3: float = 0.0
    rp: float = 1.0
    re: float = 4.0
    horizon: float = 2.0  # s, receding: time-to-go is always the full horizon
    grid_dt: float = 0.03  # s, node spacing of the iterative solver's control grid
    solver: str = "riccati"
    tol: float = 1e-6
    max_iter: int = 100
    lead: float = 0.1  # s, ring centre = target predicted this far ahead (latency + tick)
    accel_time: float = 0.5  # s, pursuit command = v + a_p * accel_time, saturated

    @property
    def weights(self) -> GameWeights:
        return GameWeights(self.s1, self.s2, self.s3, self.rp, self.re)

    @property
    def steps(self) -> int:
        return max(2, round(self.horizon / self.grid_dt))

    def validate(self, prefix: str = "game") -> None:
        _nonneg(f"{prefix}.s1", self.s1)
        _nonneg(f"{prefix}.s3", self.s3)
        _check(math.isfinite(self.s2), f"{prefix}.s2", self.s2, "must be finite")
        _check(self.s2 * self.s2 <= self.s1 * self.s3, f"{prefix}.s2", self.s2,
               f"must satisfy s2^2 <= s1*s3 ({self.s1 * self.s3}) so the terminal cost is "
               "positive semi-definite")
        _positive(f"{prefix}.rp", self.rp)
        _positive(f"{prefix}.re", self.re)
        _positive(f"{prefix}.horizon", self.horizon)
        _check(0 < self.grid_dt <= self.horizon / 2, f"{prefix}.grid_dt", self.grid_dt,
               f"must be in (0, horizon/2 = {self.horizon / 2}]")
        _choice(f"{prefix}.solver", self.solver, SOLVERS)
        _positive(f"{prefix}.tol", self.tol)
        _check(isinstance(self.max_iter, int) and self.max_iter >= 1, f"{prefix}.max_iter",
               self.max_iter, "must be an integer >= 1")
        _nonneg(f"{prefix}.lead", self.lead)
        _check(self.lead <= self.horizon, f"{prefix}.lead", self.lead,
               f"must be <= horizon ({self.horizon})")
        _positive(f"{prefix}.accel_time", self.accel_time)
        t_star = conjugate_time(self.weights)
        _check(t_star > self.horizon, f"{prefix}.horizon", self.horizon,
               f"must be < {t_star:.4g} s, the conjugate time of these weights (no saddle point "
               "exists beyond it; raise re above rp or shorten the horizon)")


@dataclass(frozen=True)
class SafetyParams:
    """The separation filter and the geofence on top of either method."""

    separation_filter: bool = True
    a_max: float = 4.5  # m/s^2, braking the filter and fence count on (PX4 fit: 4.73)
    tau: float = 0.75  # s, velocity response lag they allow for (PX4 fit: 0.55 + 0.19)
    geofence: bool = True
    fence_margin: float = 1.0  # m, vehicles are held this far inside the arena box

    def validate(self, prefix: str = "safety") -> None:
        _positive(f"{prefix}.a_max", self.a_max)
        _nonneg(f"{prefix}.tau", self.tau)
        _nonneg(f"{prefix}.fence_margin", self.fence_margin)


@dataclass(frozen=True)
class CaptureParams:
    """The success test (Eq. 1 + even gaps, held) and the phase switches."""

    gap_tolerance: float = 0.2  # every ring gap within +-20 % of 2 pi / N
    dwell: float = 1.0  # s the condition must hold
    timeout: float = 60.0  # s, an episode fails after this
    hysteresis: float = 1.0  # m beyond r_c before capture falls back to pursuit
    detection_radius: float = 10.0  # m, search -> pursuit when the target is unknown

    def validate(self, prefix: str = "capture") -> None:
        _check(0 < self.gap_tolerance < 1, f"{prefix}.gap_tolerance", self.gap_tolerance,
               "must be in (0, 1)")
        _nonneg(f"{prefix}.dwell", self.dwell)
        _positive(f"{prefix}.timeout", self.timeout)
        _nonneg(f"{prefix}.hysteresis", self.hysteresis)
        _positive(f"{prefix}.detection_radius", self.detection_radius)


@dataclass(frozen=True)
class TargetParams:
    """The target UAV when we fly or simulate it."""

    v_max: float = 2.5
    a_max: float = 4.0
    strategy: str = "game"
    heading: float = 0.0  # rad, for "straight"
    turn_rate_std: float = 0.6  # rad/s, for "random"
    waypoints: tuple[tuple[float, float, float], ...] = ()  # for "scripted", world ENU

    def validate(self, prefix: str = "target") -> None:
        _positive(f"{prefix}.v_max", self.v_max)
        _positive(f"{prefix}.a_max", self.a_max)
        _choice(f"{prefix}.strategy", self.strategy, TARGET_STRATEGIES)
        _nonneg(f"{prefix}.turn_rate_std", self.turn_rate_std)
        for i, wp in enumerate(self.waypoints):
            _check(len(wp) == 3 and all(math.isfinite(c) for c in wp),
                   f"{prefix}.waypoints[{i}]", wp, "must be [x, y, z], finite")
        _check(self.strategy != "scripted" or len(self.waypoints) >= 2,
               f"{prefix}.waypoints", list(self.waypoints),
               'must hold at least 2 points for strategy "scripted"')


@dataclass(frozen=True)
class ArenaParams:
    """The arena box (world ENU, metres): scenarios, target limits and geofence."""

    lo: tuple[float, float, float] = (-10.0, -10.0, 0.5)
    hi: tuple[float, float, float] = (10.0, 10.0, 5.5)

    def validate(self, prefix: str = "arena") -> None:
        for name in ("lo", "hi"):
            v = getattr(self, name)
            _check(len(v) == 3 and all(math.isfinite(c) for c in v), f"{prefix}.{name}", v,
                   "must be [x, y, z], finite")
        for k, axis in enumerate("xyz"):
            _check(self.hi[k] - self.lo[k] >= 2.0, f"{prefix}.hi", list(self.hi),
                   f"must exceed lo by >= 2 m on {axis} (lo = {list(self.lo)})")


class KernelParams(NamedTuple):
    """Flat, numba-friendly view of `MissionParams` (enums as ints)."""

    dt: float
    r_s: float
    r_a: float
    r_c: float
    r_l: float
    r_x: float
    v_max: float
    v_e: float
    k1: float
    k2: float
    k3: float
    k4: float
    alpha: float
    spacing: int
    k_approach: float
    approach_arc: float
    feedforward: bool
    k_vel: float
    s1: float
    s2: float
    s3: float
    rp: float
    re: float
    horizon: float
    steps: int
    solver: int
    tol: float
    max_iter: int
    lead: float
    accel_time: float
    assignment: int
    centre: int
    pursuit: int
    ring: int
    pn_gain: float
    k_field: float
    separation_filter: bool
    a_max: float
    tau: float
    geofence: bool
    fence_margin: float
    gap_tolerance: float
    dwell: float
    hysteresis: float
    detection_radius: float
    lo_x: float
    lo_y: float
    lo_z: float
    hi_x: float
    hi_y: float
    hi_z: float


@dataclass(frozen=True)
class MissionParams:
    """Everything the mission step needs. `method` presets the named variants."""

    method: str = "swarmcap"
    dt: float = 0.03
    assignment: str = "cyclic"
    centre: str = "predicted"
    pursuit: str = "game"  # baselines: "pure" pursuit, "pn" proportional navigation
    ring: str = "pipeline"  # baseline: "field", a potential-field ring
    pn_gain: float = 3.0  # navigation constant of "pn"
    k_field: float = 1.5  # 1/s, radial and repulsion gain of the "field" ring
    pipeline: PipelineParams = field(default_factory=PipelineParams)
    game: GameParams = field(default_factory=GameParams)
    safety: SafetyParams = field(default_factory=SafetyParams)
    capture: CaptureParams = field(default_factory=CaptureParams)
    target: TargetParams = field(default_factory=TargetParams)
    arena: ArenaParams = field(default_factory=ArenaParams)

    @classmethod
    def for_method(cls, method: str, **overrides: Any) -> MissionParams:
        """The named method's preset; `overrides` use the same keys as the TOML file."""
        _choice("method", method, METHODS)
        return from_dict({"method": method, **overrides})

    def validate(self) -> MissionParams:
        _choice("method", self.method, METHODS)
        _check(0 < self.dt <= 0.2, "dt", self.dt, "must be in (0, 0.2] s")
        _choice("assignment", self.assignment, ASSIGNMENT)
        _choice("centre", self.centre, CENTRE)
        _choice("pursuit", self.pursuit, PURSUIT_LAWS)
        _choice("ring", self.ring, RING_LAWS)
        _positive("pn_gain", self.pn_gain)
        _positive("k_field", self.k_field)
        for f in fields(self):
            sub = getattr(self, f.name)
            if dataclasses.is_dataclass(sub):
                sub.validate(f.name)
        return self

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
                                              k_vel=p.k_vel * p.r_l / r_l)).validate()

    def replace(self, **changes: Any) -> MissionParams:
        """A copy with `changes` (same keys as the TOML file), validated."""
        return from_dict(changes, base=self)

    def kernel(self) -> KernelParams:
        p, g, s, c, a = self.pipeline, self.game, self.safety, self.capture, self.arena
        return KernelParams(
            dt=self.dt, r_s=p.r_s, r_a=p.r_a, r_c=p.r_c, r_l=p.r_l, r_x=p.r_x,
            v_max=p.v_max, v_e=p.v_e, k1=p.k1, k2=p.k2, k3=p.k3, k4=p.k4, alpha=p.alpha,
            spacing=SPACING.index(p.spacing), k_approach=p.k_approach,
            approach_arc=p.approach_arc, feedforward=bool(p.feedforward), k_vel=p.k_vel,
            s1=g.s1, s2=g.s2, s3=g.s3, rp=g.rp, re=g.re, horizon=g.horizon, steps=g.steps,
            solver=SOLVERS.index(g.solver), tol=g.tol, max_iter=int(g.max_iter), lead=g.lead,
            accel_time=g.accel_time, assignment=ASSIGNMENT.index(self.assignment),
            centre=CENTRE.index(self.centre), pursuit=PURSUIT_LAWS.index(self.pursuit),
            ring=RING_LAWS.index(self.ring), pn_gain=self.pn_gain, k_field=self.k_field,
            separation_filter=bool(s.separation_filter),
            a_max=s.a_max, tau=s.tau, geofence=bool(s.geofence), fence_margin=s.fence_margin,
            gap_tolerance=c.gap_tolerance, dwell=c.dwell, hysteresis=c.hysteresis,
            detection_radius=c.detection_radius,
            lo_x=a.lo[0], lo_y=a.lo[1], lo_z=a.lo[2], hi_x=a.hi[0], hi_y=a.hi[1],
            hi_z=a.hi[2],
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# What each named method changes from the dataclass defaults (which are `swarmcap`'s).
METHOD_PRESETS: dict[str, dict[str, Any]] = {
    "swarmcap": {},
    "paper": {
        "assignment": "greedy",
        "pipeline": {"spacing": "paper", "ring_spacing": 0.0, "k_vel": 0.0},
        "game": {"solver": "iterative", "accel_time": 0.03},
    },
}


def _build(cls: type, data: dict[str, Any], prefix: str, base: Any) -> Any:
    known = {f.name: f for f in fields(cls)}
    changes: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if key not in known:
            raise ParamError(f"{name}: unknown key (allowed: {', '.join(known)})")
        current = getattr(base, key)
        if dataclasses.is_dataclass(current):
            _check(isinstance(value, dict), name, value, "must be a table")
            changes[key] = _build(type(current), value, f"{name}.", current)
        else:
            changes[key] = _coerce(name, value, current)
    return replace(base, **changes)


def _coerce(name: str, value: Any, current: Any) -> Any:
    if isinstance(current, bool):
        _check(isinstance(value, bool), name, value, "must be true or false")
        return value
    if isinstance(current, int):
        _check(isinstance(value, int) and not isinstance(value, bool), name, value,
               "must be an integer")
        return value
    if isinstance(current, float):
        _check(isinstance(value, int | float) and not isinstance(value, bool), name, value,
               "must be a number")
        return float(value)
    if isinstance(current, str):
        _check(isinstance(value, str), name, value, "must be a string")
        return value
    if isinstance(current, tuple):
        _check(isinstance(value, list | tuple), name, value, "must be a list")
        out = []
        for v in value:
            if isinstance(v, list | tuple):
                _check(all(isinstance(c, int | float) for c in v), name, value,
                       "must hold numbers")
                out.append(tuple(float(c) for c in v))
            else:
                _check(isinstance(v, int | float) and not isinstance(v, bool), name, value,
                       "must hold numbers")
                out.append(float(v))
        return tuple(out)
    raise ParamError(f"{name}: cannot be set")


def merge_dicts(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        nested = isinstance(v, dict) and isinstance(out.get(k), dict)
        out[k] = merge_dicts(out[k], v) if nested else v
    return out


def from_dict(data: dict[str, Any], base: MissionParams | None = None) -> MissionParams:
    """Parameters from a nested dict (a parsed TOML file); refused with ParamError."""
    if not isinstance(data, dict):
        raise ParamError(f"parameters: expected a table, got {type(data).__name__}")
    if base is None:
        method = data.get("method", "swarmcap")
        _choice("method", method, METHODS)
        data = merge_dicts(METHOD_PRESETS[method], data)
        base = MissionParams()
    return _build(MissionParams, data, "", base).validate()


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
