"""The autopilot start-up sequence a companion computer runs, as a pure state machine.

Messages in (:meth:`StartupSequence.on_message`), messages out (:meth:`StartupSequence.poll`), time
passed explicitly: testable as bytes in / bytes out through pymavlink's ``MAVLink`` class with no
socket. The sequence is state-driven: each phase first checks whether the vehicle is already where
the phase would take it (mode, armed, in the air), so after a reconnect it resumes instead of
starting over.

ArduPilot Copter:  heartbeat -> message rates -> GUIDED -> arm (retry while refused) ->
                   MAV_CMD_NAV_TAKEOFF to the take-off altitude -> stream.
PX4:               heartbeat -> message rates -> stream zero setpoints (OFFBOARD needs them) ->
                   OFFBOARD (retry while TEMPORARILY_REJECTED) -> arm -> climb with velocity
                   setpoints -> stream.
In STREAM, a vehicle that left the mode (PX4's offboard-loss Hold, a pilot) or disarmed sends the
sequence back to the phase that fixes it.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field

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
    STREAM = "stream"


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
    """

    takeoff_alt_m: float = 10.0
    telemetry_rate_hz: float = 20.0
    ack_timeout_s: float = 1.0
    retry_interval_s: float = 1.0
    prestream_s: float = 1.0
    climb_rate_m_s: float = 2.0
    alt_tolerance_m: float = 0.5

    def __post_init__(self) -> None:
        for name in (
            "takeoff_alt_m",
            "telemetry_rate_hz",
            "ack_timeout_s",
            "retry_interval_s",
            "climb_rate_m_s",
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

    # -- what the bridge reads ---------------------------------------------------------------
    @property
    def streaming(self) -> bool:
        """Whether setpoints should be streaming now (PX4 needs them before OFFBOARD)."""
        if self.phase == Phase.STREAM:
            return True
        if self.vehicle.autopilot == "px4":
            return self.phase in (Phase.PRESTREAM, Phase.SET_MODE, Phase.ARM, Phase.CLIMB)
        return False

    def velocity_override_ned(self) -> FloatArray | None:
        """The velocity to stream instead of the agent's [m/s, NED], or None in STREAM (the agent's)."""
        if self.phase == Phase.STREAM:
            return None
        if self.phase == Phase.CLIMB:
            return np.array([0.0, 0.0, -self.config.climb_rate_m_s])
        return np.zeros(3)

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
        handler = {
            Phase.WAIT_HEARTBEAT: self._wait_heartbeat,
            Phase.REQUEST_RATES: self._request_rates,
            Phase.PRESTREAM: self._prestream,
            Phase.SET_MODE: self._set_mode,
            Phase.ARM: self._arm,
            Phase.TAKEOFF: self._takeoff,
            Phase.CLIMB: self._climb,
            Phase.STREAM: self._stream,
        }[self.phase]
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
            self._enter(Phase.CLIMB if self.vehicle.autopilot == "px4" else Phase.TAKEOFF, t)
            return self.poll(t)
        out, _ = self._command(t, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0, 0, 0, 0, 0, 0))
        return out

    def _takeoff(self, t: float) -> list:
        v = self.vehicle
        if v.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR:
            self._enter(Phase.STREAM, t)
            return []
        if not v.armed:
            self._enter(Phase.ARM, t)
            return []
        if v.landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF:
            return []  # climbing; ArduPilot ignores guided targets until the take-off completes
        out, _ = self._command(
            t, mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, math.nan, 0, 0, self.config.takeoff_alt_m)
        )
        return out

    def _climb(self, t: float) -> list:
        if self.vehicle.custom_mode != self._wanted_mode or not self.vehicle.armed:
            self._enter(Phase.SET_MODE, t)
            return []
        if self.vehicle.alt_m >= self.config.takeoff_alt_m - self.config.alt_tolerance_m:
            self._log(t, f"at {self.vehicle.alt_m:.1f} m: streaming the agent's commands")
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
