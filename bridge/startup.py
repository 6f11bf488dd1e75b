"""The autopilot start-up sequence a companion computer runs, as a pure state machine.

Messages in (:meth:`StartupSequence.on_message`), messages out (:meth:`StartupSequence.poll`), time
passed explicitly: testable as bytes in / bytes out through pymavlink's ``MAVLink`` class with no
socket. The sequence is state-driven: each phase first checks whether the vehicle is already where
the phase would take it (mode, armed, in the air), so after a reconnect it resumes instead of
starting over.

ArduPilot Copter:  heartbeat -> message rates -> GUIDED -> arm (retry while refused) ->
                   MAV_CMD_NAV_TAKEOFF to the take-off altitude -> [fly to start] -> stream.
PX4:               heartbeat -> message rates -> stream zero setpoints (OFFBOARD needs them) ->
                   OFFBOARD (retry while TEMPORARILY_REJECTED) -> arm -> climb with velocity
                   setpoints -> [fly to start] -> stream.
In STREAM, a vehicle that left the mode (PX4's offboard-loss Hold, a pilot) or disarmed sends the
sequence back to the phase that fixes it.

Fly to start (``StartupConfig.fly_to_start``): the vehicle is not armed before its path to its
start point x_i(0) is known (:meth:`StartupSequence.set_start_path`; the bridge plans all its
vehicles' paths at once with :mod:`bridge.start_paths`); it takes off to the path's first altitude,
flies the waypoints with velocity setpoints (a proportional law capped horizontally and
vertically, so it keeps to the straight legs between waypoints) and streams, i.e. reports ready,
only once it holds at its start point. A vehicle found already in the air that this sequence did
not take off (a bridge restarted mid-run) resumes streaming where it is.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from cgvf.types import FloatArray

log = logging.getLogger("bridge.startup")

ARDUPILOT_GUIDED = 4
PX4_OFFBOARD = 6 << 16
AUTOPILOTS = {mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", mavlink.MAV_AUTOPILOT_PX4: "px4"}


class Phase(enum.Enum):
    """Where the start-up sequence is."""

    WAIT_HEARTBEAT = "wait_heartbeat"
    REQUEST_RATES = "request_rates"
    PRESTREAM = "prestream"
    SET_MODE = "set_mode"
    ARM = "arm"
    TAKEOFF = "takeoff"
    CLIMB = "climb"
    FLY_TO_START = "fly_to_start"
    STREAM = "stream"


_PHASE_HANDLERS = {
    Phase.WAIT_HEARTBEAT: "_wait_heartbeat",
    Phase.REQUEST_RATES: "_request_rates",
    Phase.PRESTREAM: "_prestream",
    Phase.SET_MODE: "_set_mode",
    Phase.ARM: "_arm",
    Phase.TAKEOFF: "_takeoff",
    Phase.CLIMB: "_climb",
    Phase.FLY_TO_START: "_fly_to_start",
    Phase.STREAM: "_stream",
}
"""``StartupSequence.poll``'s method for each phase, made once: the bridge polls every vehicle
each time one is due, and a mapping built per call hashed all nine phases each time."""


def result_name(result: int) -> str:
    """MAV_RESULT number -> name without prefix ("ACCEPTED")."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry is not None else f"RESULT({result})"


def command_name(command: int) -> str:
    """MAV_CMD number -> name without prefix ("COMPONENT_ARM_DISARM"); SET_MODE's message id 11 too."""
    if command == mavlink.MAVLINK_MSG_ID_SET_MODE:
        return "SET_MODE(msg)"
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else f"CMD({command})"


