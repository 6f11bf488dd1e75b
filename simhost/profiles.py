"""Autopilot behaviour profiles (ArduPilot Copter, PX4) on a virtual clock.

A profile is the part of an autopilot a companion computer talks to: modes, arming, take-off,
setpoint handling and failsafes, with the MAV_RESULT codes each autopilot answers. It is pure:
every method takes the time ``t`` [s] explicitly, and :meth:`Profile.control` turns the state into
the velocity setpoint the kinematic vehicle tracks. Texts the autopilot would send as STATUSTEXT
accumulate in ``events`` for the MAVLink layer to drain.

Modelled from the autopilots' documentation and sources:

- ArduPilot Copter: custom modes (GUIDED = 4), MAV_CMD_COMPONENT_ARM_DISARM answered FAILED while
  pre-arm checks fail, MAV_CMD_NAV_TAKEOFF needed in GUIDED before it moves (FAILED if disarmed,
  not GUIDED or already flying), a velocity target holds for GUID_TIMEOUT = 3 s then the vehicle
  stops, auto-disarm DISARM_DELAY = 10 s after arming if it never took off. SET_MODE is acked
  with command id 11 (the message id), as ArduPilot does.
- PX4: custom_mode = main_mode << 16 | sub_mode << 24; OFFBOARD (main 6) is TEMPORARILY_REJECTED
  ("Switching to Offboard is currently not available") unless setpoints arrived within
  COM_OF_LOSS_T; in OFFBOARD, setpoint loss > COM_OF_LOSS_T = 1 s -> Hold (AUTO.LOITER); arming is
  TEMPORARILY_REJECTED while preflight checks fail; COM_DISARM_PRFLT = 10 s auto-disarm;
  COM_OBL_RC_ACT = 4 makes the offboard loss land instead.

Setpoints arrive decoded (:mod:`simhost.setpoints`) and are flown by :meth:`Profile._track`:
position by a position controller at the profile's speed and acceleration limits (ArduPilot
WPNAV_SPEED / _UP / _DN / WPNAV_ACCEL, PX4 MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_UP / _DN / MPC_ACC_HOR),
velocity and acceleration as feed-forward, yaw and yaw rate on a heading state. Every limit and
failsafe time is read from the profile's parameter table (:mod:`simhost.params`) when used, so a
ground station's PARAM_SET takes effect at once. ArduPilot's GCS failsafe (FS_GCS_ENABLE,
FS_GCS_TIMEOUT) watches the HEARTBEATs of ground stations and lands (the model has no RTL).
Divergences kept on purpose: a velocity setpoint is not clipped to the position controller's
speeds (only the vehicle's own max speed), and with neither yaw nor yaw rate the heading holds
(ArduPilot would apply WP_YAW_BEHAVIOR).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from cgvf.types import FloatArray

from .params import ARDUPILOT_PARAMS, PX4_PARAMS, ParamSpec, defaults
from .setpoints import Target
from .vehicle import position_hold_velocity

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
TAKEOFF = mavlink.MAV_LANDED_STATE_TAKEOFF
LANDING = mavlink.MAV_LANDED_STATE_LANDING

FORCE_DISARM_MAGIC = 21196  # param2 of ARM_DISARM that forces a disarm in flight (both autopilots)
CLIMB_RATE_M_S = 2.5  # take-off climb of both profiles (ArduPilot WPNAV_SPEED_UP default; PX4 alike)
LAND_RATE_M_S = 1.0
POSITION_GAIN_1_S = 1.0
ABSURD_SPEED_M_S = 1000.0  # a setpoint above this is corrupt, not fast
ABSURD_DISTANCE_M = 1.0e6

ARDUPILOT_MODES = {"STABILIZE": 0, "ALT_HOLD": 2, "GUIDED": 4, "LOITER": 5, "LAND": 9, "BRAKE": 17}

PX4_MAIN_MANUAL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = 1, 3, 4, 6
PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_LAND = 2, 3, 6


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's custom_mode word of HEARTBEAT: main_mode in bits 16-23, sub_mode in bits 24-31."""
    return (main_mode << 16) | (sub_mode << 24)


