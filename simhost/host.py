"""MAVLink 2 for simulated vehicles: a bytes-in/bytes-out endpoint per vehicle, and the UDP host.

:class:`MavlinkEndpoint` is one vehicle as MAVLink sees it (system id, component 1): it parses
bytes with pymavlink's generated ``MAVLink`` class (no socket), answers every COMMAND_LONG /
COMMAND_INT with COMMAND_ACK, honours SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT per frame and
type_mask as its autopilot does (:mod:`simhost.setpoints`), answers the parameter protocol from
its profile's table (:mod:`simhost.params`) and MAVLink FTP with a NAK, streams telemetry at
per-message intervals (MAV_CMD_SET_MESSAGE_INTERVAL) and optionally
signs and requires signatures (MAVLink 2 signing). It never raises on input: malformed bytes,
bad CRCs, bad signatures, unknown messages and absurd values are dropped and counted.

:class:`SimHost` serves N endpoints over UDP, one socket each (vehicle i on base_port + i, or an
ephemeral port with base_port = 0), stepping the shared :class:`~simhost.vehicle.Fleet` at the
physics rate. A vehicle talks to whoever talked to it within the last ``PEER_TIMEOUT_S`` (as a
UDP "udpin" endpoint does), so a bridge and a ground station can both listen; with signing on,
only a sender of a correctly signed message becomes such a peer, and at most ``MAX_PEERS`` at once.
It can also send to a fixed ground-station address from boot on (``udpout``, as PX4 and
ArduPilot SITL do).
"""

from __future__ import annotations

import logging
import math
import selectors
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from cgvf.types import FloatArray

from . import setpoints
from .params import check_value, decode_value, encode_value
from .profiles import ACCEPTED, DENIED, UNSUPPORTED, Profile
from .setpoints import EARTH_RADIUS_M
from .signing import VerifyFirstMAVLink
from .vehicle import Fleet

log = logging.getLogger("simhost")

PEER_TIMEOUT_S = 10.0
MAX_PEERS = 4
"""Addresses one vehicle sends to at once (bridge, ground station, inspector, one spare). A new
sender beyond it is refused (counted in ``HostStats.peers_refused``), not swapped for an old one,
so a flood of senders cannot push the bridge out; a silent peer frees its place after
``PEER_TIMEOUT_S``."""
MAX_CATCH_UP_S = 1.0
"""A host that fell behind (its process not scheduled: a loaded machine, a paused VM) replays the
missed physics steps, up to this much time, so the vehicles stay on the wall clock the bridge
and the agents see. One long step instead would be inaccurate (the lag's explicit step) or, capped,
would lose time: at 8 m/s, 0.1 s lost is 0.8 m of position error for every vehicle at once."""
SIGNING_EPOCH_UNIX_S = 1_420_070_400  # MAVLink 2 signing timestamps count 10 us since 2015-01-01
STREAMED = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: None,  # None: the telemetry rate
    mavlink.MAVLINK_MSG_ID_ATTITUDE: None,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: None,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.0,  # 0: only on request
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 0.0,
}
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
)
"""Without MAV_PROTOCOL_CAPABILITY_FTP: the simhost has no file system, and answers every MAVLink
FTP request with a NAK so a ground station (MAVProxy's parameter download) falls back at once."""
PARAM_ENCODING = {
    "px4": mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
    "ardupilot": mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
}
FTP_NAK = 129
FTP_ERR_FAIL = 1
FTP_ERR_UNKNOWN_COMMAND = 7
FTP_ERR_FILE_NOT_FOUND = 10
FTP_OPEN_FILE_RO = 4
FTP_READ_OPCODES = (3, 4, 5, 14)  # ListDirectory, OpenFileRO, ReadFile, CalcFileCRC32: nothing to find
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)




def signing_timestamp_now(unix_s: float) -> int:
    """MAVLink 2 signing timestamp (units of 10 us since 2015-01-01) for a Unix time [s]."""
    return int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000)