@dataclass(frozen=True)
class StartupConfig:
    """Parameters of the sequence.

    Parameters
    ----------
    takeoff_alt_m : float
        Height above the vehicle's local origin to reach before streaming [m].
    telemetry_rate_hz : float
        Rate requested for LOCAL_POSITION_NED [Hz].
    ack_timeout_s : float
        A command with no COMMAND_ACK after this is sent again (confirmation + 1) [s].
    retry_interval_s : float
        Wait after a refusal before trying again [s].
    prestream_s : float
        How long zero setpoints stream before asking PX4 for OFFBOARD [s].
    climb_rate_m_s : float
        PX4 climb speed in OFFBOARD to the take-off altitude [m/s].
    alt_tolerance_m : float
        Altitude counted as reached within this [m].
    fly_to_start : bool
        Wait for a start path before arming and fly it before streaming (see the module doc).
    start_speed_xy_m_s, start_speed_z_m_s : float
        Speed caps on the way to the start point [m/s].
    start_gain_1_s : float
        Velocity per metre of distance to the next waypoint [1/s].
    start_tolerance_m : float
        A waypoint is reached within this [m]; the start point too, before holding.
    start_hold_s, start_hold_speed_m_s : float
        Ready once within ``start_tolerance_m`` of the start point and slower than
        ``start_hold_speed_m_s`` for ``start_hold_s`` [s, m/s].
    """

    takeoff_alt_m: float = 10.0
    telemetry_rate_hz: float = 20.0
    ack_timeout_s: float = 1.0
    retry_interval_s: float = 1.0
    prestream_s: float = 1.0
    climb_rate_m_s: float = 2.0
    alt_tolerance_m: float = 0.5
    fly_to_start: bool = False
    start_speed_xy_m_s: float = 3.0
    start_speed_z_m_s: float = 1.0
    start_gain_1_s: float = 0.8
    start_tolerance_m: float = 0.3
    start_hold_s: float = 1.0
    start_hold_speed_m_s: float = 0.2

    def __post_init__(self) -> None:
        for name in (
            "takeoff_alt_m",
            "telemetry_rate_hz",
            "ack_timeout_s",
            "retry_interval_s",
            "climb_rate_m_s",
            "start_speed_xy_m_s",
            "start_speed_z_m_s",
            "start_gain_1_s",
            "start_tolerance_m",
            "start_hold_speed_m_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class StartupEvent:
    """One logged step: time [s], phase, text, and the command/result when it was an ack."""

    t: float
    phase: str
    text: str
    command: int | None = None
    result: int | None = None


@dataclass
class _Pending:
    command: int
    params: tuple[float, ...]
    sent_t: float
    confirmation: int = 0
    result: int | None = None
    result_t: float = 0.0


@dataclass
class VehicleView:
    """What the sequence knows of the vehicle, from its telemetry."""

    system_id: int = 0
    component_id: int = 1
    autopilot: str | None = None
    custom_mode: int = -1
    armed: bool = False
    landed_state: int = mavlink.MAV_LANDED_STATE_UNDEFINED
    alt_m: float = math.nan
    pos_ned_m: FloatArray | None = None
    vel_ned_m_s: FloatArray | None = None
    last_heartbeat_t: float = -math.inf
    statustexts: list[tuple[float, str]] = field(default_factory=list)


class StartupSequence:
    """Drive one vehicle from power-on to streaming setpoints.

    Parameters
    ----------
    config : StartupConfig
    name : str
        Label for the logs ("vehicle 3").
    """

    def __init__(self, config: StartupConfig, name: str = "vehicle") -> None:
        self.config = config
        self.name = name
        self.phase = Phase.WAIT_HEARTBEAT
        self.vehicle = VehicleView()
        self.events: list[StartupEvent] = []
        self._pending: _Pending | None = None
        self._phase_t = 0.0
        self._rates_todo: list[int] = []
        self._retry_after = -math.inf
        self._start_path_ned_m: FloatArray | None = None
        self._waypoint = 0
        self._holding_since = math.inf
        self._took_off = False
        self._waiting_logged = False

    def set_start_path(self, waypoints_ned_m: FloatArray, takeoff_alt_m: float) -> None:
        """The way to the start point (K, 3) [m, vehicle local NED], flown after the take-off to
        ``takeoff_alt_m`` [m above the local origin]; its last row is the start point."""
        path = np.asarray(waypoints_ned_m, dtype=np.float64)
        if path.ndim != 2 or path.shape[1] != 3 or len(path) == 0 or not np.all(np.isfinite(path)):
            raise ValueError(f"waypoints_ned_m: must be a finite (K, 3) array, got shape {path.shape}")
        self._start_path_ned_m = path
        self._waypoint = 0
        self.config = replace(self.config, takeoff_alt_m=takeoff_alt_m)

    @property
    def start_path_known(self) -> bool:
        """Whether the vehicle may arm: it has its start path, or needs none."""
        return not self.config.fly_to_start or self._start_path_ned_m is not None

    def distance_to_start_m(self) -> float:
        """What is left of the way to the start point [m] (nan before position or path are known)."""
        path, pos = self._start_path_ned_m, self.vehicle.pos_ned_m
        if path is None or pos is None:
            return math.nan
        rest = path[self._waypoint :]
        legs = np.linalg.norm(np.diff(rest, axis=0), axis=1).sum() if len(rest) > 1 else 0.0
        return float(np.linalg.norm(rest[0] - pos) + legs)

    # -- what the bridge reads ---------------------------------------------------------------
    @property
    def streaming(self) -> bool:
        """Whether setpoints should be streaming now (PX4 needs them before OFFBOARD)."""
        if self.phase == Phase.STREAM:
            return True
        if self.vehicle.autopilot == "px4":
            return self.phase in (
                Phase.PRESTREAM, Phase.SET_MODE, Phase.ARM, Phase.CLIMB, Phase.FLY_TO_START
            )  # fmt: skip
        return self.phase == Phase.FLY_TO_START

    def velocity_override_ned(self) -> FloatArray | None:
        """The velocity to stream instead of the agent's [m/s, NED], or None in STREAM (the agent's)."""
        if self.phase == Phase.STREAM:
            return None
        if self.phase == Phase.CLIMB:
            return np.array([0.0, 0.0, -self.config.climb_rate_m_s])
        if self.phase == Phase.FLY_TO_START:
            return self._start_velocity_ned()
        return np.zeros(3)

    def _start_velocity_ned(self) -> FloatArray:
        """Velocity towards the current waypoint [m/s, NED], capped as StartupConfig says."""
        path, pos = self._start_path_ned_m, self.vehicle.pos_ned_m
        if path is None or pos is None:
            return np.zeros(3)
        c = self.config
        vel = c.start_gain_1_s * (path[self._waypoint] - pos)
        speed_xy = float(np.hypot(vel[0], vel[1]))
        if speed_xy > c.start_speed_xy_m_s:
            vel[:2] *= c.start_speed_xy_m_s / speed_xy
        vel[2] = min(max(vel[2], -c.start_speed_z_m_s), c.start_speed_z_m_s)
        return vel

    # -- input -------------------------------------------------------------------------------
    def on_message(self, msg: mavlink.MAVLink_message, t: float) -> None:
        """Update the vehicle view from one received message."""
        kind = msg.get_type()
        v = self.vehicle
        if kind == "HEARTBEAT":
            if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID or msg.type == mavlink.MAV_TYPE_GCS:
                return  # another ground station or a peripheral, not the autopilot
            if v.autopilot is None:
                v.autopilot = AUTOPILOTS.get(msg.autopilot, "ardupilot")
                if msg.autopilot not in AUTOPILOTS:
                    self._log(t, f"unknown autopilot {msg.autopilot}: using the ArduPilot sequence")
            v.system_id, v.component_id = msg.get_srcSystem(), msg.get_srcComponent()
            v.custom_mode = msg.custom_mode
            v.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            v.last_heartbeat_t = t
        elif kind == "EXTENDED_SYS_STATE":
            v.landed_state = msg.landed_state
        elif kind == "LOCAL_POSITION_NED":
            v.alt_m = -msg.z
            v.pos_ned_m = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
            v.vel_ned_m_s = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            v.statustexts.append((t, text))
            self._log(t, f"vehicle says: {text}")
        elif kind == "COMMAND_ACK":
            pending = self._pending
            if pending is not None and msg.command == pending.command and pending.result is None:
                if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    return
                pending.result, pending.result_t = msg.result, t
                self._log(
                    t,
                    f"{command_name(msg.command)} -> {result_name(msg.result)}",
                    command=msg.command,
                    result=msg.result,
                )

    def reset(self, t: float, reason: str) -> None:
        """Back to waiting for a heartbeat (the vehicle fell silent); the view is kept for resuming."""
        self._log(t, f"restarting sequence: {reason}")
        self._pending = None
        self._enter(Phase.WAIT_HEARTBEAT, t)
        self.vehicle.last_heartbeat_t = -math.inf

    # -- output ------------------------------------------------------------------------------
    def poll(self, t: float) -> list[mavlink.MAVLink_message]:
        """Advance the sequence at time ``t`` [s]; return messages to send (commands)."""
        handler: Callable[[float], list[mavlink.MAVLink_message]] = getattr(self, _PHASE_HANDLERS[self.phase])
        return handler(t)

    # -- phases ------------------------------------------------------------------------------
    def _log(self, t: float, text: str, command: int | None = None, result: int | None = None) -> None:
        self.events.append(StartupEvent(t, self.phase.value, text, command, result))
        log.info("%s [%s] %s", self.name, self.phase.value, text)

    def _enter(self, phase: Phase, t: float) -> None:
        if phase != self.phase:
            self.phase = phase
            self._phase_t = t
            self._pending = None
            self._log(t, f"-> {phase.value}")

    @property
    def _wanted_mode(self) -> int:
        return PX4_OFFBOARD if self.vehicle.autopilot == "px4" else ARDUPILOT_GUIDED

    def _command(self, t: float, command: int, params: tuple[float, ...]) -> tuple[list, int | None]:
        """Send ``command`` until acked; returns (messages to send, final result or None while waiting)."""
        pending = self._pending
        if pending is not None and pending.command == command:
            if pending.result is not None:
                if pending.result == mavlink.MAV_RESULT_ACCEPTED:
                    return [], pending.result
                if t - pending.result_t < self.config.retry_interval_s:
                    return [], None
                result = pending.result
                self._pending = None  # refused: try again after the interval
                return [], result
            if t - pending.sent_t < self.config.ack_timeout_s:
                return [], None
            pending.confirmation = min(pending.confirmation + 1, 255)
            pending.sent_t = t
            self._log(t, f"{command_name(command)}: no ack, resending (confirmation {pending.confirmation})")
        else:
            if t < self._retry_after:
                return [], None
            pending = self._pending = _Pending(command, params, t)
            self._log(t, f"sending {command_name(command)} {tuple(round(p, 3) for p in params)}")
        v = self.vehicle
        msg = mavlink.MAVLink_command_long_message(
            v.system_id, v.component_id, command, pending.confirmation, *params
        )
        return [msg], None

    def _wait_heartbeat(self, t: float) -> list:
        if self.vehicle.last_heartbeat_t > -math.inf:
            self._log(
                t, f"heartbeat from system {self.vehicle.system_id}: autopilot {self.vehicle.autopilot}"
            )
            # The bridge needs LOCAL_POSITION_NED fast and the landed state; the GCS-facing
            # ATTITUDE and GLOBAL_POSITION_INT are slowed to 2 Hz, which cuts the link's traffic
            # by half (it matters with 22 vehicles on one machine).
            self._rates_todo = [
                mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                mavlink.MAVLINK_MSG_ID_ATTITUDE,
                mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
            ]
            self._enter(Phase.REQUEST_RATES, t)
        return []

    def _request_rates(self, t: float) -> list:
        if not self._rates_todo:
            self._enter(Phase.PRESTREAM if self.vehicle.autopilot == "px4" else Phase.SET_MODE, t)
            return self.poll(t)
        msg_id = self._rates_todo[0]
        rate_hz = (
            self.config.telemetry_rate_hz if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED else 2.0
        )
        out, result = self._command(
            t, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), 1e6 / rate_hz, 0, 0, 0, 0, 0)
        )
        if result is not None:
            if result != mavlink.MAV_RESULT_ACCEPTED:
                self._log(
                    t, f"message {msg_id} rate refused ({result_name(result)}): continuing with its default"
                )
            self._rates_todo.pop(0)
            self._pending = None
        return out

    def _prestream(self, t: float) -> list:
        if t - self._phase_t >= self.config.prestream_s:
            self._enter(Phase.SET_MODE, t)
            return self.poll(t)
        return []

    def _set_mode(self, t: float) -> list:
        if self.vehicle.custom_mode == self._wanted_mode:
            self._enter(Phase.ARM, t)
            return self.poll(t)
        if self.vehicle.autopilot == "px4":
            params = (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 6.0, 0.0, 0, 0, 0, 0)
        else:
            params = (
                float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                float(ARDUPILOT_GUIDED),
                0.0,
                0,
                0,
                0,
                0,
            )
        out, _ = self._command(t, mavlink.MAV_CMD_DO_SET_MODE, params)
        # ACCEPTED is confirmed by the next heartbeat's custom_mode; a refusal retries in _command.
        return out

    def _arm(self, t: float) -> list:
        if self.vehicle.custom_mode != self._wanted_mode:
            self._enter(Phase.SET_MODE, t)
            return []
        if self.vehicle.armed:
            if (
                self.vehicle.autopilot == "px4"
                and self.vehicle.landed_state != mavlink.MAV_LANDED_STATE_IN_AIR
            ):
                self._took_off = True  # the CLIMB phase lifts it off
            self._enter(Phase.CLIMB if self.vehicle.autopilot == "px4" else Phase.TAKEOFF, t)
            return self.poll(t)
        if not self.start_path_known:
            if not self._waiting_logged:
                self._log(t, "waiting for the path to the start point before arming")
                self._waiting_logged = True
            return []
        out, _ = self._command(t, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0, 0, 0, 0, 0, 0))
        return out

    def _after_takeoff(self, t: float) -> None:
        """In the air at the take-off altitude: fly to the start point if this sequence took off."""
        if self.config.fly_to_start and self._took_off and self._start_path_ned_m is not None:
            self._holding_since = math.inf
            self._enter(Phase.FLY_TO_START, t)
        else:
            self._enter(Phase.STREAM, t)

    def _takeoff(self, t: float) -> list:
        v = self.vehicle
        if v.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR:
            self._after_takeoff(t)
            return []
        if not v.armed:
            self._enter(Phase.ARM, t)
            return []
        if v.landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF:
            return []  # climbing; ArduPilot ignores guided targets until the take-off completes
        out, result = self._command(
            t, mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, math.nan, 0, 0, self.config.takeoff_alt_m)
        )
        if result == mavlink.MAV_RESULT_ACCEPTED:
            self._took_off = True
        return out

    def _climb(self, t: float) -> list:
        if self.vehicle.custom_mode != self._wanted_mode or not self.vehicle.armed:
            self._enter(Phase.SET_MODE, t)
            return []
        if self.vehicle.alt_m >= self.config.takeoff_alt_m - self.config.alt_tolerance_m:
            self._log(t, f"at {self.vehicle.alt_m:.1f} m")
            self._after_takeoff(t)
        return []

    def _fly_to_start(self, t: float) -> list:
        v = self.vehicle
        if v.custom_mode != self._wanted_mode or not v.armed:
            self._log(t, "vehicle left the control mode or disarmed on the way to its start point")
            self._enter(Phase.SET_MODE, t)
            return []
        path, pos = self._start_path_ned_m, v.pos_ned_m
        if path is None or pos is None:
            return []
        c = self.config
        last = len(path) - 1
        while self._waypoint < last and np.linalg.norm(path[self._waypoint] - pos) <= c.start_tolerance_m:
            self._waypoint += 1
        speed = float(np.linalg.norm(v.vel_ned_m_s)) if v.vel_ned_m_s is not None else math.inf
        at_start = self._waypoint == last and np.linalg.norm(path[last] - pos) <= c.start_tolerance_m
        if not (at_start and speed <= c.start_hold_speed_m_s):
            self._holding_since = math.inf
        elif self._holding_since == math.inf:
            self._holding_since = t
        elif t - self._holding_since >= c.start_hold_s:
            self._log(t, "holding at the start point: streaming the agent's commands")
            self._took_off = False  # there once: a later mode change resumes streaming, never flies back
            self._enter(Phase.STREAM, t)
        return []

    def _stream(self, t: float) -> list:
        v = self.vehicle
        if v.custom_mode != self._wanted_mode:
            self._log(t, f"vehicle left the control mode (custom_mode {v.custom_mode}): re-entering")
            self._enter(Phase.SET_MODE, t)
        elif not v.armed:
            self._log(t, "vehicle disarmed: arming again")
            self._enter(Phase.ARM, t)
        return []