PX4_MODES = {
    "MANUAL": px4_custom_mode(PX4_MAIN_MANUAL),
    "POSCTL": px4_custom_mode(PX4_MAIN_POSCTL),
    "OFFBOARD": px4_custom_mode(PX4_MAIN_OFFBOARD),
    "AUTO.TAKEOFF": px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_TAKEOFF),
    "AUTO.LOITER": px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER),
    "AUTO.LAND": px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LAND),
}


YAW_GAIN_1_S = 2.0


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi


@dataclass
class Setpoint:
    """The latest accepted setpoint (SET_POSITION_TARGET_LOCAL_NED or _GLOBAL_INT, decoded) and
    when it arrived [s since boot]."""

    target: Target
    t_received: float

    @property
    def kind(self) -> str:
        """What the target sets: "velocity", "position", "position+velocity", "acceleration", ..."""
        return self.target.kind


@dataclass(frozen=True)
class Limits:
    """What a position setpoint is flown with: horizontal and vertical speeds [m/s], horizontal
    acceleration [m/s^2], yaw rate [rad/s]."""

    speed_xy_m_s: float
    speed_up_m_s: float
    speed_down_m_s: float
    accel_xy_m_s2: float
    yaw_rate_rad_s: float


def position_velocity(
    target_ned_m: FloatArray, pos_ned_m: FloatArray, feed_forward_ned_m_s: FloatArray, limits: Limits
) -> FloatArray:
    """Velocity of a position controller flying to ``target_ned_m`` with the autopilot's limits.

    Horizontally v = min(k d, sqrt(2 a d), v_max) towards the target (k = POSITION_GAIN_1_S; the
    square root brakes in time at acceleration a), plus the velocity feed-forward; vertically
    k (z_target - z) plus feed-forward; the result is capped at the horizontal and up / down speeds.
    """
    error = np.asarray(target_ned_m, dtype=np.float64) - np.asarray(pos_ned_m, dtype=np.float64)
    distance_xy = float(np.hypot(error[0], error[1]))
    vel = np.array(feed_forward_ned_m_s, dtype=np.float64)
    if distance_xy > 0:
        speed = min(
            POSITION_GAIN_1_S * distance_xy,
            math.sqrt(2 * limits.accel_xy_m_s2 * distance_xy),
            limits.speed_xy_m_s,
        )
        vel[:2] += error[:2] / distance_xy * speed
    vel[2] += POSITION_GAIN_1_S * error[2]
    speed_xy = float(np.hypot(vel[0], vel[1]))
    if speed_xy > limits.speed_xy_m_s:
        vel[:2] *= limits.speed_xy_m_s / speed_xy
    vel[2] = min(max(vel[2], -limits.speed_up_m_s), limits.speed_down_m_s)
    return vel


