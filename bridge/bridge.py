"""Zenoh <-> MAVLink for one vehicle or many: the agent's ENU velocity in, the vehicle's pose out.

Per vehicle a :class:`VehicleLink` owns a pymavlink connection (any pymavlink connection string:
``udpout:127.0.0.1:14560``, ``udpin:0.0.0.0:14550``, ``tcp:127.0.0.1:5760``), the start-up
sequence (:mod:`bridge.startup`), the frame transform (:mod:`bridge.frames`) and a ``.tlog``.
It streams SET_POSITION_TARGET_LOCAL_NED velocity-only (type_mask 0x0DC7, MAV_FRAME_LOCAL_NED):
each new command as soon as it arrives (at most ``MAX_RATE_FACTOR`` x the stream rate), and the
latest one repeated when ``REPEAT_GRACE / setpoint_rate_hz`` passes without a new one, then
every ``1 / setpoint_rate_hz``, so the stream never has a gap longer than 1.5 periods and adds no
hold of its own to the agent's; an agent silent for
longer than ``agent_timeout_s`` gets zero velocity streamed instead (and a log line); a vehicle
silent for longer than ``vehicle_timeout_s`` is reconnected and the sequence resumes.

:class:`Bridge` runs every link in one thread (a selector over their sockets) and connects them
to Zenoh: VelocityCommand on ``cgvf/<swarm>/cmd/<id>`` in, VehiclePose on ``cgvf/<swarm>/pose/<id>``
out, and a liveliness token ``cgvf/<swarm>/alive/bridge/<id>`` per vehicle. Zenoh callbacks only
store the latest command with its receive and send times and wake the loop through a pipe.

Start barrier (``swarm.barrier``): each vehicle's start-up phase is shown as the liveliness token
``cgvf/<swarm>/startup/vehicle/<id>/<phase>``, and ``cgvf/<swarm>/ready/vehicle/<id>`` is held
while the vehicle streams (armed, in GUIDED/OFFBOARD, holding zero velocity until its agent
commands it). The epoch may be learnt while the bridge runs: the links then keep their own
``local_clock`` (it never jumps), and swarm time is used only at the boundary -- pose stamps out,
command send times in.
"""

from __future__ import annotations

import logging
import math
import os
import selectors
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from swarm.messages import (
    RejectCounter,
    SequenceGuard,
    VelocityCommand,
    decode_or_count,
    encode_vehicle_pose,
    keys,
)

from .frames import (
    TYPE_MASK_VELOCITY_ONLY,
    VehicleTransform,
    enu_ned_swap_floats,
    origin_from_home,
    saturate_velocity_floats,
)
from .packing import (
    SET_POSITION_TARGET_LOCAL_NED,
    SET_POSITION_TARGET_LOCAL_NED_CRC_EXTRA,
    SET_POSITION_TARGET_LOCAL_NED_ID,
    pack_frame,
)
from .signing import SignatureFirstParser
from .start_paths import DEFAULT_CLEARANCE_M as START_CLEARANCE_M
from .start_paths import plan_start_paths
from .startup import Phase, StartupConfig, StartupSequence
from .tlog import TlogWriter
from .udp import VehicleUdp, VehicleUdpIn
from .vehicle_time import VehicleTime

log = logging.getLogger("bridge")

HEARTBEAT_INTERVAL_S = 1.0
MAX_EXTRAPOLATION_S = 0.2
"""Latency compensation extrapolates a command over at most this long [s]."""
MAX_RATE_FACTOR = 4.0
"""New commands are forwarded at once, but never faster than this times the setpoint rate."""
REPEAT_GRACE = 1.5
"""After a forwarded command, its first repeat waits this many setpoint periods (then one period
each): an agent commanding at the stream's rate is not repeated just before its next command
arrives a little late, which would send both and hold that command a quarter period behind the
repeat (bench/README.md, "Autogroups", fewer repeats)."""
SIGNING_EPOCH_UNIX_S = 1_420_070_400  # MAVLink 2 signing timestamps count 10 us since 2015-01-01
SETUP_SIGNING_INTERVAL_S = 1.0
HOME_REQUEST_INTERVAL_S = 1.0
TOKEN_UPDATE_INTERVAL_S = 0.05
"""The start-up phase and ready tokens follow the links' phases at most this late [s]."""
MIN_TAKEOFF_ALT_M = 2.0
RECORD_ONLY_IDS = frozenset(
    (
        mavlink.MAVLINK_MSG_ID_ATTITUDE,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    )
)
"""Telemetry the link writes to its tlog but never reads (neither here nor in :mod:`bridge.startup`):
checked (CRC, signature) and recorded without being decoded. (The start-up sequence asks for
ATTITUDE and GLOBAL_POSITION_INT at 2 Hz; a vehicle that streams them faster costs no decoding.)"""
FAST_DECODE_IDS = frozenset((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,))
"""Telemetry the link reads from every datagram (the pose, at the telemetry rate): checked as the
record-only frames are and unpacked with its struct instead of pymavlink's per-byte parser
(``bridge.udp``); anything that fails a check goes through the parser and is counted there."""


