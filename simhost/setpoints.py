"""SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT decoded as each autopilot decodes them.

The vehicle decodes type_mask itself, as an autopilot does, rather than sharing the bridge's
encoder: a shared mistake would then be invisible to the tests.

type_mask bits (POSITION_TARGET_TYPEMASK): 0-2 x, y, z; 3-5 vx, vy, vz; 6-8 ax, ay, az;
9 force; 10 yaw; 11 yaw rate. A set bit ignores that field. Both autopilots treat a group as
ignored when any of its bits is set (ArduPilot's ``packet.type_mask & POS_IGNORE``; PX4 the same),
so 0x0DC7 (the bridge's velocity-only) and MAVSDK's 0x09C7 (VelocityNedYaw) are both velocity
setpoints, with and without yaw.

Which combinations are flown (ArduPilot Copter GUIDED, ``handle_message_set_position_target_local_ned``):
position; velocity (+ acceleration feed-forward); position + velocity (+ acceleration); acceleration
alone. Anything else (position + acceleration without velocity, nothing at all) makes ArduPilot
stop: ``mode_guided.init(true)`` holds the current position. A force setpoint (bit 9 with
acceleration used) is silently ignored. Frames: LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED,
BODY_OFFSET_NED; any other frame also stops the vehicle. No COMMAND_ACK either way.

PX4 offboard (``MavlinkReceiver::handle_message_set_position_target_local_ned``): every non-empty
combination of position, velocity and acceleration (the position controller takes NaN for what is
ignored); a message with all three ignored is no setpoint; force setpoints are not supported
(dropped with a warning); the same four local frames; others are refused with "coordinate frame
unsupported". GLOBAL_INT: ArduPilot takes GLOBAL_INT (AMSL), GLOBAL_RELATIVE_ALT_INT and
GLOBAL_TERRAIN_ALT_INT (here flat ground at home altitude); PX4 takes the first two.

Frame semantics (both): LOCAL_NED is relative to the local origin (home); LOCAL_OFFSET_NED
positions are offsets from the current position; BODY_NED velocities / accelerations are rotated
from the vehicle's heading (forward, right, down) into NED, positions are offsets from the current
position rotated the same way; BODY_OFFSET_NED as BODY_NED. Yaw in a body frame is relative to
the current heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from cgvf.types import FloatArray

POSITION_BITS = 0x0007
VELOCITY_BITS = 0x0038
ACCELERATION_BITS = 0x01C0
FORCE_BIT = 0x0200
YAW_BIT = 0x0400
YAW_RATE_BIT = 0x0800

LOCAL_FRAMES = (
    mavlink.MAV_FRAME_LOCAL_NED,
    mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
    mavlink.MAV_FRAME_BODY_NED,
    mavlink.MAV_FRAME_BODY_OFFSET_NED,
)
BODY_FRAMES = (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
OFFSET_FRAMES = (mavlink.MAV_FRAME_LOCAL_OFFSET_NED, *BODY_FRAMES)
GLOBAL_FRAMES = {
    "ardupilot": (
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    ),
    "px4": (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT),
}
EARTH_RADIUS_M = 6_378_137.0


@dataclass(frozen=True)
class Target:
    """A decoded setpoint in local NED; a field is None where the type_mask ignores it.

    Attributes: ``pos_ned_m`` [m], ``vel_ned_m_s`` [m/s], ``accel_ned_m_s2`` [m/s^2] (each (3,)),
    ``yaw_rad`` (heading, 0 = north, clockwise) and ``yaw_rate_rad_s``.
    """

    pos_ned_m: FloatArray | None = None
    vel_ned_m_s: FloatArray | None = None
    accel_ned_m_s2: FloatArray | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None

    @property
    def kind(self) -> str:
        """"position", "velocity", "position+velocity", "acceleration", ... (used fields joined by +)."""
        used = [
            name
            for name, value in (
                ("position", self.pos_ned_m),
                ("velocity", self.vel_ned_m_s),
                ("acceleration", self.accel_ned_m_s2),
            )
            if value is not None
        ]
        return "+".join(used) or "none"


@dataclass(frozen=True)
class Decoded:
    """The outcome of decoding: a ``target`` to fly, or a ``reason`` it is not flown and ``action``:
    "stop" (ArduPilot holds position), "ignore" (nothing changes)."""

    target: Target | None = None
    reason: str = ""
    action: str = "ignore"
    text: str = ""


def rotate_body_to_ned(vec_frd: FloatArray, yaw_rad: float) -> FloatArray:
    """(forward, right, down) -> (north, east, down) for a vehicle heading ``yaw_rad``."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    f, r, d = (float(v) for v in vec_frd)
    return np.array([c * f - s * r, s * f + c * r, d])