@dataclass
class Profile:
    """State and answers shared by both autopilots; subclasses set the autopilot-specific rules.

    Parameters
    ----------
    prearm_delay_s : float
        Virtual time after boot during which arming is refused (EKF / preflight checks settling).
    max_speed_m_s : float
        The vehicle's own speed cap [m/s] (the physics clips at it too).
    velocity_lag_s : float
        Time constant of the vehicle's velocity loop [s]; an acceleration setpoint is flown as the
        velocity command v + tau a, which gives dv/dt = a through that lag.
    """

    prearm_delay_s: float = 1.0
    max_speed_m_s: float = 15.0
    velocity_lag_s: float = 0.1
    armed: bool = False
    custom_mode: int = 0
    landed_state: int = ON_GROUND
    takeoff_alt_m: float = 0.0
    arm_time_s: float = -math.inf
    setpoint: Setpoint | None = None
    last_setpoint_s: float = -math.inf
    events: list[tuple[int, str]] = field(default_factory=list)
    rejected: Counter[str] = field(default_factory=Counter)
    params: dict[str, float] = field(default_factory=dict)
    param_table: tuple[ParamSpec, ...] = ()
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    last_gcs_heartbeat_s: float = -math.inf

    autopilot: int = mavlink.MAV_AUTOPILOT_GENERIC
    name: str = "generic"

    # -- answers -----------------------------------------------------------------------------
    def say(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (MAV_SEVERITY_*, at most 50 characters on the wire)."""
        self.events.append((severity, text))

    def reject(self, reason: str, text: str) -> None:
        """Count a rejected input by reason and tell it in a STATUSTEXT, once per reason per burst."""
        self.rejected[reason] += 1
        if self.rejected[reason] in (1, 10, 100, 1000) or self.rejected[reason] % 10000 == 0:
            self.say(mavlink.MAV_SEVERITY_WARNING, text)

    def heartbeat_fields(self) -> tuple[int, int, int]:
        """(base_mode, custom_mode, system_status) for HEARTBEAT."""
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return base, self.custom_mode, status

    def mode_name(self) -> str:
        """Human name of the current custom mode."""
        return f"MODE({self.custom_mode})"

    def command(self, command: int, params: tuple[float, ...], t: float) -> int:
        """Answer a COMMAND_LONG / COMMAND_INT; returns MAV_RESULT. ``params`` has 7 entries."""
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if params[0] == 1.0:
                return self._arm(t)
            if params[0] == 0.0:
                return self._disarm(t, force=params[1] == FORCE_DISARM_MAGIC)
            return DENIED
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            return self.set_mode(int(params[0]) if math.isfinite(params[0]) else 0, params[1:3], t)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(params, t)
        if command == mavlink.MAV_CMD_NAV_LAND:
            if self.landed_state == ON_GROUND:
                return FAILED
            self._enter_land()
            return ACCEPTED
        return UNSUPPORTED

    def set_mode(self, base_mode: int, mode_params: tuple[float, ...], t: float) -> int:
        """MAV_CMD_DO_SET_MODE / SET_MODE; ``mode_params`` = (param2, param3) of the command."""
        raise NotImplementedError

    def set_mode_ack_command(self) -> int:
        """Command id put in the COMMAND_ACK answering a SET_MODE *message*."""
        return mavlink.MAV_CMD_DO_SET_MODE

    def _arm(self, t: float) -> int:
        raise NotImplementedError

    def _takeoff(self, params: tuple[float, ...], t: float) -> int:
        raise NotImplementedError

    def _enter_land(self) -> None:
        raise NotImplementedError

    def _disarm(self, t: float, force: bool) -> int:
        if not self.armed:
            return ACCEPTED
        if self.landed_state != ON_GROUND and not force:
            self.say(mavlink.MAV_SEVERITY_WARNING, "Disarm refused: vehicle in air")
            return FAILED
        self.armed = False
        self.say(mavlink.MAV_SEVERITY_INFO, "Disarming motors")
        return ACCEPTED

    def accept_setpoint(self, target: Target, t: float) -> bool:
        """Take a decoded setpoint (frame and type_mask already accepted for this autopilot).

        Absurd values (non-finite, > 1000 m/s or m/s^2, > 1000 km) are rejected and counted, never flown.
        """
        for kind, value, limit in (
            ("position", target.pos_ned_m, ABSURD_DISTANCE_M),
            ("velocity", target.vel_ned_m_s, ABSURD_SPEED_M_S),
            ("acceleration", target.accel_ned_m_s2, ABSURD_SPEED_M_S),
            ("yaw", target.yaw_rad, 100.0),
            ("yaw rate", target.yaw_rate_rad_s, 100.0),
        ):
            if value is None:
                continue
            array = np.asarray(value, dtype=np.float64)
            if not np.all(np.isfinite(array)) or float(np.max(np.abs(array))) > limit:
                self.reject("absurd_value", f"Setpoint rejected: absurd {kind}")
                return False
        return self._store_setpoint(target, t)

    def _store_setpoint(self, target: Target, t: float) -> bool:
        self.setpoint = Setpoint(target, t)
        self.last_setpoint_s = t
        return True

    def stop(self, pos_ned_m: FloatArray, t: float) -> None:
        """What an unusable setpoint does; only ArduPilot reacts (it holds where it is)."""

    def gcs_heartbeat(self, t: float) -> None:
        """A ground station's HEARTBEAT arrived (the GCS failsafe watches these)."""
        self.last_gcs_heartbeat_s = t

    def limits(self) -> Limits:
        """The position controller's limits, from the parameter table."""
        raise NotImplementedError

    def param_spec(self, name: str) -> ParamSpec | None:
        """The table entry of ``name`` (None if the profile has no such parameter)."""
        for spec in self.param_table:
            if spec.name == name:
                return spec
        return None

    def _track(
        self, sp: Setpoint, t: float, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray, fresh: bool
    ) -> FloatArray:
        """Velocity command for a setpoint; ``fresh`` False drops its velocity, acceleration and yaw
        rate parts (ArduPilot after GUID_TIMEOUT: a position still holds, the rest stops)."""
        target, limits = sp.target, self.limits()
        zero = np.zeros(3)
        vel_ff = target.vel_ned_m_s if (fresh and target.vel_ned_m_s is not None) else zero
        accel = target.accel_ned_m_s2 if (fresh and target.accel_ned_m_s2 is not None) else zero
        if target.yaw_rad is not None:
            error = wrap_pi(target.yaw_rad - self.yaw_rad)
            rate = YAW_GAIN_1_S * error
        elif target.yaw_rate_rad_s is not None and fresh:
            rate = target.yaw_rate_rad_s
        else:
            rate = 0.0
        self.yaw_rate_rad_s = min(max(rate, -limits.yaw_rate_rad_s), limits.yaw_rate_rad_s)
        if target.pos_ned_m is not None:
            feed_forward = vel_ff + self.velocity_lag_s * accel
            return position_velocity(target.pos_ned_m, pos_ned_m, feed_forward, limits)
        if target.vel_ned_m_s is not None:
            return vel_ff + self.velocity_lag_s * accel
        if not fresh:
            return zero
        return np.asarray(vel_ned_m_s, dtype=np.float64) + self.velocity_lag_s * accel

    def advance_yaw(self, dt_s: float) -> None:
        """Integrate the heading over one physics step at the commanded yaw rate."""
        self.yaw_rad = wrap_pi(self.yaw_rad + self.yaw_rate_rad_s * dt_s)

    # -- motion ------------------------------------------------------------------------------
    def control(self, t: float, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray) -> FloatArray:
        """Velocity setpoint [m/s, NED] (3,) the vehicle tracks now; advances the state machine."""
        raise NotImplementedError

    def _auto_disarm(self, t: float, delay_s: float) -> None:
        if delay_s > 0 and self.armed and self.landed_state == ON_GROUND and t - self.arm_time_s > delay_s:
            self.armed = False
            self.say(mavlink.MAV_SEVERITY_INFO, "Auto disarm: not taken off")

    def _climb_or_land(self, pos_ned_m: FloatArray, zero: FloatArray) -> FloatArray | None:
        """Velocity while taking off / landing, or None when neither applies."""
        if self.landed_state == TAKEOFF:
            if -pos_ned_m[2] >= self.takeoff_alt_m - 0.1:
                self.landed_state = IN_AIR
                self._takeoff_complete()
                return zero
            return np.array([0.0, 0.0, -CLIMB_RATE_M_S])
        if self.landed_state == LANDING:
            if pos_ned_m[2] >= -0.02:
                self.landed_state = ON_GROUND
                self.armed = False
                self.say(mavlink.MAV_SEVERITY_INFO, "Landed: disarming")
                return zero
            return np.array([0.0, 0.0, LAND_RATE_M_S])
        return None

    def _takeoff_complete(self) -> None:
        self.say(mavlink.MAV_SEVERITY_INFO, "Takeoff complete")


@dataclass
class ArduPilotProfile(Profile):
    """ArduPilot Copter in the modes a companion computer uses."""

    autopilot: int = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    name: str = "ardupilot"

    def __post_init__(self) -> None:
        self.custom_mode = ARDUPILOT_MODES["STABILIZE"]
        self.param_table = ARDUPILOT_PARAMS
        self.params = defaults(ARDUPILOT_PARAMS)

    def limits(self) -> Limits:
        p = self.params
        return Limits(
            speed_xy_m_s=min(p["WPNAV_SPEED"] / 100, self.max_speed_m_s),
            speed_up_m_s=p["WPNAV_SPEED_UP"] / 100,
            speed_down_m_s=p["WPNAV_SPEED_DN"] / 100,
            accel_xy_m_s2=p["WPNAV_ACCEL"] / 100,
            yaw_rate_rad_s=math.radians(p["ATC_SLEW_YAW"] / 100),
        )

    def mode_name(self) -> str:
        names = {v: k for k, v in ARDUPILOT_MODES.items()}
        return names.get(self.custom_mode, f"MODE({self.custom_mode})")

    def set_mode_ack_command(self) -> int:
        return mavlink.MAVLINK_MSG_ID_SET_MODE

    def set_mode(self, base_mode: int, mode_params: tuple[float, ...], t: float) -> int:
        mode = mode_params[0]
        if not (base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) or not math.isfinite(mode):
            return UNSUPPORTED
        if int(mode) not in ARDUPILOT_MODES.values():
            self.say(mavlink.MAV_SEVERITY_WARNING, f"Mode change to {int(mode)} failed: unknown mode")
            return FAILED
        if int(mode) == ARDUPILOT_MODES["LAND"] and self.landed_state != ON_GROUND:
            self._enter_land()
        self.custom_mode = int(mode)
        return ACCEPTED

    def _arm(self, t: float) -> int:
        if self.armed:
            return ACCEPTED
        if t < self.prearm_delay_s:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "PreArm: EKF3 still initialising")
            return FAILED
        if self.custom_mode in (ARDUPILOT_MODES["LAND"], ARDUPILOT_MODES["BRAKE"]):
            self.say(mavlink.MAV_SEVERITY_CRITICAL, f"Arm: mode {self.mode_name()} not armable")
            return FAILED
        self.armed = True
        self.arm_time_s = t
        self.say(mavlink.MAV_SEVERITY_INFO, "Arming motors")
        return ACCEPTED

    def _takeoff(self, params: tuple[float, ...], t: float) -> int:
        alt_m = params[6]
        if self.custom_mode != ARDUPILOT_MODES["GUIDED"] or not self.armed:
            self.say(mavlink.MAV_SEVERITY_WARNING, "Takeoff refused: arm in GUIDED first")
            return FAILED
        if self.landed_state != ON_GROUND or not (math.isfinite(alt_m) and 0 < alt_m < 1000):
            return FAILED
        self.landed_state = TAKEOFF
        self.takeoff_alt_m = alt_m
        self.say(mavlink.MAV_SEVERITY_INFO, f"Takeoff to {alt_m:.1f} m")
        return ACCEPTED

    def _enter_land(self) -> None:
        self.custom_mode = ARDUPILOT_MODES["LAND"]
        self.landed_state = LANDING

    def _store_setpoint(self, target: Target, t: float) -> bool:
        if self.custom_mode != ARDUPILOT_MODES["GUIDED"]:
            self.reject("not_guided", "Setpoint ignored: not in GUIDED")
            return False
        if self.landed_state != IN_AIR:
            self.reject("not_flying", "Setpoint ignored: take off first")
            return False
        return super()._store_setpoint(target, t)

    def stop(self, pos_ned_m: FloatArray, t: float) -> None:
        # ArduPilot's mode_guided.init(true): an unusable target in GUIDED holds the current position.
        if self.custom_mode == ARDUPILOT_MODES["GUIDED"] and self.landed_state == IN_AIR:
            self.setpoint = Setpoint(Target(pos_ned_m=np.array(pos_ned_m, dtype=np.float64)), t)

    def _gcs_failsafe(self, t: float) -> None:
        # FS_GCS_ENABLE: armed and flying, no ground-station HEARTBEAT for FS_GCS_TIMEOUT after one
        # was seen. Actions 1 (RTL) and 2..5 land here: the model has no return path, only LAND.
        if not (self.params["FS_GCS_ENABLE"] and self.armed and self.landed_state == IN_AIR):
            return
        silent_s = t - self.last_gcs_heartbeat_s
        if math.isfinite(silent_s) and silent_s > self.params["FS_GCS_TIMEOUT"]:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "GCS Failsafe: landing")
            self.rejected["gcs_failsafe"] += 1
            self._enter_land()

    def control(self, t: float, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray) -> FloatArray:
        zero = np.zeros(3)
        self.yaw_rate_rad_s = 0.0
        self._auto_disarm(t, self.params["DISARM_DELAY"])
        self._gcs_failsafe(t)
        if not self.armed:
            return zero
        vertical = self._climb_or_land(pos_ned_m, zero)
        if vertical is not None:
            return vertical
        if self.landed_state != IN_AIR or self.custom_mode != ARDUPILOT_MODES["GUIDED"]:
            return zero
        sp = self.setpoint
        if sp is None:
            return zero
        # GUID_TIMEOUT: velocity, acceleration and yaw-rate targets not refreshed in time are
        # dropped and the copter stops; a position target holds (ArduPilot's mode_guided).
        fresh = t - sp.t_received <= self.params["GUID_TIMEOUT"]
        return self._track(sp, t, pos_ned_m, vel_ned_m_s, fresh)