@dataclass(frozen=True)
class VehicleLinkConfig:
    """One vehicle's link settings.

    Parameters
    ----------
    robot_id : int
    url : str
        pymavlink connection string.
    transform : VehicleTransform
        Swarm frame -> vehicle local frame.
    startup : StartupConfig
    setpoint_rate_hz : float
        SET_POSITION_TARGET_LOCAL_NED stream rate (>= 10 Hz keeps PX4's and ArduPilot's timeouts far).
    max_speed_m_s, max_climb_m_s : float
        Saturation applied to every command [m/s].
    agent_timeout_s, vehicle_timeout_s : float
        Silence after which the agent's command is replaced by zero / the vehicle is reconnected [s]
        (5 s for the vehicle: ArduPilot's default GCS-failsafe timeout).
    latency_compensation : bool
        Send the agent's command extrapolated over its age (now minus the agent's send time,
        at most ``MAX_EXTRAPOLATION_S``) with the rate of its last two commands. The swarm's
        velocity command turns with the surface (~1.3 rad/s at 8 m/s on the paper's torus): 20 ms
        of transport left uncompensated is 0.2 m/s of velocity error, 0.1-0.2 m of |phi| at
        k = 0.6. Needs the agent's and the bridge's clocks to agree (one machine; chrony/PTP).
    tlog_path : path or None
    signing_key : bytes or None
        32-byte MAVLink 2 key: outgoing signed, unsigned input rejected (RADIO_STATUS, which
        radios inject unsigned, is parsed but dropped as ``unsigned:RADIO_STATUS``).
    bind_host : str or None
        ``udpout`` URLs: local address to bind to; None: the one that routes to the vehicle
        (loopback for a vehicle on 127.0.0.1). Only the vehicle's address and port are heard;
        a ``udpin`` link hears and answers only the first source of an accepted (signed) message.
    source_system, source_component : int
        Our MAVLink ids (default: a companion computer, 255/191).
    setup_signing : bool
        Install ``signing_key`` on the vehicle with SETUP_SIGNING (repeated each second until a
        signed frame comes back). The key crosses the link in clear: only over a link you trust.
    swarm_home_geo : (lat deg, lon deg, alt m) or None
        The swarm's geodetic origin: the vehicle's offset is measured from its HOME_POSITION
        against it (``transform.origin_enu_m`` is then the swarm origin's offset from this point),
        and no pose is published and no ready token held before it is known.
    initial_up_m : float or None
        With ``swarm_home_geo``: the robot's initial height in the swarm frame; the take-off
        altitude becomes the measured origin's height plus it (None: keep ``startup``'s).
    start_enu_m : (x, y, z) or None
        The robot's start point x_i(0) in the swarm frame [m]: the vehicle is flown there on a
        path kept apart from the other vehicles' (:mod:`bridge.start_paths`) and is ready only
        when holding there (None: it streams once airborne at the take-off altitude).
    """

    robot_id: int
    url: str
    transform: VehicleTransform = VehicleTransform()
    startup: StartupConfig = StartupConfig()
    setpoint_rate_hz: float = 20.0
    max_speed_m_s: float = 15.0
    max_climb_m_s: float = 5.0
    agent_timeout_s: float = 0.5
    vehicle_timeout_s: float = 5.0
    latency_compensation: bool = True
    tlog_path: Path | None = None
    signing_key: bytes | None = None
    bind_host: str | None = None
    source_system: int = 255
    source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    setup_signing: bool = False
    swarm_home_geo: tuple[float, float, float] | None = None
    initial_up_m: float | None = None
    start_enu_m: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        for name in (
            "setpoint_rate_hz",
            "max_speed_m_s",
            "max_climb_m_s",
            "agent_timeout_s",
            "vehicle_timeout_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(f"signing_key: must be 32 bytes, got {len(self.signing_key)}")
        if self.setup_signing and self.signing_key is None:
            raise ValueError("setup_signing: needs a signing_key to install")


@dataclass
class VehicleLinkStats:
    """What a link did; ``dropped`` counts rejected input by reason."""

    received: int = 0
    sent: int = 0
    setpoints_sent: int = 0
    commands_received: int = 0
    poses_published: int = 0
    reconnects: int = 0
    agent_silences: int = 0
    dropped: Counter[str] = field(default_factory=Counter)
    # over the setpoints made from an agent's command: the command's age when sent [s]
    command_ages: int = 0
    command_age_sum_s: float = 0.0
    command_age_max_s: float = 0.0

    @property
    def command_age_mean_s(self) -> float:
        return self.command_age_sum_s / self.command_ages if self.command_ages else math.nan


class VehicleLink:
    """One vehicle: MAVLink connection, start-up sequence, setpoint stream, tlog.

    Parameters
    ----------
    config : VehicleLinkConfig
    clock : callable
        Swarm time [s] (monotonic).
    unix_clock : callable
        Wall clock [s] for tlog stamps.
    publish_pose : callable, optional
        Called with (robot_id, t_swarm_s, pos_enu_m, vel_enu_m_s), each of the last two a tuple
        of 3 floats, per LOCAL_POSITION_NED.
    """

    def __init__(
        self,
        config: VehicleLinkConfig,
        clock: Callable[[], float],
        unix_clock: Callable[[], float] = time.time,
        publish_pose: Callable[[int, float, tuple[float, ...], tuple[float, ...]], None] | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.unix_clock = unix_clock
        self.publish_pose = publish_pose
        self.stats = VehicleLinkStats()
        startup = config.startup
        if config.start_enu_m is not None:
            startup = replace(startup, fly_to_start=True)
        self.sequence = StartupSequence(startup, name=f"vehicle {config.robot_id}")
        self.tlog = TlogWriter(config.tlog_path) if config.tlog_path is not None else None
        # (velocity ENU, received at, sent at by the agent, rate from the previous command)
        self._command: tuple[tuple[float, ...], float, float | None, tuple[float, ...] | None] | None = None
        self.fresh = False  # a command arrived that has not been sent yet
        self._last_setpoint_t = -math.inf
        self._repeat_after_s = 1.0 / config.setpoint_rate_hz
        """How long after the last setpoint the next is due without a new command [s]."""
        self._agent_silent = True
        self._next_heartbeat_t = -math.inf
        self._connected_t = 0.0
        self.last_setpoint_ned_m_s: tuple[float, ...] = (0.0, 0.0, 0.0)
        self.generation = 0
        self.vehicle_time = VehicleTime()
        """Dates poses by the vehicle's time_boot_ms, not by when this loop got to them."""
        self.transform = config.transform
        """Swarm frame -> this vehicle's local frame; measured from HOME_POSITION when asked."""
        self.origin_known = config.swarm_home_geo is None
        self._next_home_request_t = -math.inf
        self.key_confirmed = config.signing_key is None
        """A signed frame from the vehicle has passed the signature check."""
        self._next_setup_signing_t = -math.inf
        self.problem: str | None = None
        """Why the vehicle cannot be flown, in a few words (signature failures), or None."""
        self._reported: set[str] = set()
        self.conn: Any = None
        self.connect()

    # -- connection --------------------------------------------------------------------------
    def connect(self) -> None:
        """(Re)open the MAVLink connection; the sequence keeps what it knew to resume.

        A connection that cannot be opened yet (a TCP SITL still booting) is retried after
        ``vehicle_timeout_s`` by :meth:`tick`.
        """
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
            self.conn = None
        self._connected_t = self.clock()
        self._next_heartbeat_t = -math.inf
        self.generation += 1
        self.vehicle_time = VehicleTime()  # a new connection may be a rebooted or another vehicle
        try:
            if self.config.url.startswith("udpout:"):
                conn = VehicleUdp(
                    self.config.url[len("udpout:") :],
                    self.config.bind_host,
                    self.stats.dropped,
                    source_system=self.config.source_system,
                    source_component=self.config.source_component,
                )
            elif self.config.url.startswith("udpin:"):
                conn = VehicleUdpIn(
                    self.config.url[len("udpin:") :],
                    self.stats.dropped,
                    source_system=self.config.source_system,
                    source_component=self.config.source_component,
                )
            else:
                conn = mavutil.mavlink_connection(
                    self.config.url,
                    source_system=self.config.source_system,
                    source_component=self.config.source_component,
                    autoreconnect=True,
                    retries=0,
                )
        except (OSError, ConnectionError, ValueError) as exc:
            self.stats.dropped[f"connect:{type(exc).__name__}"] += 1
            log.warning(
                "vehicle %d: cannot open %s (%s): retrying", self.config.robot_id, self.config.url, exc
            )
            return
        # mavutil starts on MAVLink 1 unless $MAVLINK20 is set and, on the first v2 byte, replaces
        # conn.mav by a fresh object (dropping signing) after writing os.environ. Give it our own
        # MAVLink 2 parser up front and switch the auto-detection off. Ours checks a signature
        # before it records the stream's timestamp (bridge/signing.py).
        conn.mav = SignatureFirstParser(
            conn, srcSystem=self.config.source_system, srcComponent=self.config.source_component
        )
        conn.mav.robust_parsing = True
        if isinstance(conn, VehicleUdp | VehicleUdpIn):
            conn.record_only_ids = RECORD_ONLY_IDS
            conn.fast_decode_ids = FAST_DECODE_IDS
        conn.first_byte = False
        conn.WIRE_PROTOCOL_VERSION = "2.0"
        if self.config.signing_key is not None:
            conn.setup_signing(
                self.config.signing_key,
                sign_outgoing=True,
                allow_unsigned_callback=lambda _mav, msg_id: msg_id == mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
            )
        self.conn = conn
        log.info("vehicle %d: connected %s", self.config.robot_id, self.config.url)

    def fileno(self) -> int | None:
        """The socket to wait on (None while not connected)."""
        fd = getattr(self.conn, "fd", None)
        return int(fd) if fd is not None else None

    def close(self) -> None:
        """Close the connection and the tlog."""
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
        if self.tlog is not None:
            self.tlog.close()

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Pack (and sign), send, and record one message."""
        if self.conn is None:
            return
        self._advance_signing_timestamp()
        self._write(msg.pack(self.conn.mav))

    def _advance_signing_timestamp(self) -> None:
        if self.conn.mav.signing.sign_outgoing:
            # pymavlink only adds 1 per message; a peer that reconnects later would reject a
            # timestamp left behind the wall clock as over a minute old.
            stamp = int((self.unix_clock() - SIGNING_EPOCH_UNIX_S) * 100_000)
            self.conn.mav.signing.timestamp = max(self.conn.mav.signing.timestamp, stamp)

    def send_setpoint(self, t: float, vel_ned_m_s: Sequence[float]) -> None:
        """Stream one velocity-only SET_POSITION_TARGET_LOCAL_NED [m/s, NED], packed by
        :mod:`bridge.packing` (the same bytes as pymavlink's ``pack``, without its objects)."""
        if self.conn is None:
            return
        v = self.sequence.vehicle
        vx, vy, vz = vel_ned_m_s
        payload = SET_POSITION_TARGET_LOCAL_NED.pack(
            int(t * 1000) & 0xFFFFFFFF,
            0.0, 0.0, 0.0,
            vx, vy, vz,
            0.0, 0.0, 0.0,
            0.0, 0.0,
            TYPE_MASK_VELOCITY_ONLY,
            v.system_id,
            v.component_id,
            mavlink.MAV_FRAME_LOCAL_NED,
        )  # fmt: skip
        self._advance_signing_timestamp()
        self._write(
            pack_frame(
                self.conn.mav,
                SET_POSITION_TARGET_LOCAL_NED_ID,
                SET_POSITION_TARGET_LOCAL_NED_CRC_EXTRA,
                payload,
            )
        )

    def _write(self, buf: bytes) -> None:
        self.conn.mav.seq = (self.conn.mav.seq + 1) % 256
        self.conn.mav.total_packets_sent += 1
        try:
            self.conn.write(buf)
        except OSError as exc:
            self.stats.dropped[f"send:{type(exc).__name__}"] += 1
            return
        self.stats.sent += 1
        if self.tlog is not None:
            self.tlog.write(buf, self.unix_clock())

    # -- agent side --------------------------------------------------------------------------
    def on_command(
        self, vel_enu_m_s: Sequence[float], t_received: float, t_sent: float | None = None
    ) -> None:
        """Store the agent's latest velocity [m/s, swarm ENU] and when the agent sent it
        (``t_sent``, swarm time; None: unknown, no latency compensation); called from Zenoh's thread."""
        # in floats: numpy on one 3-vector costs more than the arithmetic, for every command
        try:
            vel = () if isinstance(vel_enu_m_s, str | bytes) else tuple(float(c) for c in vel_enu_m_s)
        except (TypeError, ValueError):
            vel = ()
        if len(vel) != 3 or not math.isfinite(sum(vel)):
            self.stats.dropped["command_invalid"] += 1
            return
        rate = None
        last = self._command
        if t_sent is not None and last is not None and last[2] is not None:
            span = t_sent - last[2]
            if 0.0 < span <= MAX_EXTRAPOLATION_S:
                rate = tuple((v - w) / span for v, w in zip(vel, last[0], strict=True))
        # one reference assignment: atomic for the loop thread
        self._command = (vel, t_received, t_sent, rate)
        self.fresh = True
        self.stats.commands_received += 1

    def commanded_ned_m_s(self, t: float) -> tuple[float, ...]:
        """The velocity to stream now [m/s, NED]: the sequence's override, the agent's, or zero if silent."""
        override = self.sequence.velocity_override_ned()
        if override is not None:
            return tuple(override.tolist())
        command = self._command
        silent = command is None or t - command[1] > self.config.agent_timeout_s
        if silent and not self._agent_silent:
            self.stats.agent_silences += 1
            age = math.inf if command is None else t - command[1]
            log.warning(
                "vehicle %d: agent silent for %.2f s: commanding zero velocity", self.config.robot_id, age
            )
        elif not silent and self._agent_silent:
            log.info("vehicle %d: agent commands received: streaming them", self.config.robot_id)
        self._agent_silent = silent
        if silent or command is None:
            return (0.0, 0.0, 0.0)
        vel_enu, _, t_sent, rate = command
        if t_sent is not None:
            age = t - t_sent
            self.stats.command_ages += 1
            self.stats.command_age_sum_s += age
            self.stats.command_age_max_s = max(self.stats.command_age_max_s, age)
            if self.config.latency_compensation and rate is not None:
                lead = min(max(age, 0.0), MAX_EXTRAPOLATION_S)
                vel_enu = tuple(v + lead * r for v, r in zip(vel_enu, rate, strict=True))
        vel_ned = enu_ned_swap_floats(*vel_enu)
        return saturate_velocity_floats(*vel_ned, self.config.max_speed_m_s, self.config.max_climb_m_s)

    # -- vehicle side ------------------------------------------------------------------------
    def pump(self) -> int:
        """Read every waiting MAVLink message; returns how many were handled."""
        handled = 0
        if self.conn is None:
            return 0
        read_frames = getattr(self.conn, "recv_frames", None)  # our UDP links: a datagram at a time
        seen = 0
        while seen < 1000:  # bounded: a flood on one link must not starve the others
            try:
                if read_frames is not None:
                    items = read_frames()
                else:
                    msg = self.conn.recv_msg()
                    items = None if msg is None else (msg,)
            except (OSError, ConnectionError) as exc:
                self.stats.dropped[f"recv:{type(exc).__name__}"] += 1
                break
            if items is None:
                break
            seen += max(1, len(items))
            for item in items:
                if isinstance(item, bytes):
                    self._accept(item)  # a checked frame the link only records
                    handled += 1
                elif self._handle_message(item):
                    handled += 1
        return handled

    def _accept(self, frame: bytes) -> None:
        """What every accepted frame does: key confirmed, source learnt, tlog, count."""
        if self.config.signing_key is not None and not self.key_confirmed:
            self.key_confirmed = True
            self.problem = None
            if self.config.setup_signing:
                log.info("vehicle %d: signing key installed (signed frames received)", self.config.robot_id)
        if isinstance(self.conn, VehicleUdpIn):
            self.conn.accept_last_source()
        if self.tlog is not None:
            self.tlog.write(frame, self.unix_clock())
        self.stats.received += 1

    def _handle_message(self, msg: Any) -> bool:
        """Act on one parsed message; False when it was dropped (counted)."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason.lower():
                data = bytes(getattr(msg, "data", b""))
                # pymavlink gives both cases one reason: the frame's incompat flag tells them apart
                signed = len(data) > 2 and data[0] == mavlink.PROTOCOL_MARKER_V2 and bool(data[2] & 0x01)
                if signed:
                    self.stats.dropped["bad_signature"] += 1
                    self._report(
                        "bad_signature",
                        "frames fail the signature check: it holds another key",
                        "clear its key, or install this run's with [mavlink] setup_signing = true",
                    )
                else:
                    self.stats.dropped["unsigned"] += 1
                    if not self.config.setup_signing:
                        self._report(
                            "unsigned",
                            "sends unsigned frames: it has no key",
                            "set [mavlink] setup_signing = true, or list it with unsigned = true",
                        )
            else:
                self.stats.dropped["bad_data"] += 1
            return False
        if self.config.signing_key is not None and not msg.get_signed():
            # Allowed through by the signing callback but never acted on: anyone can send it.
            self.stats.dropped[f"unsigned:{kind}"] += 1
            return False
        self._accept(msg.get_msgbuf())
        t = self.clock()
        self.sequence.on_message(msg, t)
        if kind == "HOME_POSITION" and not self.origin_known:
            self._measure_origin(msg)
        if kind == "LOCAL_POSITION_NED" and self.publish_pose is not None and self.origin_known:
            # in floats: numpy on one 3-vector costs more than the arithmetic, for every pose
            pos_enu = self.transform.pos_local_ned_to_swarm_enu_floats(msg.x, msg.y, msg.z)
            vel_enu = enu_ned_swap_floats(msg.vx, msg.vy, msg.vz)
            if math.isfinite(sum(pos_enu) + sum(vel_enu)):  # any NaN or inf makes it so
                # valid when the vehicle says, not when this loop got to the datagram (vehicle_time)
                t_valid = self.vehicle_time.stamp(msg.time_boot_ms, t)
                self.publish_pose(self.config.robot_id, t_valid, pos_enu, vel_enu)
                self.stats.poses_published += 1
            else:
                self.stats.dropped["pose_non_finite"] += 1
        return True

    def _report(self, kind: str, what: str, fix: str) -> None:
        """One log line per kind of problem per link (never a line per frame), and ``problem`` set."""
        self.problem = what
        if kind not in self._reported:
            self._reported.add(kind)
            log.error("vehicle %d (%s): %s: %s", self.config.robot_id, self.config.url, what, fix)

    def _measure_origin(self, msg: Any) -> None:
        """Tie the vehicle's local frame to the swarm's from its HOME_POSITION (see LinkConfig)."""
        home = self.config.swarm_home_geo
        assert home is not None
        vehicle_home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        home_local_ned = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
        if not (np.all(np.isfinite(vehicle_home)) and np.all(np.isfinite(home_local_ned))):
            self.stats.dropped["home_non_finite"] += 1
            return
        if msg.latitude == 0 and msg.longitude == 0:
            return  # no home yet (ArduPilot answers zeros before its first fix)
        origin = origin_from_home(home, vehicle_home, home_local_ned, self.config.transform.origin_enu_m)
        self.transform = VehicleTransform(origin)
        self.origin_known = True
        if self.config.initial_up_m is not None:
            takeoff = max(MIN_TAKEOFF_ALT_M, origin[2] + self.config.initial_up_m)
            self.sequence.config = replace(self.sequence.config, takeoff_alt_m=takeoff)
        log.info(
            "vehicle %d: home %.7f, %.7f, %.2f m: swarm origin at ENU %.2f, %.2f, %.2f m in its local frame",
            self.config.robot_id, *vehicle_home, *origin,
        )  # fmt: skip

    def tick(self, t: float) -> float:
        """Do what is due at swarm time ``t``; returns the next time something is due [s]."""
        seq = self.sequence
        v = seq.vehicle
        if self.config.setup_signing and not self.key_confirmed and t >= self._next_setup_signing_t:
            # Broadcast target: the vehicle's system id is not known while its frames are unsigned.
            stamp = int((self.unix_clock() - SIGNING_EPOCH_UNIX_S) * 100_000)
            self.send(mavlink.MAVLink_setup_signing_message(0, 0, self.config.signing_key, stamp))
            self._next_setup_signing_t = t + SETUP_SIGNING_INTERVAL_S
        if not self.origin_known and v.system_id and t >= self._next_home_request_t:
            self.send(
                mavlink.MAVLink_command_long_message(
                    v.system_id, v.component_id, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                    float(mavlink.MAVLINK_MSG_ID_HOME_POSITION), 0, 0, 0, 0, 0, 0,
                )
            )  # fmt: skip
            self._next_home_request_t = t + HOME_REQUEST_INTERVAL_S
        silent_since = max(seq.vehicle.last_heartbeat_t, self._connected_t)
        if t - silent_since > self.config.vehicle_timeout_s:
            # A starved process must not blame the vehicle: read what is waiting before judging.
            self.pump()
            silent_since = max(seq.vehicle.last_heartbeat_t, self._connected_t)
        if t - silent_since > self.config.vehicle_timeout_s:
            self.stats.reconnects += 1
            log.warning(
                "vehicle %d: silent for %.1f s (phase %s): reconnecting",
                self.config.robot_id,
                t - silent_since,
                seq.phase.value,
            )
            if seq.phase != Phase.WAIT_HEARTBEAT:
                seq.reset(t, "vehicle silent")
            if self.problem is not None and "silent" not in self._reported:
                # the reconnects go on (the vehicle may be fixed), but they are not silent about why
                log.error("vehicle %d: reconnecting, but: %s", self.config.robot_id, self.problem)
                self._reported.add("silent")
            self.connect()
        if t >= self._next_heartbeat_t:
            # A companion's heartbeat: lets udpout links be heard and GCS-loss failsafes stay quiet.
            self.send(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                )
            )
            self._next_heartbeat_t = t + HEARTBEAT_INTERVAL_S
        if self.origin_known:  # no take-off before the vehicle's place in the swarm frame is known
            for msg in seq.poll(t):
                self.send(msg)
        period = 1.0 / self.config.setpoint_rate_hz
        forward = self.fresh and t - self._last_setpoint_t >= period / MAX_RATE_FACTOR
        if seq.streaming and (t >= self._last_setpoint_t + self._repeat_after_s or forward):
            # a new command in this send: its repeat waits REPEAT_GRACE periods, a repeat's one
            self._repeat_after_s = period * (REPEAT_GRACE if self.fresh else 1.0)
            self.fresh = False
            vel_ned = self.commanded_ned_m_s(t)
            self.last_setpoint_ned_m_s = vel_ned
            self.send_setpoint(t, vel_ned)
            self.stats.setpoints_sent += 1
            # the repeat is due after the last send; after a stall, one send, no burst
            self._last_setpoint_t = t
        next_due = min(self._next_heartbeat_t, t + 0.05)
        if seq.streaming:
            next_due = min(next_due, self._last_setpoint_t + self._repeat_after_s)
            if self.fresh:
                next_due = min(next_due, self._last_setpoint_t + period / MAX_RATE_FACTOR)
        return next_due


PHASE_REASON_MAX_CHARS = 60
PHASE_REASON_MAX_AGE_S = 15.0


def phase_label(link: VehicleLink) -> str:
    """The phase token's last key segment: the phase, and why it is stuck when the vehicle said so.

    ``arm (PreArm: Need Position Estimate)``: the last STATUSTEXT of the last 15 s (ArduPilot
    repeats its pre-arm failures), or the link's own problem (signature failures) or the missing
    home; nothing once streaming. Key-expression characters (``/*$?#``) are dropped.
    """
    phase = link.sequence.phase
    if phase == Phase.STREAM and link.origin_known:
        return phase.value
    if phase == Phase.FLY_TO_START:
        return f"{phase.value} ({link.sequence.distance_to_start_m():.0f} m)"
    reason = link.problem
    if reason is None:
        texts = link.sequence.vehicle.statustexts
        if texts and link.clock() - texts[-1][0] <= PHASE_REASON_MAX_AGE_S:
            reason = texts[-1][1]
    if reason is None and not link.origin_known:
        reason = "waiting for HOME_POSITION"
    if not reason:
        return phase.value
    clean = "".join(ch for ch in reason if ch not in "/*$?#" and ch.isprintable()).strip()[
        :PHASE_REASON_MAX_CHARS
    ]
    return f"{phase.value} ({clean})" if clean else phase.value


class Bridge:
    """Many :class:`VehicleLink` in one thread, wired to a Zenoh session (or to nothing, in tests).

    Parameters
    ----------
    links : sequence of VehicleLinkConfig
    swarm_id : str
    clock : callable
        Swarm time [s].
    session : zenoh.Session, optional
        Open session; None runs MAVLink only (commands via :meth:`VehicleLink.on_command`).
    local_clock : callable, optional
        Monotonic time [s] for the links' own timers when ``clock`` may still jump to a newly
        learnt epoch (``swarm.clock.PendingEpochClock``); default: ``clock`` itself.
    """

    def __init__(
        self,
        links: Sequence[VehicleLinkConfig],
        swarm_id: str,
        clock: Callable[[], float],
        session: Any | None = None,
        unix_clock: Callable[[], float] = time.time,
        local_clock: Callable[[], float] | None = None,
    ) -> None:
        self.swarm_id = swarm_id
        self.swarm_clock = clock
        # the links' time base; swarm time = local + (swarm_clock() - clock()) at the boundary
        self.clock = local_clock if local_clock is not None else clock
        self.session = session
        self.rejects = RejectCounter()
        self.guard = SequenceGuard()
        self._pose_seq: dict[int, int] = {}
        self._publishers: dict[int, Any] = {}
        self._subscribers: list[Any] = []
        self._tokens: list[Any] = []
        self.start_timed_out = False
        """Set by the bridge's CLI when the start barrier gave no epoch in time."""
        self._phase_tokens: dict[int, tuple[str, Any]] = {}
        self._ready_tokens: dict[int, Any] = {}
        self.links = {
            cfg.robot_id: VehicleLink(cfg, self.clock, unix_clock, self._publish_pose) for cfg in links
        }
        # Zenoh's callback wakes the loop through this pipe, so a new command goes out at once;
        # it names the vehicle in this queue (deque: appends and pops are thread-safe).
        self._fresh_ids: deque[int] = deque()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        if session is not None:
            for robot_id in self.links:
                self._publishers[robot_id] = session.declare_publisher(keys.pose(swarm_id, robot_id))
            self._subscribers.append(session.declare_subscriber(keys.cmd_all(swarm_id), self._on_sample))
            # Presence per vehicle, so the launcher and agents see which vehicles have a bridge.
            self._tokens = [
                session.liveliness().declare_token(keys.alive(swarm_id, "bridge", robot_id))
                for robot_id in self.links
            ]

    def _on_sample(self, sample: Any) -> None:
        payload = sample.payload.to_bytes()
        local = self.clock()
        now = local + self._swarm_minus_local(local)  # swarm time, against which t_send is judged
        cmd = decode_or_count(VelocityCommand, payload, sample.key_expr, self.rejects, self.guard, now)
        if cmd is None:
            return
        link = self.links.get(cmd.robot_id)
        if link is not None:
            link.on_command(cmd.vel_enu_m_s, local, cmd.t_send - self._swarm_minus_local(local))
            self._fresh_ids.append(cmd.robot_id)
            try:
                os.write(self._wake_w, b"\0")
            except BlockingIOError:
                pass  # the pipe is full of wake-ups already: the loop is awake

    def _publish_pose(
        self, robot_id: int, t: float, pos_enu_m: tuple[float, ...], vel_enu_m_s: tuple[float, ...]
    ) -> None:
        publisher = self._publishers.get(robot_id)
        if publisher is None:
            return
        seq = self._pose_seq.get(robot_id, 0) + 1
        self._pose_seq[robot_id] = seq
        # t is a past instant of the links' clock (vehicle_time dates the pose when it was valid):
        # moved to swarm time by the clocks' difference now, not by swarm_clock() - t, which
        # would stamp every pose with the present and undo that dating
        t_swarm = t + self._swarm_minus_local(self.clock())
        publisher.put(encode_vehicle_pose(robot_id, seq, t_swarm, pos_enu_m, vel_enu_m_s))

    def _swarm_minus_local(self, local_now: float) -> float:
        """Swarm time minus the links' time (0 when they are the same clock)."""
        if self.clock is self.swarm_clock:
            return 0.0
        return self.swarm_clock() - local_now

    def _update_startup_tokens(self) -> None:
        """One phase token per vehicle, and its ready token while it streams (see the module doc)."""
        if self.session is None:
            return
        liveliness = self.session.liveliness()
        for robot_id, link in self.links.items():
            phase = link.sequence.phase
            label = phase_label(link)
            held = self._phase_tokens.get(robot_id)
            if held is None or held[0] != label:
                token = liveliness.declare_token(keys.startup(self.swarm_id, robot_id, label))
                if held is not None:
                    held[1].undeclare()
                self._phase_tokens[robot_id] = (label, token)
            streaming = phase == Phase.STREAM and link.origin_known
            if streaming and robot_id not in self._ready_tokens:
                self._ready_tokens[robot_id] = liveliness.declare_token(
                    keys.ready(self.swarm_id, "vehicle", robot_id)
                )
            elif not streaming and robot_id in self._ready_tokens:
                self._ready_tokens.pop(robot_id).undeclare()

    def _drain_wake_ups(self) -> None:
        try:
            while os.read(self._wake_r, 4096):
                pass
        except BlockingIOError:
            pass

    def _plan_start_paths(self) -> None:
        """Once every vehicle that flies to its start point is placed in the swarm frame (origin
        and position known), plan all their paths together so that they stay apart."""
        flying = [
            link
            for link in self.links.values()
            if link.config.start_enu_m is not None and not link.sequence.start_path_known
        ]
        if not flying or any(not x.origin_known or x.sequence.vehicle.pos_ned_m is None for x in flying):
            return
        here = np.array(
            [x.transform.pos_local_ned_to_swarm_enu(x.sequence.vehicle.pos_ned_m) for x in flying]
        )
        start = np.array([x.config.start_enu_m for x in flying], dtype=np.float64)
        plan = plan_start_paths(here, start, START_CLEARANCE_M)
        if plan.unresolved:
            pairs = ", ".join(
                f"{flying[a].config.robot_id}-{flying[b].config.robot_id} {gap:.1f} m"
                for a, b, gap in plan.unresolved[:8]
            )
            more = f" and {len(plan.unresolved) - 8} more" if len(plan.unresolved) > 8 else ""
            log.warning(
                "start paths: %d pairs come closer than %.1f m whatever the layers (%s%s): a vehicle "
                "takes off under another's start point or two cross each other's take-off point",
                len(plan.unresolved), START_CLEARANCE_M, pairs, more,
            )  # fmt: skip
        for link, path in zip(flying, plan.paths, strict=True):
            local = link.transform.pos_swarm_enu_to_local_ned(path.waypoints_enu_m[1:])
            link.sequence.set_start_path(local, max(MIN_TAKEOFF_ALT_M, -float(local[0, 2])))
            up = path.transfer_up_m
            layer = "vertical" if up is None else f"transfer at z = {up:.1f} m"
            log.info(
                "vehicle %d: %.1f m to its start point (%s)", link.config.robot_id, path.length_m, layer
            )

    def run(self, stop: threading.Event) -> None:
        """Serve every link until ``stop`` is set, then close them."""
        selector = selectors.DefaultSelector()
        selector.register(self._wake_r, selectors.EVENT_READ, None)
        registered: dict[int, tuple[int, int | None]] = {}
        due: dict[int, float] = {}
        reconnected = True  # register every link's socket on the first pass
        earliest_due = -math.inf
        next_tokens_t = -math.inf
        try:
            while not stop.is_set():
                if reconnected:
                    reconnected = False
                    for robot_id, link in self.links.items():
                        # Re-register after a reconnect: a closed fd's number may be reused by the new socket.
                        fd = link.fileno()
                        if registered.get(robot_id) != (link.generation, fd):
                            old = registered.pop(robot_id, None)
                            if old is not None and old[1] is not None:
                                try:
                                    selector.unregister(old[1])
                                except (KeyError, ValueError, OSError):
                                    pass
                            if fd is not None:
                                selector.register(fd, selectors.EVENT_READ, robot_id)
                            registered[robot_id] = (link.generation, fd)
                t = self.clock()
                if t >= next_tokens_t:
                    # Phases change a few times per vehicle per run: looked at on a timer, not
                    # on each of the loop's wake-ups (one per telemetry datagram).
                    self._update_startup_tokens()
                    self._plan_start_paths()
                    next_tokens_t = t + TOKEN_UPDATE_INTERVAL_S
                # Only links with something due, and no scan at all before the earliest is: incoming
                # telemetry and commands wake the loop ~40 times a second per vehicle, and looking at
                # every link on each wake-up would cost N times that.
                if t >= earliest_due:
                    for robot_id, link in self.links.items():
                        if t >= due.get(robot_id, -math.inf):
                            generation = link.generation
                            due[robot_id] = link.tick(t)
                            if link.generation != generation or link.fileno() != registered[robot_id][1]:
                                reconnected = True
                    earliest_due = min(due.values())
                timeout = min(max(0.0, earliest_due - self.clock()), 0.05)
                for key, _ in selector.select(timeout):
                    if key.data is None:
                        self._drain_wake_ups()
                        while self._fresh_ids:  # the vehicles whose agent sent a new command
                            due[self._fresh_ids.popleft()] = -math.inf
                            earliest_due = -math.inf
                    else:
                        self.links[key.data].pump()
        finally:
            selector.close()
            os.close(self._wake_r)
            os.close(self._wake_w)
            for link in self.links.values():
                link.close()
            for sub in self._subscribers:
                sub.undeclare()
            for pub in self._publishers.values():
                pub.undeclare()
            for token in self._tokens:
                token.undeclare()
            for _, token in self._phase_tokens.values():
                token.undeclare()
            for token in self._ready_tokens.values():
                token.undeclare()