def advance_signing_timestamp(mav: mavlink.MAVLink, unix_s: float) -> None:
    """Keep the signing timestamp with the wall clock, as autopilots do.

    pymavlink only adds 1 per signed message, so a long-running link falls behind real time and a
    peer that (re)connects later rejects the stream as more than a minute old.
    """
    mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp_now(unix_s))


def setup_signing(mav: mavlink.MAVLink, key: bytes, unix_s: float, link_id: int = 0) -> None:
    """Sign outgoing messages with ``key`` (32 bytes) and reject unsigned input except RADIO_STATUS.

    RADIO_STATUS stays allowed unsigned, as ArduPilot does, because radios inject it.
    """
    if len(key) != 32:
        raise ValueError(f"signing key: must be 32 bytes, got {len(key)}")
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.timestamp = signing_timestamp_now(unix_s)
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id == mavlink.MAVLINK_MSG_ID_RADIO_STATUS


@dataclass(frozen=True)
class EndpointConfig:
    """What one vehicle endpoint needs beyond its profile.

    Parameters
    ----------
    system_id : int
        MAVLink system id (1..254); component id is always 1 (MAV_COMP_ID_AUTOPILOT1).
    home_lat_lon_alt : (deg, deg, m AMSL)
        Where local NED (0, 0, 0) is on Earth, for GLOBAL_POSITION_INT, HOME_POSITION and the
        GLOBAL_INT setpoints (each vehicle's own home is where it starts in that frame).
    telemetry_rate_hz : float
        Default rate of LOCAL_POSITION_NED, ATTITUDE and GLOBAL_POSITION_INT.
    signing_key : bytes or None
        32-byte MAVLink 2 signing key; with it, unsigned or wrongly signed input is rejected.
    """

    system_id: int
    home_lat_lon_alt: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    telemetry_rate_hz: float = 20.0
    signing_key: bytes | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.system_id <= 254:
            raise ValueError(f"system_id: must be in 1..254, got {self.system_id}")
        if not (math.isfinite(self.telemetry_rate_hz) and self.telemetry_rate_hz > 0):
            raise ValueError(f"telemetry_rate_hz: must be > 0, got {self.telemetry_rate_hz}")


@dataclass
class EndpointStats:
    """Counters a test or `cgvf inspect` can read; ``dropped`` is keyed by reason."""

    received: int = 0
    sent: int = 0
    setpoints_applied: int = 0
    dropped: Counter[str] = field(default_factory=Counter)