@dataclass
class PX4Profile(Profile):
    """PX4 multicopter: OFFBOARD with its setpoint-stream rules, Hold as the failsafe."""

    autopilot: int = mavlink.MAV_AUTOPILOT_PX4
    name: str = "px4"
    _hold_target_ned_m: FloatArray | None = None

    def __post_init__(self) -> None:
        self.custom_mode = PX4_MODES["AUTO.LOITER"]
        self.param_table = PX4_PARAMS
        self.params = defaults(PX4_PARAMS)

    def limits(self) -> Limits:
        p = self.params
        return Limits(
            speed_xy_m_s=min(p["MPC_XY_VEL_MAX"], self.max_speed_m_s),
            speed_up_m_s=p["MPC_Z_VEL_MAX_UP"],
            speed_down_m_s=p["MPC_Z_VEL_MAX_DN"],
            accel_xy_m_s2=p["MPC_ACC_HOR"],
            yaw_rate_rad_s=math.radians(p["MPC_YAWRAUTO_MAX"]),
        )

    def mode_name(self) -> str:
        names = {v: k for k, v in PX4_MODES.items()}
        return names.get(self.custom_mode, f"MODE({self.custom_mode})")

    def _offboard_signal(self, t: float) -> bool:
        return t - self.last_setpoint_s <= self.params["COM_OF_LOSS_T"]

    def set_mode(self, base_mode: int, mode_params: tuple[float, ...], t: float) -> int:
        main, sub = mode_params
        if not (base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return UNSUPPORTED
        if not (math.isfinite(main) and math.isfinite(sub)):
            return DENIED
        wanted = px4_custom_mode(int(main), int(sub))
        if int(main) == PX4_MAIN_AUTO and int(sub) == 0:
            wanted = PX4_MODES["AUTO.LOITER"]
        if wanted not in PX4_MODES.values():
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Switching to mode is currently not available")
            return TEMPORARILY_REJECTED
        if wanted == PX4_MODES["OFFBOARD"] and not self._offboard_signal(t):
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
            return TEMPORARILY_REJECTED
        if wanted == PX4_MODES["AUTO.LAND"] and self.landed_state != ON_GROUND:
            self.landed_state = LANDING
        self._hold_target_ned_m = None
        self.custom_mode = wanted
        return ACCEPTED

    def _arm(self, t: float) -> int:
        if self.armed:
            return ACCEPTED
        if t < self.prearm_delay_s:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Preflight Fail: ekf2 not ready")
            return TEMPORARILY_REJECTED
        if self.custom_mode == PX4_MODES["OFFBOARD"] and not self._offboard_signal(t):
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Arming denied: no offboard signal")
            return TEMPORARILY_REJECTED
        self.armed = True
        self.arm_time_s = t
        self.say(mavlink.MAV_SEVERITY_INFO, "Armed by external command")
        return ACCEPTED

    def _takeoff(self, params: tuple[float, ...], t: float) -> int:
        if self.landed_state != ON_GROUND:
            return DENIED
        self.custom_mode = PX4_MODES["AUTO.TAKEOFF"]
        # PX4's param7 is an AMSL altitude; NaN means MIS_TAKEOFF_ALT. This model has no AMSL
        # reference in the profile, so it always climbs to MIS_TAKEOFF_ALT above home.
        self.takeoff_alt_m = self.params["MIS_TAKEOFF_ALT"]
        if self.armed:
            self.landed_state = TAKEOFF
        return ACCEPTED

    def _enter_land(self) -> None:
        self.custom_mode = PX4_MODES["AUTO.LAND"]
        self.landed_state = LANDING

    def _takeoff_complete(self) -> None:
        super()._takeoff_complete()
        self.custom_mode = PX4_MODES["AUTO.LOITER"]

    def control(self, t: float, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray) -> FloatArray:
        zero = np.zeros(3)
        self._auto_disarm(t, self.params["COM_DISARM_PRFLT"])
        self.yaw_rate_rad_s = 0.0
        if self.custom_mode == PX4_MODES["OFFBOARD"] and not self._offboard_signal(t):
            self._hold_target_ned_m = None
            self.rejected["offboard_loss"] += 1
            # COM_OBL_RC_ACT: 4 = Land; 5 = Hold; 0..2 (Position, Altitude, Manual) need RC,
            # which the simhost has none of, so they fall back to Hold as PX4 does without RC;
            # 3 (Return) and 6, 7 (Terminate, Disarm-like) are not modelled and also Hold.
            if int(self.params["COM_OBL_RC_ACT"]) == 4 and self.landed_state != ON_GROUND:
                self._enter_land()
                self.say(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard signal lost, Land")
            else:
                self.custom_mode = PX4_MODES["AUTO.LOITER"]
                self.say(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard signal lost, Hold")
        if not self.armed:
            return zero
        if self.custom_mode == PX4_MODES["AUTO.TAKEOFF"] and self.landed_state == ON_GROUND:
            self.landed_state = TAKEOFF
        vertical = self._climb_or_land(pos_ned_m, zero)
        if vertical is not None:
            return vertical
        if self.custom_mode == PX4_MODES["OFFBOARD"] and self.setpoint is not None:
            # PX4 flies the last setpoint until COM_OF_LOSS_T (handled above), never a timeout of its own.
            velocity = self._track(self.setpoint, t, pos_ned_m, vel_ned_m_s, fresh=True)
            self._update_landed(pos_ned_m, velocity)
            return velocity
        if self.landed_state == IN_AIR:
            # Hold keeps the position where it was entered.
            if self._hold_target_ned_m is None:
                self._hold_target_ned_m = np.array(pos_ned_m, dtype=np.float64)
            return position_hold_velocity(self._hold_target_ned_m, pos_ned_m, POSITION_GAIN_1_S, 5.0)
        return zero

    def _update_landed(self, pos_ned_m: FloatArray, velocity_ned: FloatArray) -> None:
        # PX4's land detector, reduced to altitude: offboard can lift off without a takeoff command.
        if self.landed_state == ON_GROUND and -pos_ned_m[2] > 0.3:
            self.landed_state = IN_AIR
        elif self.landed_state == IN_AIR and pos_ned_m[2] >= -0.02 and velocity_ned[2] >= 0:
            self.landed_state = ON_GROUND


PROFILES: dict[str, type[Profile]] = {"ardupilot": ArduPilotProfile, "px4": PX4Profile}

GRAVITY_M_S2 = 9.80665
LOOP_DELAY_S = {"ardupilot": 0.2, "px4": 0.15}
"""Setpoint to action in the ``autopilot`` model [s]: MAVLink parsing at the main loop rate, the
EKF's output lag and the attitude loop's response before the thrust tilts (a model choice,
checked against SITL in bench/README.md "SITL")."""
ARMING_DELAY_S = {"ardupilot": 40.0, "px4": 12.0}
"""Pre-arm time from boot in the ``autopilot`` model [s]: ArduCopter SITL refused to arm for
about 40 s from a cold start ("Gyros inconsistent", "AHRS: waiting for home", "Need Position
Estimate", issue 10); PX4's ekf2 is ready sooner."""


def autopilot_loop(profile: Profile) -> dict[str, float]:
    """The parameters of ``simhost.vehicle.AutopilotParams`` for one vehicle, from its profile's
    parameter table: ArduPilot WPNAV_ACCEL capped by ANGLE_MAX's tilt (g tan), WPNAV_ACCEL_Z,
    PSC_JERK_XY / _Z, time constant 1 / PSC_VELXY_P; PX4 MPC_ACC_HOR (capped by MPC_TILTMAX_AIR),
    MPC_ACC_UP_MAX, MPC_JERK_AUTO, 1 / MPC_XY_VEL_P_ACC."""
    p = profile.params
    if profile.name == "px4":
        tilt = GRAVITY_M_S2 * math.tan(math.radians(p["MPC_TILTMAX_AIR"]))
        return {
            "delay_s": LOOP_DELAY_S["px4"],
            "time_constant_s": 1.0 / p["MPC_XY_VEL_P_ACC"],
            "max_speed_m_s": min(p["MPC_XY_VEL_MAX"], profile.max_speed_m_s),
            "max_accel_xy_m_s2": min(p["MPC_ACC_HOR"], tilt),
            "max_accel_z_m_s2": p["MPC_ACC_UP_MAX"],
            "max_jerk_xy_m_s3": p["MPC_JERK_AUTO"],
            "max_jerk_z_m_s3": p["MPC_JERK_AUTO"],
        }
    tilt = GRAVITY_M_S2 * math.tan(math.radians(p["ANGLE_MAX"] / 100))
    return {
        "delay_s": LOOP_DELAY_S["ardupilot"],
        "time_constant_s": 1.0 / p["PSC_VELXY_P"],
        "max_speed_m_s": min(p["WPNAV_SPEED"] / 100, profile.max_speed_m_s),
        "max_accel_xy_m_s2": min(p["WPNAV_ACCEL"] / 100, tilt),
        "max_accel_z_m_s2": p["WPNAV_ACCEL_Z"] / 100,
        "max_jerk_xy_m_s3": p["PSC_JERK_XY"],
        "max_jerk_z_m_s3": p["PSC_JERK_Z"],
    }


def make_profile(
    name: str, prearm_delay_s: float = 1.0, max_speed_m_s: float = 15.0, velocity_lag_s: float = 0.1
) -> Profile:
    """Build a profile by name ("ardupilot" | "px4"); unknown names raise ValueError naming the field."""
    if name not in PROFILES:
        raise ValueError(f"profile: must be one of {sorted(PROFILES)}, got {name!r}")
    return PROFILES[name](
        prearm_delay_s=prearm_delay_s, max_speed_m_s=max_speed_m_s, velocity_lag_s=velocity_lag_s
    )