def global_to_local_ned(
    lat_deg: float, lon_deg: float, alt_m: float, frame: int, home_lat_lon_alt: tuple[float, float, float]
) -> FloatArray:
    """A GLOBAL_INT position -> local NED [m] around home (the inverse of the telemetry's flat Earth).

    ``alt_m`` is AMSL for MAV_FRAME_GLOBAL_INT, above home otherwise (terrain: flat ground at home).
    """
    lat0, lon0, alt0 = home_lat_lon_alt
    north = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
    east = math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    up = alt_m - alt0 if frame == mavlink.MAV_FRAME_GLOBAL_INT else alt_m
    return np.array([north, east, -up])


def decode(
    autopilot: str,
    type_mask: int,
    frame: int,
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
    accel: tuple[float, float, float],
    yaw_rad: float,
    yaw_rate_rad_s: float,
    pos_now_ned_m: FloatArray,
    yaw_now_rad: float,
    global_home: tuple[float, float, float] | None = None,
) -> Decoded:
    """Decode one setpoint message for ``autopilot`` ("ardupilot" | "px4").

    ``global_home`` is given for SET_POSITION_TARGET_GLOBAL_INT (``pos`` is then lat [deg],
    lon [deg], alt [m]); None for the local message.
    """
    stop = "stop" if autopilot == "ardupilot" else "ignore"
    frames = LOCAL_FRAMES if global_home is None else GLOBAL_FRAMES[autopilot]
    if frame not in frames:
        return Decoded(reason="frame", action=stop, text=f"Setpoint rejected: frame {frame} unsupported")
    use_pos = not type_mask & POSITION_BITS
    use_vel = not type_mask & VELOCITY_BITS
    use_acc = not type_mask & ACCELERATION_BITS
    if type_mask & FORCE_BIT and use_acc:
        return Decoded(reason="force", text="Setpoint rejected: force not supported")
    if autopilot == "ardupilot":
        # ArduPilot's branches: pos+vel(+acc), vel(+acc), acc alone, pos alone; else stop.
        flown = use_vel or (use_acc and not use_pos) or (use_pos and not use_acc)
    else:
        flown = use_pos or use_vel or use_acc
    if not flown:
        return Decoded(
            reason="type_mask", action=stop, text=f"Setpoint rejected: type_mask 0x{type_mask:04X}"
        )
    body = global_home is None and frame in BODY_FRAMES
    offset = global_home is None and frame in OFFSET_FRAMES

    def vector(values: tuple[float, float, float]) -> FloatArray:
        vec = np.array(values, dtype=np.float64)
        return rotate_body_to_ned(vec, yaw_now_rad) if body else vec

    target_pos = None
    if use_pos:
        if global_home is not None:
            target_pos = global_to_local_ned(*pos, frame, global_home)
        else:
            target_pos = vector(pos)
            if offset:
                target_pos = target_pos + np.asarray(pos_now_ned_m, dtype=np.float64)
    yaw = None
    if not type_mask & YAW_BIT:
        yaw = float(yaw_rad) + (yaw_now_rad if body else 0.0)
    return Decoded(
        Target(
            pos_ned_m=target_pos,
            vel_ned_m_s=vector(vel) if use_vel else None,
            accel_ned_m_s2=vector(accel) if use_acc else None,
            yaw_rad=yaw,
            yaw_rate_rad_s=None if type_mask & YAW_RATE_BIT else float(yaw_rate_rad_s),
        )
    )