class MavlinkEndpoint:
    """One simulated vehicle as a MAVLink system: feed bytes with :meth:`receive`, drain :meth:`poll`.

    Parameters
    ----------
    config : EndpointConfig
    profile : Profile
        The autopilot behaviour (owned: the endpoint drives its state machine).
    unix_clock : callable
        Wall clock [s] used only for signing timestamps.
    """

    def __init__(
        self, config: EndpointConfig, profile: Profile, unix_clock: Callable[[], float] = time.time
    ) -> None:
        self.config = config
        self.profile = profile
        self.stats = EndpointStats()
        self.mav = VerifyFirstMAVLink(None, srcSystem=config.system_id, srcComponent=1)
        self.mav.robust_parsing = True
        self._unix_clock = unix_clock
        if config.signing_key is not None:
            setup_signing(self.mav, config.signing_key, unix_clock())
        self._out: list[bytes] = []
        default_interval = 1.0 / config.telemetry_rate_hz
        self.intervals_s: dict[int, float] = {
            msg_id: default_interval if interval is None else interval
            for msg_id, interval in STREAMED.items()
        }
        self._defaults = dict(self.intervals_s)
        self._next_due: dict[int, float] = dict.fromkeys(self.intervals_s, 0.0)
        self._earliest_due = 0.0
        self._pos_ned_m = np.zeros(3)
        self._vel_ned_m_s = np.zeros(3)
        self._accel_ned_m_s2 = np.zeros(3)
        self._t = 0.0
        self._home_ned_m: FloatArray | None = None
        self._param_bytewise = profile.name == "px4"
        for sysid_param in ("SYSID_THISMAV", "MAV_SYS_ID"):
            if sysid_param in profile.params:  # the table tells the id the vehicle really has
                profile.params[sysid_param] = float(config.system_id)

    # -- input -------------------------------------------------------------------------------
    def receive(self, data: bytes, t: float) -> int:
        """Parse and handle one datagram ``data`` at time ``t`` [s since boot]; returns accepted messages.

        Nothing here raises: every failure is counted in ``stats.dropped`` by reason.
        """
        self._t = t
        try:
            messages = self.mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises for some corrupt frames even when robust
            self.stats.dropped[f"parse:{type(exc).__name__}"] += 1
            messages = []
        if self.mav.buf_len() > 0:
            # A UDP datagram carries whole frames: a partial one left over is garbage, and keeping
            # it would swallow the start of the next (valid) datagram.
            self.stats.dropped["partial_frame"] += 1
        self._reset_parser()
        accepted = 0
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                reason = str(getattr(msg, "reason", "bad data"))
                log.debug("vehicle %d: dropped %s", self.config.system_id, reason)
                self.stats.dropped["bad_signature" if "signature" in reason.lower() else "bad_data"] += 1
                continue
            if self.mav.signing.secret_key is not None and not msg.get_signed():
                # Let through unsigned by the signing callback (RADIO_STATUS, as radios inject
                # it) but never acted on, answered, or made a reason to talk to its sender.
                self.stats.dropped[f"unsigned:{msg.get_type()}"] += 1
                continue
            self.stats.received += 1
            try:
                self._handle(msg, t)
                accepted += 1
            except Exception as exc:  # a handler bug must not take the other vehicles down
                self.stats.dropped[f"handler:{type(exc).__name__}"] += 1
                log.exception("vehicle %d: error handling %s", self.config.system_id, msg.get_type())
        return accepted

    def _reset_parser(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        self.mav.have_prefix_error = False

    def _for_me(self, msg: mavlink.MAVLink_message) -> bool:
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.config.system_id):
            self.stats.dropped["other_system"] += 1
            return False
        return True

    def _handle(self, msg: mavlink.MAVLink_message, t: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS:
                self.profile.gcs_heartbeat(t)
            return
        if not self._for_me(msg):
            return
        if kind == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            self._command(msg.command, params, t, msg.get_srcSystem(), msg.get_srcComponent())
        elif kind == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            self._command(msg.command, params, t, msg.get_srcSystem(), msg.get_srcComponent())
        elif kind == "SET_MODE":
            if self.profile.name == "px4":
                main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
                result = self.profile.set_mode(msg.base_mode, (float(main), float(sub)), t)
            else:
                result = self.profile.set_mode(msg.base_mode, (float(msg.custom_mode), 0.0), t)
            self._ack(
                self.profile.set_mode_ack_command(), result, msg.get_srcSystem(), msg.get_srcComponent()
            )
        elif kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"):
            self._setpoint(msg, t)
        elif kind == "FILE_TRANSFER_PROTOCOL":
            self._ftp_nak(msg)
        elif kind == "PARAM_REQUEST_LIST":
            for index, name in enumerate(self.profile.params):
                self._param_value(name, index)
        elif kind == "PARAM_REQUEST_READ":
            self._param_read(msg)
        elif kind == "PARAM_SET":
            self._param_set(msg)
        elif kind == "SETUP_SIGNING":
            # ArduPilot's handle_setup_signing: refused while armed, else the key is stored and
            # in force at once (the caller's frames must be signed with it from now on).
            if self.profile.armed:
                self.profile.say(mavlink.MAV_SEVERITY_WARNING, "ERROR: Won't setup signing when armed")
            else:
                setup_signing(self.mav, bytes(msg.secret_key), self._unix_clock())
                self.mav.signing.timestamp = max(self.mav.signing.timestamp, int(msg.initial_timestamp))
        elif kind == "MISSION_REQUEST_LIST":
            self._send(
                self.mav.mission_count_encode(
                    msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
                )
            )
        elif kind == "REQUEST_DATA_STREAM":
            # Legacy stream requests (MAVProxy sends them): map any nonzero rate onto the telemetry.
            if msg.start_stop and msg.req_message_rate > 0:
                for msg_id in (
                    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                    mavlink.MAVLINK_MSG_ID_ATTITUDE,
                    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                ):
                    self.intervals_s[msg_id] = min(
                        self.intervals_s[msg_id] or math.inf, 1.0 / msg.req_message_rate
                    )
                self._update_earliest_due()
        else:
            self.stats.dropped[f"unhandled:{kind}"] += 1

    def _command(
        self, command: int, params: tuple[float, ...], t: float, src_sys: int, src_comp: int
    ) -> None:
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(params[0], params[1], t)
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(params[0], t)
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = self._request_message(float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), t)
        else:
            result = self.profile.command(command, params, t)
        self._ack(command, result, src_sys, src_comp)

    def _set_interval(self, msg_id_f: float, interval_us: float, t: float) -> int:
        if not (math.isfinite(msg_id_f) and math.isfinite(interval_us)):
            return DENIED
        msg_id = int(msg_id_f)
        if msg_id not in self.intervals_s:
            return UNSUPPORTED
        if interval_us == 0:
            self.intervals_s[msg_id] = self._defaults[msg_id]
        elif interval_us < 0:
            self.intervals_s[msg_id] = 0.0
        elif interval_us < 1000:  # faster than 1 kHz is not something this host can honour
            return DENIED
        else:
            self.intervals_s[msg_id] = interval_us * 1e-6
        self._next_due[msg_id] = t
        self._update_earliest_due()
        return ACCEPTED

    def _request_message(self, msg_id_f: float, t: float) -> int:
        if not math.isfinite(msg_id_f) or int(msg_id_f) not in self.intervals_s:
            return UNSUPPORTED
        self._send(self._encode(int(msg_id_f), t))
        return ACCEPTED

    def _ack(self, command: int, result: int, src_sys: int, src_comp: int) -> None:
        self._send(self.mav.command_ack_encode(command, result, 0, 0, src_sys, src_comp))

    def _setpoint(self, msg: mavlink.MAVLink_message, t: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, decoded by this autopilot's rules
        (:mod:`simhost.setpoints`); neither autopilot acks them."""
        if msg.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
            pos = (msg.lat_int * 1e-7, msg.lon_int * 1e-7, float(msg.alt))
            home: tuple[float, float, float] | None = self.config.home_lat_lon_alt
        else:
            pos, home = (msg.x, msg.y, msg.z), None
        decoded = setpoints.decode(
            self.profile.name,
            msg.type_mask,
            msg.coordinate_frame,
            pos,
            (msg.vx, msg.vy, msg.vz),
            (msg.afx, msg.afy, msg.afz),
            msg.yaw,
            msg.yaw_rate,
            self._pos_ned_m,
            self.profile.yaw_rad,
            home,
        )
        if decoded.target is None:
            self.profile.reject(decoded.reason, decoded.text)
            if decoded.action == "stop":
                self.profile.stop(self._pos_ned_m, t)
            return
        if self.profile.accept_setpoint(decoded.target, t):
            self.stats.setpoints_applied += 1

    def _ftp_nak(self, msg: mavlink.MAVLink_message) -> None:
        """Answer MAVLink FTP with a NAK (no file system here): FileNotFound for reads, else UnknownCommand.

        The reply echoes the request's session, carries seq + 1 and the request's opcode, as the
        FTP protocol defines; a ground station then falls back (MAVProxy: to PARAM_REQUEST_LIST).
        """
        if msg.target_network != 0:  # for a network behind this system: there is none
            self.stats.dropped["ftp_network"] += 1
            return
        payload = bytes(msg.payload)
        if len(payload) < 12:
            self.stats.dropped["ftp_short"] += 1
            return
        seq = int.from_bytes(payload[0:2], "little")
        session, opcode = payload[2], payload[3]
        error = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_READ_OPCODES else FTP_ERR_UNKNOWN_COMMAND
        if opcode in (1, 2):  # TerminateSession, ResetSessions: nothing open, nothing to fail
            error = FTP_ERR_FAIL
        reply = bytearray(251)
        reply[0:2] = ((seq + 1) % 65536).to_bytes(2, "little")
        reply[2], reply[3], reply[4], reply[5] = session, FTP_NAK, 1, opcode
        reply[12] = error
        self._send(
            self.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(), reply)
        )

    def _param_value(self, name: str, index: int) -> None:
        spec = self.profile.param_spec(name)
        param_type = spec.param_type if spec is not None else mavlink.MAV_PARAM_TYPE_REAL32
        self._send(
            self.mav.param_value_encode(
                name.encode(),
                encode_value(self.profile.params[name], param_type, self._param_bytewise),
                param_type,
                len(self.profile.params),
                index,
            )
        )

    def _param_read(self, msg: mavlink.MAVLink_message) -> None:
        names = list(self.profile.params)
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if msg.param_index >= 0 and msg.param_index < len(names):
            name = names[msg.param_index]
        if name in self.profile.params:
            self._param_value(name, names.index(name))
        else:
            self.stats.dropped["unknown_param"] += 1

    def _param_set(self, msg: mavlink.MAVLink_message) -> None:
        """PARAM_SET: store a valid value and echo PARAM_VALUE; an invalid one is refused, told in a
        STATUSTEXT, and answered with the unchanged value so the ground station shows the truth."""
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        spec = self.profile.param_spec(name)
        if spec is None or name not in self.profile.params:
            self.profile.reject("param_set", f"PARAM_SET refused: {name} unknown"[:50])
            return
        value = decode_value(msg.param_value, spec.param_type, self._param_bytewise)
        problem = check_value(spec, value)
        if problem is not None:
            self.profile.reject("param_set", f"{name}: {problem}"[:50])
        else:
            self.profile.params[name] = value
        self._param_value(name, list(self.profile.params).index(name))

    # -- output ------------------------------------------------------------------------------
    def _send(self, msg: mavlink.MAVLink_message) -> None:
        if self.mav.signing.sign_outgoing:
            advance_signing_timestamp(self.mav, self._unix_clock())
        self._out.append(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        self.stats.sent += 1

    def update_state(
        self, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray, accel_ned_m_s2: FloatArray
    ) -> None:
        """Give the endpoint the vehicle's latest physics snapshot.

        Views are kept, not copies: telemetry is encoded right after the step that produced them.
        The first snapshot's position is the vehicle's home (HOME_POSITION), where it booted.
        """
        if self._home_ned_m is None:
            self._home_ned_m = np.array(pos_ned_m, dtype=np.float64)
        self._pos_ned_m = pos_ned_m
        self._vel_ned_m_s = vel_ned_m_s
        self._accel_ned_m_s2 = accel_ned_m_s2

    def poll(self, t: float) -> list[bytes]:
        """Queue due telemetry and STATUSTEXTs at ``t`` [s since boot]; return and clear the frames."""
        self._t = t
        for severity, text in self.profile.events:
            self._send(self.mav.statustext_encode(severity, text.encode()[:50]))
        self.profile.events.clear()
        if t >= self._earliest_due:  # most physics ticks have no telemetry due: skip the scan
            for msg_id, interval in self.intervals_s.items():
                if interval <= 0 or t < self._next_due[msg_id]:
                    continue
                # Keep the phase but never burst to catch up after a stall.
                self._next_due[msg_id] = max(self._next_due[msg_id] + interval, t)
                self._send(self._encode(msg_id, t))
            self._update_earliest_due()
        out, self._out = self._out, []
        return out

    def _update_earliest_due(self) -> None:
        streamed = [self._next_due[m] for m, interval in self.intervals_s.items() if interval > 0]
        self._earliest_due = min(streamed, default=math.inf)

    def _encode(self, msg_id: int, t: float) -> mavlink.MAVLink_message:
        mav, prof = self.mav, self.profile
        boot_ms = int(t * 1000) & 0xFFFFFFFF
        pos, vel, acc = self._pos_ned_m, self._vel_ned_m_s, self._accel_ned_m_s2
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            base, custom, status = prof.heartbeat_fields()
            return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, prof.autopilot, base, custom, status)
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            # As ArduPilot: a subsystem that is absent (geofence) reports healthy, not failed. As
            # both autopilots: the pre-arm bit is healthy once arming would pass (always when
            # armed); ground stations (MAVSDK's is_armable, QGC's "Ready To Fly") read it.
            present = SENSORS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
            health = SENSORS | mavlink.MAV_SYS_STATUS_GEOFENCE
            if prof.armed or t >= prof.prearm_delay_s:
                health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
            return mav.sys_status_encode(present, present, health, 100, 12600, 500, 100, 0, 0, 0, 0, 0, 0)
        if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, prof.landed_state)
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mav.local_position_ned_encode(boot_ms, *pos.tolist(), *vel.tolist())
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            # A multicopter tilts into its acceleration: small-angle roll/pitch from the forward
            # and right components of a / g at its heading.
            cos_yaw, sin_yaw = math.cos(prof.yaw_rad), math.sin(prof.yaw_rad)
            accel_forward = cos_yaw * float(acc[0]) + sin_yaw * float(acc[1])
            accel_right = -sin_yaw * float(acc[0]) + cos_yaw * float(acc[1])
            pitch = -math.atan2(accel_forward, 9.81)
            roll = math.atan2(accel_right, 9.81)
            return mav.attitude_encode(boot_ms, roll, pitch, prof.yaw_rad, 0.0, 0.0, prof.yaw_rate_rad_s)
        if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = self.lat_lon_alt(pos)
            return mav.global_position_int_encode(
                boot_ms,
                int(lat * 1e7),
                int(lon * 1e7),
                int(alt * 1000),
                int(-pos[2] * 1000),
                *(int(np.clip(v * 100, -32767, 32767)) for v in vel),
                int(round(math.degrees(prof.yaw_rad) * 100)) % 36000,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            # Each vehicle's home is where it started, in the shared local frame whose origin is
            # ``home_lat_lon_alt``: the GLOBAL_POSITION_INT and GLOBAL_INT setpoints use that frame.
            home = self._home_ned_m if self._home_ned_m is not None else np.zeros(3)
            lat, lon, alt = self.lat_lon_alt(home)
            return mav.home_position_encode(
                int(lat * 1e7), int(lon * 1e7), int(alt * 1000), *home.tolist(), (1, 0, 0, 0), 0, 0, 0
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME:
            return mav.system_time_encode(int(time.time() * 1e6), boot_ms)
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return mav.autopilot_version_encode(
                CAPABILITIES | PARAM_ENCODING.get(prof.name, 0),
                0x04050000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.config.system_id,
            )  # fmt: skip
        raise ValueError(f"msg_id: {msg_id} is not produced by the simhost")

    def lat_lon_alt(self, pos_ned_m: FloatArray) -> tuple[float, float, float]:
        """Local NED [m] -> (lat deg, lon deg, alt m AMSL) around home (flat-Earth, fine over km)."""
        lat0, lon0, alt0 = self.config.home_lat_lon_alt
        lat = lat0 + math.degrees(float(pos_ned_m[0]) / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(float(pos_ned_m[1]) / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return lat, lon, alt0 - float(pos_ned_m[2])


MAX_DATAGRAM_BYTES = 1200
"""Frames due together go out in one datagram up to this size (under the 1280-byte IPv6 minimum
MTU, so no link fragments it): one ``sendto`` and one wake-up of the receiver per vehicle and tick
instead of one per frame. pymavlink (MAVProxy), QGroundControl and the bridge read a datagram as a
stream of whole frames."""


def batch_frames(frames: Sequence[bytes]) -> list[bytes]:
    """Whole frames joined, in order, into datagrams of at most ``MAX_DATAGRAM_BYTES`` (a longer
    frame alone)."""
    if len(frames) == 1:
        return list(frames)
    out: list[bytes] = []
    pending: list[bytes] = []
    size = 0
    for frame in frames:
        if pending and size + len(frame) > MAX_DATAGRAM_BYTES:
            out.append(b"".join(pending))
            pending, size = [], 0
        pending.append(frame)
        size += len(frame)
    if pending:
        out.append(b"".join(pending))
    return out


def step_endpoints(fleet: Fleet, endpoints: Sequence[MavlinkEndpoint], t: float, dt_s: float) -> None:
    """One physics tick: every profile decides its setpoint from the same snapshot, then the fleet steps."""
    pos, vel = fleet.pos_ned_m, fleet.vel_ned_m_s
    u = np.stack([ep.profile.control(t, pos[i], vel[i]) for i, ep in enumerate(endpoints)])
    fleet.step(t, u, dt_s)
    pos, vel, acc = fleet.pos_ned_m, fleet.vel_ned_m_s, fleet.accel_ned_m_s2
    for i, ep in enumerate(endpoints):
        ep.profile.advance_yaw(dt_s)
        ep.update_state(pos[i], vel[i], acc[i])


@dataclass
class HostStats:
    """Loop health: ticks on time (physics + telemetry), ticks the loop was late for (replayed as
    physics steps), physics steps done in all, and time skipped beyond the replay limit [s]."""

    ticks: int = 0
    overruns: int = 0
    steps: int = 0
    time_lost_s: float = 0.0
    datagrams_in: int = 0
    datagrams_out: int = 0
    send_errors: int = 0
    peers_refused: int = 0


class SimHost:
    """N vehicles on N UDP sockets, one thread, fixed physics rate.

    Parameters
    ----------
    fleet : Fleet
    endpoints : sequence of MavlinkEndpoint
        One per fleet row.
    ports : sequence of int
        UDP port per vehicle (0 = ephemeral; read the bound ones from ``ports`` after start).
    physics_rate_hz : float
    bind_host : str
    clock : callable
        Monotonic time [s]; the host's boot is its first reading.
    udpout : sequence of (host, port) or None, optional
        Per vehicle, a ground station's address it also sends to from boot on, whether or not it
        was heard from (as SITL's ``udpout`` / ``-u``); None or absent: listen only.
    """

    def __init__(
        self,
        fleet: Fleet,
        endpoints: Sequence[MavlinkEndpoint],
        ports: Sequence[int],
        physics_rate_hz: float = 200.0,
        bind_host: str = "127.0.0.1",
        clock: Callable[[], float] = time.monotonic,
        udpout: Sequence[tuple[str, int] | None] | None = None,
    ) -> None:
        if not (len(endpoints) == len(ports) == fleet.count):
            raise ValueError("endpoints, ports and fleet must have one entry per vehicle")
        if udpout is not None and len(udpout) != fleet.count:
            raise ValueError("udpout: must have one entry (or None) per vehicle")
        self.udpout: list[tuple[str, int] | None] = (
            list(udpout) if udpout is not None else [None] * fleet.count
        )
        if not (math.isfinite(physics_rate_hz) and physics_rate_hz > 0):
            raise ValueError(f"physics_rate_hz: must be > 0, got {physics_rate_hz}")
        self.fleet = fleet
        self.endpoints = list(endpoints)
        self.dt_s = 1.0 / physics_rate_hz
        self.clock = clock
        self.stats = HostStats()
        self.peers: list[dict[tuple[str, int], float]] = [{} for _ in endpoints]
        self.sockets: list[socket.socket] = []
        self.selector = selectors.DefaultSelector()
        for index, port in enumerate(ports):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((bind_host, port))
            sock.setblocking(False)
            self.sockets.append(sock)
            self.selector.register(sock, selectors.EVENT_READ, index)
        self.ports = [sock.getsockname()[1] for sock in self.sockets]
        self.t0 = clock()
        for i, ep in enumerate(self.endpoints):
            ep.update_state(fleet.pos_ned_m[i], fleet.vel_ned_m_s[i], fleet.accel_ned_m_s2[i])

    def close(self) -> None:
        """Close every socket."""
        self.selector.close()
        for sock in self.sockets:
            sock.close()

    def _read(self, index: int, t: float) -> None:
        sock = self.sockets[index]
        for _ in range(256):  # bounded so one flooded socket cannot starve the physics
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.stats.send_errors += 1  # ICMP port unreachable surfaces here on Linux
                return
            self.stats.datagrams_in += 1
            before = self.endpoints[index].stats.received
            self.endpoints[index].receive(data, t)
            if self.endpoints[index].stats.received > before:
                peers = self.peers[index]
                if addr in peers or len(peers) < MAX_PEERS:
                    peers[addr] = t
                else:
                    self.stats.peers_refused += 1

    def _flush(self, index: int, t: float) -> None:
        out = self.endpoints[index].poll(t)
        if not out:
            return  # most physics ticks: nothing due (peers expire on the next send, >= 1 Hz)
        peers = self.peers[index]
        for addr in [a for a, seen in peers.items() if t - seen > PEER_TIMEOUT_S]:
            del peers[addr]
        targets = list(peers)
        fixed = self.udpout[index]
        if fixed is not None and fixed not in peers:  # a ground station that answered is a peer too
            targets.append(fixed)
        if not targets:
            return
        sock = self.sockets[index]
        for datagram in batch_frames(out):
            for addr in targets:
                try:
                    sock.sendto(datagram, addr)
                    self.stats.datagrams_out += 1
                except OSError:
                    self.stats.send_errors += 1

    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set: read sockets, step physics on schedule, send telemetry."""
        next_tick = self.clock()
        while not stop.is_set():
            timeout = max(0.0, min(next_tick - self.clock(), 0.05))
            for key, _ in self.selector.select(timeout):
                self._read(key.data, self.clock() - self.t0)
            next_tick = self.advance(self.clock(), next_tick)

    def advance(self, now: float, next_tick: float) -> float:
        """Do the physics due at ``now`` (the host's clock) for a tick scheduled at ``next_tick``;
        returns when the next tick is due.

        Fell behind: replay the missed steps (without telemetry, which would all be stale), and
        beyond ``MAX_CATCH_UP_S`` jump, counting the time lost (``HostStats.time_lost_s``).
        """
        if now < next_tick:
            return next_tick
        behind = int((now - next_tick) / self.dt_s)
        if behind > 0:
            self.stats.overruns += behind
            replay = min(behind, int(MAX_CATCH_UP_S / self.dt_s))
            for _ in range(replay):
                step_endpoints(self.fleet, self.endpoints, next_tick - self.t0, self.dt_s)
                self.stats.steps += 1
                next_tick += self.dt_s
            if behind > replay:
                self.stats.time_lost_s += (behind - replay) * self.dt_s
                next_tick += (behind - replay) * self.dt_s
        self.tick(next_tick - self.t0, self.dt_s)
        return next_tick + self.dt_s

    def tick(self, t: float, dt_s: float) -> None:
        """One physics step at ``t`` [s since boot] and the telemetry that is due, sent to the peers."""
        step_endpoints(self.fleet, self.endpoints, t, dt_s)
        self.stats.ticks += 1
        self.stats.steps += 1
        for index in range(len(self.endpoints)):
            self._flush(index, t)
