"""The control tick: observe -> mission step -> dispatch -> one TickRecord.

Observe: every capture vehicle's latest telemetry (world frame); a vehicle silent for
`link_timeout`, without a position, excluded or taken out by a fault is inactive, and the
mission re-assigns the rest. A silent one is out for good (it was sent land, and PX4's
failsafe left Offboard); one out but heard is an obstacle at its measured velocity. The
target comes from its `TargetSource` (its own link, or the mocap's filter); a target
silent for `link_timeout` is unknown and the capture UAVs hover (search) until it is back.
Step: the one mission step
(`mission.step.Mission`, as the simulator and the evaluation run it). Dispatch (when the
flight flies): each active capture vehicle its velocity setpoint, a target we fly its
strategy's command. The tick then notes what changed (phases, links, the target, the
geofence, the separation filter, capture) as events of its record.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable

import numpy as np

from gcs.config import GcsConfig
from gcs.flight.tick import Event, TickRecord, frozen
from mission.capture import PHASE_NAMES
from mission.direct import Direct
from mission.evader import (
    evader_command,
    initial_state,
    slew_limited,
    target_kernel,
    waypoint_array,
)
from mission.step import Mission, StepOutput

__all__ = ["Control", "LinkTarget"]

FILTER_EVENT_EVERY = 2.0  # s: at most one (quiet) separation-filter event this often
TIMESYNC_SILENT = 5.0  # s without an answer to TIMESYNC before the operator is told


class LinkTarget:
    """The target's state from its own link (what we fly, or a linked target we watch)."""

    def __init__(self, link, timeout: float) -> None:
        self.link = link
        self.timeout = timeout

    def estimate(self, now: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """(position, velocity, known): unknown once silent for `timeout`."""
        p = self.link.position
        ok = self.link.age(now) <= self.timeout and bool(np.isfinite(p).all())
        return p, self.link.velocity, ok

    def age(self, now: float) -> float:
        """Seconds since the estimate's measurement, its way over the link included (half
        the round trip)."""
        return self.link.age(now) + 0.5 * self.link.link_delay


class Control:
    """Ticks the mission for a flight's links; `tick(...)` returns the TickRecord.

    emit(kind, text, quiet) raises a flight event and returns it; lost(link) is called
    once when a capture vehicle leaves the mission for silence (the flight lands it, in
    case it still hears us: MAVSDK would otherwise keep re-sending its last setpoint)."""

    def __init__(self, cfg: GcsConfig, captures: list, target_link, target_source,
                 fly_target: bool, emit: Callable[..., Event],
                 lost: Callable[..., None]) -> None:
        self.cfg = cfg
        self.captures = captures
        self.target_link = target_link
        self.target_source = target_source
        self.fly_target = fly_target
        self.mission = Mission(cfg.mission, len(captures))
        self._emit = emit
        self._lost = lost
        self.excluded: set[str] = set()  # left out by the operator (--exclude)
        self.faulted: dict[str, str] = {}  # out after a fault (a lost mocap body...): why
        self._kp = cfg.mission.kernel()
        self._tk = target_kernel(cfg.mission.target)
        self._wp = waypoint_array(cfg.mission.target)
        self._tstate = initial_state(self._tk)
        self._evade = Direct(evader_command)  # its arrays: the tick's, of fixed kinds
        self._tcmd: np.ndarray | None = None  # the target's last command (None: not flown)
        self._prev: TickRecord | None = None
        self._target_known: bool | None = None
        self._no_timesync: set[str] = set()  # links said not to answer TIMESYNC
        self._silent: set[str] = set()  # left the mission silent, not heard since
        self._filter_window, self._filter_since = 0, 0.0
        self._captured = False
        self._prev_in = np.zeros(len(captures), bool)  # in the mission last tick (or held)
        self.blind: set[str] = set()  # held now for a state older than the mission's bound
        self.blind_holds = 0  # how often a vehicle (or the target) was held so
        self.blind_ticks = 0  # vehicle-ticks held so
        self._warm_up()

    def _warm_up(self) -> None:
        """Load the compiled step and strategy before the loop, so tick 0 is on time."""
        n = len(self.captures)
        pos = np.stack([np.arange(n, dtype=float) * 3, np.zeros(n), np.full(n, 3.0)], 1)
        self.mission.step(0.0, pos, np.zeros((n, 3)), np.array([0.0, 9, 3]), np.zeros(3))
        evader_command(self._kp, self._tk, np.array([0.0, 9, 3]), np.zeros(3), pos,
                       np.zeros((n, 3)), np.ones(n, bool), self._wp, self._tstate.copy(),
                       np.zeros(3))
        self.mission.reset()

    def set_params(self, params) -> None:
        """New mission parameters (validated) from the next tick on."""
        self.mission.set_params(params)
        self._kp = self.mission.params.kernel()

    def in_mission(self, name: str) -> bool:
        return name not in self.excluded and name not in self.faulted

    # -- one tick ----------------------------------------------------------------------------

    def tick(self, k: int, t: float, now: float, mode: str, send: bool, timing) -> TickRecord:
        """Tick k at mission time t (monotonic `now` its start); `send`: dispatch the
        commands; timing: (lateness, overruns) of the schedule."""
        events: list[Event] = []

        def emit(kind: str, text: str, quiet: bool = False) -> None:
            events.append(self._emit(kind, text, quiet))

        n = len(self.captures)
        samples = [c.sample(now) for c in self.captures]
        pos = np.array([s.position for s in samples]).reshape(n, 3)
        vel = np.array([s.velocity for s in samples]).reshape(n, 3)
        # Silence is judged on the telemetry's age alone: MAVSDK's own "connected" flag
        # flickers when its callback thread falls behind on a busy machine.
        heard = np.array([s.age <= self.cfg.flight.link_timeout for s in samples], bool)
        located = np.isfinite(pos).all(axis=1)
        active = np.array([self.in_mission(s.name) for s in samples], bool) & heard & located
        # What the mission predicts over: a sample's age since its callback, and the link's
        # round trip (the sample's way here, the command's way there).
        ages = np.array([s.age + s.link_delay for s in samples]
                        + [self.target_source.age(now)])
        # Never fly blind: a vehicle whose state is older than the mission can act on
        # safely is held at zero velocity, out of the ring (an obstacle at its velocity),
        # until its state is fresh again (half the bound: no flicker at the edge).
        blind = self._blinded(samples, ages[:n], active, emit)
        active &= ~blind
        oldest = max((x for x, a in zip(ages[:n], active, strict=True) if a), default=0.0)
        # Out of the mission but heard (landing after a fault, back after a silence): an
        # obstacle flying on at its velocity. Silent: where it was last heard, still.
        pos = np.where(active[:, None], pos, np.nan_to_num(pos))
        vel = np.where((active | heard)[:, None], np.nan_to_num(vel), 0.0)
        tpos, tvel, known = self.target_source.estimate(now)
        tpos = np.asarray(tpos, float)
        if not np.isfinite(tpos).all():
            prev = self._prev.target_position if self._prev is not None else np.zeros(3)
            tpos, tvel, known = np.array(prev), np.zeros(3), False
        tsample = self.target_link.sample(now)
        oldest = max(oldest, max(ages[n], tsample.age) if known else 0.0)
        self._note_links(samples, active | blind, known, tsample, now, emit)
        self._prev_in = active | blind
        # A target seen too late: the capture UAVs hover (search) as for a lost one, but
        # it is not lost (a target we fly is held, not landed).
        target_blind = self._target_blinded(known, ages[n], emit)
        seen = known and not target_blind

        if not seen:
            ages[n] = 0.0
        out = self.mission.step(t, pos, vel, tpos, tvel, active=active, target_known=seen,
                                ages=ages)
        commands = np.full((n, 3), np.nan)
        tcmd = np.full(3, np.nan)
        if send:
            for i, c in enumerate(self.captures):
                if active[i]:
                    c.send_velocity(out.commands[i])
                    commands[i] = out.commands[i]
                elif blind[i]:
                    c.send_velocity(_ZERO)
                    commands[i] = _ZERO
            if self.fly_target and target_blind and self.in_mission(self.target_link.name):
                self.target_link.send_velocity(_ZERO)
                tcmd, self._tcmd = _ZERO, None
            elif self.fly_target and known and self.in_mission(self.target_link.name):
                cmd = np.zeros(3)
                self._evade(self._kp, self._tk, np.ascontiguousarray(tpos, float),
                            np.ascontiguousarray(tvel, float), pos, vel, active, self._wp,
                            self._tstate, cmd)
                # Within the target's own acceleration limit, whatever vehicle flies it.
                cmd = slew_limited(self._tcmd if self._tcmd is not None else tvel, cmd,
                                   self._tk.a_max * self._kp.dt)
                self.target_link.send_velocity(cmd)
                tcmd = self._tcmd = cmd
            else:
                self._tcmd = None
        else:  # held: PX4 flies none of these, the mission's prediction must not count them
            self.mission.forget_commands()
            self._tcmd = None
        compute = time.monotonic() - now

        allp = np.vstack([pos[active], tpos])
        min_sep = math.inf
        if len(allp) > 1:
            d = np.linalg.norm(allp[:, None] - allp[None], axis=2)
            min_sep = float(d[_pairs(len(allp))].min())
        self._note_mission(t, out, emit)
        p = self.mission.params.pipeline
        lateness, overruns = timing
        rec = TickRecord(
            k=k, t=t, mono=now, mode=str(mode),
            captures=tuple(c.name for c in self.captures), target=self.target_link.name,
            vehicles=tuple(samples) + (tsample,), positions=frozen(pos),
            velocities=frozen(vel), active=_frozen_bool(active),
            target_position=frozen(tpos), target_velocity=frozen(tvel),
            target_known=bool(seen), out=out, commands=frozen(commands),
            target_command=frozen(tcmd), r_l=float(p.r_l), r_x=float(p.r_x),
            min_separation=min_sep, lateness=float(lateness), compute=compute,
            telemetry_age=float(oldest), overruns=int(overruns), events=tuple(events))
        self._prev = rec
        return rec

    # -- never fly blind ---------------------------------------------------------------------

    def _blinded(self, samples, ages, active, emit) -> np.ndarray:
        """The capture vehicles held this tick for a state older than the mission's
        bound (mission.step.blind_age); tells when one is held and when it is back."""
        bound = self.mission.blind_age
        blind = np.zeros(len(samples), bool)
        for i, (s, age) in enumerate(zip(samples, ages, strict=True)):
            was = s.name in self.blind
            if active[i] and (age > bound or (was and age > bound / 2)):
                blind[i] = True
                if not was:
                    self.blind.add(s.name)
                    self.blind_holds += 1
                    emit("safety", f"{s.name}: telemetry {age * 1e3:.0f} ms old (the mission "
                         f"flies on {bound * 1e3:.0f} ms at most): held at zero velocity, out "
                         "of the ring until it is fresh")
            elif was:
                self.blind.discard(s.name)
                if active[i]:
                    emit("safety", f"{s.name}: telemetry fresh again ({age * 1e3:.0f} ms): "
                         "back in the mission")
        self.blind_ticks += int(blind.sum())
        return blind

    def _target_blinded(self, known: bool, age: float, emit) -> bool:
        bound = self.mission.blind_age
        name = self.target_link.name
        was = name in self.blind
        if known and (age > bound or (was and age > bound / 2)):
            if not was:
                self.blind.add(name)
                self.blind_holds += 1
                emit("safety", f"target {name}: its state is {age * 1e3:.0f} ms old (the "
                     f"mission flies on {bound * 1e3:.0f} ms at most): the capture UAVs "
                     "hover until it is fresh" + (", the target is held" if self.fly_target
                                                  else ""))
            self.blind_ticks += 1
            return True
        if was:
            self.blind.discard(name)
            if known:
                emit("safety", f"target {name}: its state is fresh again: pursuit resumes")
        return False

    # -- what changed ------------------------------------------------------------------------

    def _note_links(self, samples, active, known, tsample, now, emit) -> None:
        """`active`: the vehicles in the mission this tick, held ones (blind) included."""
        prev = self._prev
        if prev is not None:
            for i in np.flatnonzero(self._prev_in & ~active):
                c, s = self.captures[i], samples[i]
                fresh = s.name not in self.faulted and s.name not in self.excluded
                why = (self.faulted[s.name] if s.name in self.faulted else "left out"
                       if s.name in self.excluded else f"silent {s.age:.2f} s"
                       if s.age > self.cfg.flight.link_timeout else "no position")
                emit("link", f"{s.name} left the mission ({why}); re-assigning")
                if fresh:
                    self._leave(c, s, prev.t)
        if self._target_known is not None and known != self._target_known:
            if known:
                emit("link", f"target {tsample.name} seen again: pursuit resumes")
            else:
                emit("link", f"target {tsample.name} lost (silent {tsample.age:.2f} s): "
                     "the capture UAVs hover until it is back")
                if self.fly_target and self.in_mission(self.target_link.name):
                    self._leave(self.target_link, tsample, prev.t)  # flown no more
        self._target_known = bool(known)
        for link, s in zip([*self.captures, self.target_link], [*samples, tsample],
                           strict=True):
            if s.name in self._silent and s.age <= self.cfg.flight.link_timeout:
                self._silent.discard(s.name)
                emit("link", f"{s.name} is heard again: it stays out of the mission (its "
                     "link failed once); landing it")
                self._lost(link, heard=True)
        for link in [*self.captures, self.target_link]:
            if link.name not in self._no_timesync and link.timesync_silent(now) > TIMESYNC_SILENT:
                self._no_timesync.add(link.name)
                emit("link", f"{link.name} does not answer TIMESYNC: its link's delay is "
                     "not measured (its telemetry's age counts from arrival only)")

    def _leave(self, link, sample, t: float) -> None:
        """A vehicle we fly lost mid-flight is out for good (it was sent land, and PX4's
        own failsafe may have left Offboard): landed, silent or not."""
        if sample.age > self.cfg.flight.link_timeout:
            self.faulted[link.name] = f"link silent at {t:.1f} s"
            self._silent.add(link.name)  # landed again once heard
            self._lost(link)
        else:  # heard, but not located (by its telemetry or the mocap)
            self.faulted[link.name] = f"no position at {t:.1f} s"
            self._lost(link, heard=True)

    def _note_mission(self, t: float, out: StepOutput, emit) -> None:
        prev = self._prev.out if self._prev is not None else None
        if prev is not None:
            for i in np.flatnonzero(prev.phase != out.phase):
                emit("phase", f"{self.captures[i].name}: {PHASE_NAMES[prev.phase[i]]} -> "
                     f"{PHASE_NAMES[out.phase[i]]}", quiet=True)
            if out.fenced and not prev.fenced:
                emit("safety", f"geofence holds {out.fenced} vehicle(s) at the fence")
        self._filter_window += out.filtered
        if self._filter_window and t - self._filter_since >= FILTER_EVENT_EVERY:
            emit("safety", f"separation filter corrected {self._filter_window} pair commands "
                 f"in {t - self._filter_since:.1f} s", quiet=True)
            self._filter_window, self._filter_since = 0, t
        elif not self._filter_window:
            self._filter_since = t
        if out.captured and not self._captured:
            self._captured = True
            emit("phase", f"target captured at {out.capture_time:.2f} s")


_ZERO = np.zeros(3)
_ZERO.flags.writeable = False


@functools.cache
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n, 1)


def _frozen_bool(a) -> np.ndarray:
    out = np.array(a, dtype=bool)
    out.flags.writeable = False
    return out
