"""One simulated PX4 multicopter, without I/O: commander, navigator, battery, dynamics.

The commander copies the PX4 behaviour the ground station has to live with: modes that
cannot run are refused ("Switching to Offboard is currently not available" without a
setpoint younger than COM_OF_LOSS_T; Hold and Return without a global position, which
indoors needs SET_GPS_GLOBAL_ORIGIN); arming is
refused when not ready, when the battery is critical, or when the intended mode cannot
run. Failsafes select their actions by PX4's parameters (sitl.failsafe): losing the
offboard setpoints while armed (COM_OBL_RC_ACT; its manual modes need RC, so NAV_RCL_ACT
decides), the ground station's heartbeat (NAV_DLL_ACT), PX4's own geofence around home
(GF_MAX_HOR_DIST, GF_MAX_VER_DIST, GF_ACTION) and the battery (COM_LOW_BAT_ACT); an
action that cannot run falls back to Land. A failsafe holds until the user selects a mode
or the vehicle disarms. On disarming PX4 returns to the last mode the user chose that
allows arming (its UserModeIntention: after an Offboard flight ended by Land, Offboard),
so arming stays denied until another mode is selected or setpoints stream again.
Return climbs to RTL_RETURN_ALT above home, flies home, descends to RTL_DESCEND_ALT and
lands.

World frame ENU (z up, mission convention); local NED about the spawn point, which is
the EKF origin; times in seconds since boot. `step(dt)` advances everything by dt.

Estimate and truth: with GPS (the default) the estimator is perfect but for its height,
`alt_bias` off the truth (PX4's barometer puts the local origin up to about a metre off
the ground at home). With vision as the
position source (EKF2_GPS_CTRL 0, EKF2_EV_CTRL bit 1; sitl.estimator) every controller
flies on the estimate (`nav_position`, `yaw`) while the physics moves the truth
(`position`, `true_yaw`): a wrong vision pose moves the real vehicle. Without a fresh
vision pose the local position is invalid: modes that need it are refused, arming is
denied, and an armed vehicle descends (PX4's position-loss failsafe: Descend, reported
as Land, with no horizontal control).

Long because PX4's commander is one state machine: its modes, arming checks, failsafes
and the flight they drive are read together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mav

from mission.frames import GRAVITY, enu_to_ned, wrap_pi
from mission.vehicle import (
    EKF_WANDER_STD,
    EKF_WANDER_TAU,
    VehicleModel,
    VehicleParams,
    gust_step_noise,
)
from sitl.estimator import VisionEstimator, rotate_up, vision_mode
from sitl.failsafe import (
    DISARM,
    TERMINATE,
    battery_action,
    data_link_loss_action,
    geofence_action,
    offboard_loss_action,
    severity,
)
from sitl.modes import Mode
from sitl.navigator import Navigator
from sitl.params import ParamStore

__all__ = ["Autopilot", "Setpoint"]

ACCEPTED = mav.MAV_RESULT_ACCEPTED
REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mav.MAV_RESULT_DENIED

INFO, WARNING, CRITICAL = (mav.MAV_SEVERITY_INFO, mav.MAV_SEVERITY_WARNING,
                           mav.MAV_SEVERITY_CRITICAL)

TAKEOFF_CMD_UP = 0.2  # m/s: an upward command above this lifts a landed, armed vehicle
# Modes PX4 never returns to after disarming (mode_req_prevent_arming, and Takeoff).
PREVENTS_ARMING = (Mode.RTL, Mode.LAND, Mode.TAKEOFF)
# PX4's modes that need a global position (failsafe_flags.mode_req_global_position on PX4
# SITL, 2026-03: Mission, Hold, Return); indoors only once the origin is set
GLOBAL_MODES = (Mode.HOLD, Mode.RTL, Mode.MISSION)
LAND_DETECT_S = 0.35  # s resting on the ground, descending or still, before "landed"


@dataclass(frozen=True)
class Setpoint:
    """An offboard setpoint in local NED: position and/or velocity (None = ignored),
    yaw (rad) and yaw rate (rad/s) (None = ignored); body: velocity in the body frame."""

    position: tuple[float, float, float] | None = None
    velocity: tuple[float, float, float] | None = None
    yaw: float | None = None
    yaw_rate: float | None = None
    body: bool = False


class Autopilot:
    """A simulated PX4: call the command methods as MAVLink delivers them, step() at a
    fixed rate, and read the state attributes for telemetry."""

    def __init__(self, spawn, params: ParamStore | None = None,
                 model: VehicleParams | None = None, yaw: float = 0.0,
                 boot_time: float = 1.0, alt_bias: float = 0.0, ekf_wander: bool = False,
                 seed: int | None = None) -> None:
        spawn = np.asarray(spawn, dtype=np.float64)
        if spawn.shape != (3,) or not np.all(np.isfinite(spawn)):
            raise ValueError(f"spawn = {spawn!r}: must be 3 finite numbers (world ENU, m)")
        if not 0.0 <= boot_time <= 120.0:
            raise ValueError(f"boot_time = {boot_time!r}: must be in [0, 120] s")
        self.params = params if params is not None else ParamStore()
        self.spawn = spawn.copy()
        self.ground = float(spawn[2])
        self.home = spawn.copy()
        self.home_version = 0  # incremented whenever home moves (HOME_POSITION is resent)
        self.boot_time = float(boot_time)
        self.model = VehicleModel(model)
        self.model.reset(spawn)
        self.t = 0.0
        self.armed = False
        self.landed = True
        self.user_mode = Mode.HOLD
        self.global_origin: tuple[float, float, float] | None = None
        self.after_disarm = Mode.HOLD  # the user mode PX4 returns to on disarming
        self.failsafe: Mode | str | None = None
        self.alt_bias = float(alt_bias)  # m: the height estimate's error (barometer)
        # With GPS, the velocity estimate's error (world ENU, m/s): an Ornstein-Uhlenbeck
        # process as PX4 SIH's EKF2 showed (ekf_wander), else zero.
        self._wander = np.asarray(EKF_WANDER_STD, float) if ekf_wander else None
        self._wander_tau = np.asarray(EKF_WANDER_TAU, float)
        self._rng = np.random.default_rng(seed)
        self.velocity_error = (self._wander * self._rng.standard_normal(3)
                               if self._wander is not None else np.zeros(3))
        self.home = self.spawn + (0.0, 0.0, self.alt_bias)  # in the estimate's frame
        self.max_height = math.inf  # m above the ground it can climb to (fault: weak)
        self._gf_warned = False
        self.true_yaw = wrap_pi(float(yaw))  # rad, NED heading of the real vehicle
        self.yaw = self.true_yaw  # the estimator's heading, which the controllers use
        self.yaw_rate = 0.0
        self.estimator = VisionEstimator()
        self.estimator.record(0.0, spawn, self.true_yaw)
        self.setpoint: Setpoint | None = None
        self.setpoint_time = -math.inf
        self.gcs_heartbeat_time: float | None = None
        self.battery = 1.0  # remaining fraction
        self.battery_drain = 0.0  # %/s while armed (fault injection)
        self.notices: list[tuple[int, str]] = []  # (severity, text) for STATUSTEXT
        self.cmd = np.zeros(3)  # last velocity command, world ENU
        self.navigator = Navigator(self)
        self._arm_time = 0.0
        self._took_off = False
        self._ground_time = 0.0
        self._landed_time = 0.0
        self._bat_level = 0  # 0 ok, 1 low, 2 critical, 3 emergency

    # ------------------------------------------------------------------ state queries

    @property
    def ready(self) -> bool:
        """Estimator and GPS ready (after boot_time) and some battery left."""
        return self.t >= self.boot_time and self.battery > 0.0

    @property
    def vision_mode(self) -> bool:
        """Position from external vision (EKF2_GPS_CTRL 0, EKF2_EV_CTRL bit 1)."""
        return vision_mode(self.params)

    @property
    def global_ok(self) -> bool:
        """A global position: from GPS, or, on vision, once SET_GPS_GLOBAL_ORIGIN has told
        EKF2 where its origin is (PX4 has none otherwise, and refuses Hold and Return)."""
        return not self.vision_mode or (self.global_origin is not None and self.position_ok)

    def set_global_origin(self, lat: float, lon: float, alt: float) -> None:
        """SET_GPS_GLOBAL_ORIGIN (deg, deg, m AMSL); PX4 takes it when it has no GPS."""
        if self.vision_mode:
            self.global_origin = (float(lat), float(lon), float(alt))

    @property
    def position_ok(self) -> bool:
        """A valid local position estimate: ready, and fusing vision in vision mode."""
        return self.ready and (not self.vision_mode or self.estimator.fusing)

    @property
    def heading_error(self) -> float:
        """Estimated minus true heading (rad): non-zero only with vision yaw."""
        return self.estimator.yaw_error if self.vision_mode else 0.0

    @property
    def nav_position(self) -> np.ndarray:
        """The estimated world ENU position (spawn + local estimate) the controllers use:
        with GPS the truth but for the height estimate's bias (the barometer's: PX4's
        local origin sits up to about a metre off the ground at its home)."""
        if not self.vision_mode:
            return self.position + (0.0, 0.0, self.alt_bias)
        return self.estimator.position(self.spawn, self.position, self.params)

    @property
    def nav_velocity(self) -> np.ndarray:
        """The estimated world ENU velocity: the true one, seen with the estimated heading;
        with GPS, plus the estimate's wander (ekf_wander)."""
        if not self.vision_mode:
            return self.velocity + (0.0 if self.landed else self.velocity_error)
        e = self.heading_error
        return self.velocity if e == 0.0 else rotate_up(self.velocity, -e)

    @property
    def nav_acceleration(self) -> np.ndarray:
        """The estimated world ENU acceleration (the model's), as nav_velocity."""
        acc = self.model.state[0, 3:6]
        e = self.heading_error
        return acc if e == 0.0 else rotate_up(acc, -e)

    @property
    def nav_local_position(self) -> np.ndarray:
        """The estimated local NED position, as LOCAL_POSITION_NED reports it."""
        return enu_to_ned(self.nav_position - self.spawn)

    def nav_ground(self, nav_pos) -> float:
        """The ground's height in the estimate's frame."""
        return self.ground + float(nav_pos[2] - self.position[2])

    @property
    def nav_mode(self) -> Mode:
        """The navigation state, as HEARTBEAT reports it: the failsafe's mode while one
        is active and armed, else the user's intended mode."""
        if self.armed and isinstance(self.failsafe, Mode):
            return self.failsafe
        return self.user_mode

    @property
    def position(self) -> np.ndarray:
        """World ENU position (m)."""
        return self.model.pos[0]

    @property
    def velocity(self) -> np.ndarray:
        """World ENU velocity (m/s)."""
        return self.model.vel[0]

    @property
    def local_position(self) -> np.ndarray:
        """Local NED position about the EKF origin (the spawn point)."""
        return enu_to_ned(self.position - self.spawn)

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if self.landed:
            return mav.MAV_LANDED_STATE_ON_GROUND
        nav = self.nav_mode
        if nav is Mode.TAKEOFF:
            return mav.MAV_LANDED_STATE_TAKEOFF
        if nav is Mode.LAND or (nav is Mode.RTL and self.navigator.rtl_phase == "land"):
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    def offboard_available(self) -> bool:
        """A setpoint younger than COM_OF_LOSS_T has arrived."""
        return (self.setpoint is not None
                and self.t - self.setpoint_time <= self.params["COM_OF_LOSS_T"])

    def can_run(self, mode: Mode) -> bool:
        """Whether PX4 would let the vehicle be in `mode` now."""
        if mode.needs_rc or mode is Mode.MISSION:  # no RC; the mission is always empty
            return False
        if mode is not Mode.LAND and not self.position_ok:  # Land can descend without
            return False
        if mode in GLOBAL_MODES and not self.global_ok:
            return False
        if mode is Mode.OFFBOARD:
            return self.ready and self.offboard_available()
        return self.ready

    def arming_denied(self) -> str | None:
        """Why arming is refused now, or None if it is allowed."""
        if not self.ready:
            return "Arming denied: Resolve system health failures first"
        if not self.position_ok:
            return "Arming denied: no local position"
        if self.battery <= self.params["BAT_CRIT_THR"]:
            return "Arming denied: battery critically low"
        if not self.landed:
            return "Arming denied: vehicle not landed"
        if not self.can_run(self.user_mode):
            return f"Arming denied: {self.user_mode.label} mode not available"
        return None

    # ------------------------------------------------------------------- commands

    def notify(self, severity: int, text: str) -> None:
        self.notices.append((severity, text[:50]))

    def arm(self, force: bool = False) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM(1): a MAV_RESULT."""
        if self.armed:
            return ACCEPTED
        reason = None if force else self.arming_denied()
        if reason is not None:
            self.notify(CRITICAL, reason)
            return REJECTED
        self.armed = True
        self._arm_time = self.t
        self._took_off = False
        self._landed_time = self.t
        self.failsafe = None
        self.navigator.reset()
        self.home = self.nav_position.copy()  # PX4 sets home on arming
        self.home_version += 1
        self.notify(INFO, "Armed by external command")
        return ACCEPTED

    def disarm(self, force: bool = False) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM(0); force (21196) also in the air, motors off."""
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            self.notify(CRITICAL, "Disarming denied: not landed")
            return DENIED
        self._disarm("Disarmed by external command")
        return ACCEPTED

    def set_mode(self, mode: Mode) -> int:
        """A mode change request (DO_SET_MODE and the mode commands)."""
        if not self.can_run(mode):
            self.notify(CRITICAL, f"Switching to {mode.label} is currently not available")
            return REJECTED
        if self.failsafe is not None:
            self.notify(INFO, "Failsafe cleared by mode change")
        self.failsafe = None  # the user takes over
        self.user_mode = mode
        if mode not in PREVENTS_ARMING:
            self.after_disarm = mode  # PX4's UserModeIntention
        self.navigator.reset()  # re-enter, even the same mode
        return ACCEPTED

    def takeoff(self, altitude_amsl: float = math.nan, ref_alt: float = 0.0) -> int:
        """MAV_CMD_NAV_TAKEOFF: climb to altitude_amsl (NaN: MIS_TAKEOFF_ALT above the
        ground) and hold there; ref_alt is the AMSL altitude of the world origin."""
        result = self.set_mode(Mode.TAKEOFF)
        if result == ACCEPTED:
            pos = self.nav_position
            ground = self.nav_ground(pos)
            up = (ground + self.params["MIS_TAKEOFF_ALT"] if math.isnan(altitude_amsl)
                  else altitude_amsl - ref_alt)
            self.navigator.take_off_to(np.array([pos[0], pos[1], max(up, ground + 0.5)]))
        return result

    def offboard_setpoint(self, sp: Setpoint) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: recorded in any mode, flown in Offboard."""
        self.setpoint = sp
        self.setpoint_time = self.t

    def set_home(self, enu) -> None:
        """MAV_CMD_DO_SET_HOME."""
        self.home = np.asarray(enu, dtype=np.float64).copy()
        self.home_version += 1

    # ------------------------------------------------------------------ stepping

    def step(self, dt: float) -> None:
        """Advance by dt (s): commander checks, navigation, dynamics, yaw, battery."""
        if not dt > 0.0:
            raise ValueError(f"dt = {dt!r}: must be > 0")
        self.t += dt
        self.estimator.update(self.t, self.params)
        self._check_failsafes()
        self._auto_disarm()
        if self.armed:
            self.cmd = self.navigator.command()
            self._fly(dt)
        else:
            self.cmd = np.zeros(3)
            self._fall(dt)
        self._turn(dt)
        self._drain(dt)
        self.estimator.record(self.t, self.position, self.true_yaw)

    def vision_sample(self, stamp: float | None, pos_ned, yaw: float | None = None) -> bool:
        """A vision pose (VISION_POSITION_ESTIMATE / ODOMETRY): stamp in s of autopilot
        time (None: unknown), local NED position (m), NED yaw (rad, None: none)."""
        was = self.estimator.fusing
        ok = self.estimator.sample(self.t, stamp, pos_ned, yaw, self.params)
        if ok and not was and self.estimator.fusing and self.vision_mode and self.armed:
            self.notify(INFO, "EKF: vision position fusion resumed")
        self.yaw = wrap_pi(self.true_yaw + self.heading_error)
        return ok

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.failsafe = None
        self.navigator.reset()
        # PX4 returns to the last mode the user chose that allows arming (after an
        # Offboard flight ended by Land or a failsafe: Offboard, which refuses to arm
        # without setpoints).
        self.user_mode = self.after_disarm
        self.notify(INFO, text)

    def _trigger(self, action: Mode | str, why: str, label: str | None = None) -> None:
        """Latch a failsafe action unless an equal or worse one is active."""
        if isinstance(action, Mode) and action is not Mode.LAND and not self.can_run(action):
            action = Mode.LAND  # PX4 falls through to what can run (Return without GPS)
        if self.failsafe is not None and severity(self.failsafe) >= severity(action):
            return
        if label is None:
            label = action.label if isinstance(action, Mode) else action.capitalize()
        self.notify(CRITICAL, f"Failsafe: {why}, triggering {label}")
        if action in (DISARM, TERMINATE):
            self._disarm(f"Disarmed by failsafe ({action})")
            return
        self.failsafe = action

    def _check_failsafes(self) -> None:
        if not self.armed:
            return
        p = self.params
        if self.vision_mode and not self.position_ok:
            self._trigger(Mode.LAND, "no local position", "Descend")
        if self.user_mode is Mode.OFFBOARD and not self.offboard_available():
            self._trigger(offboard_loss_action(p), "no offboard signal")
        dll = data_link_loss_action(p)
        if (dll is not None and self.gcs_heartbeat_time is not None
                and self.t - self.gcs_heartbeat_time > p["COM_DL_LOSS_T"]
                and self.nav_mode is not Mode.LAND):  # PX4 ignores it while landing
            self._trigger(dll, "data link lost")
        self._check_geofence()
        level = (3 if self.battery <= p["BAT_EMERGEN_THR"] else
                 2 if self.battery <= p["BAT_CRIT_THR"] else
                 1 if self.battery <= p["BAT_LOW_THR"] else 0)
        if level > self._bat_level:
            self._bat_level = level
            text = ("", "Low battery level", "Critical battery level",
                    "Emergency battery level")[level]
            action = battery_action(level, p)
            if action is None:
                self.notify(WARNING if level == 1 else CRITICAL, text)
            else:
                self._trigger(action, text.lower())

    def _check_geofence(self) -> None:
        """PX4's own geofence: GF_MAX_HOR_DIST / GF_MAX_VER_DIST from home (needs a global
        position, so not in vision mode); a breach triggers GF_ACTION."""
        p = self.params
        if self.vision_mode or self.landed:
            return
        d = self.nav_position - self.home
        hor, ver = math.hypot(d[0], d[1]), d[2]
        out = ((p["GF_MAX_HOR_DIST"] > 0 and hor > p["GF_MAX_HOR_DIST"])
               or (p["GF_MAX_VER_DIST"] > 0 and ver > p["GF_MAX_VER_DIST"]))
        if not out:
            self._gf_warned = False
            return
        action = geofence_action(p)
        if action is None:
            if not self._gf_warned and int(p["GF_ACTION"]) == 1:
                self.notify(WARNING, "Geofence: maximum distance from home reached")
            self._gf_warned = True
            return
        self._trigger(action, "geofence breached")

    def _auto_disarm(self) -> None:
        if not (self.armed and self.landed):
            return
        p = self.params
        if self._took_off:
            delay = p["COM_DISARM_LAND"]
            if delay > 0 and self.t - self._landed_time >= delay:
                self._disarm("Disarmed by landing")
        else:
            delay = p["COM_DISARM_PRFLT"]
            if delay > 0 and self.t - self._arm_time >= delay:
                self._disarm("Disarmed: no takeoff after arming")

    def _fly(self, dt: float) -> None:
        """Motors on: the calibrated velocity response, with the ground as a floor."""
        m = self.model
        if self.landed:
            if self.cmd[2] <= TAKEOFF_CMD_UP:
                self._rest()
                return
            self.landed = False
            self._took_off = True
            self._ground_time = 0.0
        e = self.heading_error  # the command is flown in the estimator's frame
        if self._wander is not None and not self.vision_mode:
            self._wander_step(dt)
            # PX4 regulates its estimate: the true velocity settles at command - error
            m.step(self.cmd - self.velocity_error, dt)
        else:
            m.step(self.cmd if e == 0.0 else rotate_up(self.cmd, e), dt)
        pos, vel = m.pos[0], m.vel[0]
        if pos[2] > self.ground + self.max_height:  # too weak to climb higher
            pos[2] = self.ground + self.max_height
            vel[2] = min(vel[2], 0.0)
        if pos[2] <= self.ground + 0.02:
            if pos[2] < self.ground:
                pos[2] = self.ground
                if vel[2] < 0.0:
                    vel[2] = 0.0
                    m.state[0, 2] = max(m.state[0, 2], 0.0)
                    m.state[0, 5] = max(m.state[0, 5], 0.0)
            nav = self.nav_velocity  # PX4's land detector reads the estimate
            still = math.sqrt(nav @ nav) < 0.3 and self.cmd[2] <= TAKEOFF_CMD_UP
            # ... and, on vision, needs it: landed blind (vision lost) PX4 stays armed on
            # the floor until the poses are back (PX4 SITL, SIH: minutes, never disarmed)
            still = still and (not self.vision_mode or self.estimator.fusing)
            self._ground_time = self._ground_time + dt if still else 0.0
            if self._ground_time >= LAND_DETECT_S:
                self.landed = True
                self._landed_time = self.t
                self._rest()
        else:
            self._ground_time = 0.0

    def _wander_step(self, dt: float) -> None:
        """The estimate's error over dt (exact Ornstein-Uhlenbeck step)."""
        gust_step_noise(self.velocity_error[None], dt, self._wander, self._wander_tau,
                        self._rng.standard_normal((1, 3)))

    def _rest(self) -> None:
        m = self.model
        m.pos[0, 2] = self.ground
        m.vel[:] = 0.0
        m.state[:] = 0.0

    def _fall(self, dt: float) -> None:
        """Motors off: free fall until the ground."""
        if self.landed:
            return
        m = self.model
        m.state[:] = 0.0
        m.vel[0, 2] -= GRAVITY * dt
        m.pos[0] += m.vel[0] * dt
        if m.pos[0, 2] <= self.ground:
            self.landed = True
            self._landed_time = self.t
            self._rest()

    def _turn(self, dt: float) -> None:
        """Yaw: PX4's heading P loop (MC_YAW_P 2.8) within MPC_YAWRAUTO_MAX."""
        rate = 0.0
        sp = self.setpoint
        if self.armed and not self.landed and self.nav_mode is Mode.OFFBOARD and sp:
            max_rate = math.radians(self.params["MPC_YAWRAUTO_MAX"])
            if sp.yaw is not None:
                rate = 2.8 * wrap_pi(sp.yaw - self.yaw)
            elif sp.yaw_rate is not None:
                rate = sp.yaw_rate
            rate = min(max(rate, -max_rate), max_rate)
        self.yaw_rate = rate
        self.true_yaw = wrap_pi(self.true_yaw + rate * dt)
        self.yaw = wrap_pi(self.true_yaw + self.heading_error)

    def _drain(self, dt: float) -> None:
        if self.armed and self.battery_drain > 0.0:
            self.battery = max(0.0, self.battery - self.battery_drain / 100.0 * dt)
        if self.battery <= 0.0 and self.armed and not self.landed:
            self._trigger(Mode.LAND, "battery empty")
