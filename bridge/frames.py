"""Frames, saturation and type_mask: the only place where the swarm's ENU meets MAVLink's NED.

The swarm works in ENU (ROS REP 103); MAVLink's ``MAV_FRAME_LOCAL_NED`` is north-east-down
about the vehicle's local origin (its EKF origin, usually where it armed). A per-vehicle
:class:`VehicleTransform` holds where the swarm frame's origin sits in the vehicle's local
frame, so that the paper's torus (which dips to z = -2 m) flies at a safe altitude and vehicles
whose local origins differ share one swarm frame. Every conversion goes through
:func:`enu_ned_swap`, the one ENU <-> NED function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from cgvf.types import FloatArray

# SET_POSITION_TARGET_LOCAL_NED type_mask bits (POSITION_TARGET_TYPEMASK): a set bit means "ignore".
TYPE_MASK_BITS: dict[int, str] = {
    1 << 0: "X_IGNORE",
    1 << 1: "Y_IGNORE",
    1 << 2: "Z_IGNORE",
    1 << 3: "VX_IGNORE",
    1 << 4: "VY_IGNORE",
    1 << 5: "VZ_IGNORE",
    1 << 6: "AX_IGNORE",
    1 << 7: "AY_IGNORE",
    1 << 8: "AZ_IGNORE",
    1 << 9: "FORCE_SET",
    1 << 10: "YAW_IGNORE",
    1 << 11: "YAW_RATE_IGNORE",
}
POSITION_IGNORE = 0b000_000_000_111
VELOCITY_IGNORE = 0b000_000_111_000
ACCEL_IGNORE = 0b000_111_000_000
YAW_IGNORE = 1 << 10
YAW_RATE_IGNORE = 1 << 11
TYPE_MASK_VELOCITY_ONLY = POSITION_IGNORE | ACCEL_IGNORE | YAW_IGNORE | YAW_RATE_IGNORE
"""0x0DC7 = 3527: use vx, vy, vz only (MAVSDK's and ArduPilot's documented velocity-only mask)."""
TYPE_MASK_POSITION_ONLY = VELOCITY_IGNORE | ACCEL_IGNORE | YAW_IGNORE | YAW_RATE_IGNORE
"""0x0DF8 = 3576: use x, y, z only."""


def enu_ned_swap(vec: FloatArray) -> FloatArray:
    """Convert ENU <-> NED (the map is its own inverse): (a, b, c) -> (b, a, -c).

    This is the one ENU <-> NED map of the code base: everything else calls it, or its one-vector
    float form ``enu_ned_swap_floats``.

    Parameters
    ----------
    vec : array, shape (3,) or (N, 3)
        Positions [m] or velocities [m/s] in one of the two frames.

    Returns
    -------
    array, same shape
        The same vectors in the other frame.
    """
    arr = np.asarray(vec, dtype=np.float64)
    if arr.shape[-1:] != (3,):
        raise ValueError(f"vec: last axis must have length 3, got shape {arr.shape}")
    # one gather and one product (np.stack of three views cost 5x more; the bridge calls this
    # for every pose and every setpoint of every vehicle)
    return arr[..., _SWAP] * _FLIP


_SWAP = np.array([1, 0, 2])
_FLIP = np.array([1.0, 1.0, -1.0])


def enu_ned_swap_floats(a: float, b: float, c: float) -> tuple[float, float, float]:
    """``enu_ned_swap`` of one vector given as three floats: (a, b, c) -> (b, a, -c), the same
    values (the bridge's per-pose path, where numpy on one 3-vector costs more than the map)."""
    return float(b), float(a), -float(c)


@dataclass(frozen=True)
class VehicleTransform:
    """Where the swarm frame sits in one vehicle's local frame (a pure translation).

    Parameters
    ----------
    origin_enu_m : tuple of 3 floats
        The swarm frame's origin expressed in the vehicle's local ENU frame [m]; with
        (0, 0, 10) the swarm's z = 0 flies 10 m above the vehicle's local origin.
    """

    origin_enu_m: tuple[float, float, float] = (0.0, 0.0, 10.0)

    def __post_init__(self) -> None:
        if len(self.origin_enu_m) != 3 or not all(np.isfinite(self.origin_enu_m)):
            raise ValueError(f"origin_enu_m: must be 3 finite numbers, got {self.origin_enu_m!r}")

    def pos_swarm_enu_to_local_ned(self, pos_enu_m: FloatArray) -> FloatArray:
        """Swarm-frame ENU position (3,) or (N, 3) [m] -> vehicle local NED [m]."""
        return enu_ned_swap(np.asarray(pos_enu_m, dtype=np.float64) + np.asarray(self.origin_enu_m))

    def pos_local_ned_to_swarm_enu(self, pos_ned_m: FloatArray) -> FloatArray:
        """Vehicle local NED position (3,) or (N, 3) [m] -> swarm-frame ENU [m]."""
        return enu_ned_swap(pos_ned_m) - np.asarray(self.origin_enu_m)

    def pos_local_ned_to_swarm_enu_floats(self, north: float, east: float, down: float) -> tuple[float, ...]:
        """``pos_local_ned_to_swarm_enu`` of one position given as floats [m], as a tuple."""
        ox, oy, oz = self.origin_enu_m
        e, n, u = enu_ned_swap_floats(north, east, down)
        return e - ox, n - oy, u - oz

    @staticmethod
    def vel_enu_to_ned(vel_enu_m_s: FloatArray) -> FloatArray:
        """Velocity ENU -> NED [m/s]; a translation of frames leaves velocities unchanged."""
        return enu_ned_swap(vel_enu_m_s)

    @staticmethod
    def vel_ned_to_enu(vel_ned_m_s: FloatArray) -> FloatArray:
        """Velocity NED -> ENU [m/s]."""
        return enu_ned_swap(vel_ned_m_s)


EARTH_RADIUS_M = 6_378_137.0
"""WGS-84 equatorial radius; a local tangent plane at this radius is within centimetres over
the few kilometres a swarm spans."""


def geodetic_to_enu_m(point: tuple[float, float, float], reference: tuple[float, float, float]) -> FloatArray:
    """(lat deg, lon deg, alt m) -> ENU [m] about ``reference``, on the local tangent plane (3,)."""
    lat0 = math.radians(reference[0])
    north = math.radians(point[0] - reference[0]) * EARTH_RADIUS_M
    east = math.radians(point[1] - reference[1]) * EARTH_RADIUS_M * math.cos(lat0)
    return np.array([east, north, point[2] - reference[2]])


def origin_from_home(
    swarm_home_geo: tuple[float, float, float],
    vehicle_home_geo: tuple[float, float, float],
    vehicle_home_local_ned_m: FloatArray,
    swarm_origin_enu_m: tuple[float, float, float],
) -> tuple[float, float, float]:
    """Where the swarm frame's origin sits in one vehicle's local ENU frame [m].

    The swarm's origin is ``swarm_origin_enu_m`` from the geodetic point ``swarm_home_geo``
    (``[mavlink] home`` and ``origin_enu_m``); the vehicle reports its home geodetically and in
    its local NED frame (HOME_POSITION), so its local origin is its home minus that offset.
    """
    home_in_swarm_home_enu = geodetic_to_enu_m(vehicle_home_geo, swarm_home_geo)
    local_origin_enu = home_in_swarm_home_enu - enu_ned_swap(np.asarray(vehicle_home_local_ned_m))
    origin = np.asarray(swarm_origin_enu_m, dtype=np.float64) - local_origin_enu
    return (float(origin[0]), float(origin[1]), float(origin[2]))


def saturate_velocity(
    vel_m_s: FloatArray, max_speed_m_s: float, max_climb_m_s: float | None = None
) -> FloatArray:
    """Scale a velocity down to the vehicle's limits, keeping its direction.

    Parameters
    ----------
    vel_m_s : array, shape (3,) or (N, 3)
        Velocity [m/s] in any frame whose third axis is vertical (ENU or NED).
    max_speed_m_s : float
        Largest norm allowed [m/s].
    max_climb_m_s : float, optional
        Largest |vertical component| allowed [m/s]; the whole vector is scaled so the
        direction is kept.

    Returns
    -------
    array, same shape
        The saturated velocity. Non-finite input raises ``ValueError`` rather than being
        coerced: a NaN command must be refused upstream, not flown.
    """
    vel = np.asarray(vel_m_s, dtype=np.float64)
    if vel.shape == (3,):  # one vehicle's command
        return np.array(saturate_velocity_floats(*vel.tolist(), max_speed_m_s, max_climb_m_s))
    if not max_speed_m_s > 0:
        raise ValueError(f"max_speed_m_s: must be > 0, got {max_speed_m_s!r}")
    if not np.all(np.isfinite(vel)):
        raise ValueError(f"vel_m_s: must be finite, got {vel!r}")
    speed = np.linalg.norm(vel, axis=-1, keepdims=True)
    scale = np.minimum(1.0, max_speed_m_s / np.maximum(speed, 1e-300))
    if max_climb_m_s is not None:
        vertical = np.abs(vel[..., 2:3])
        scale = np.minimum(scale, max_climb_m_s / np.maximum(vertical, 1e-300))
    return vel * scale


def saturate_velocity_floats(
    vx: float, vy: float, vz: float, max_speed_m_s: float, max_climb_m_s: float | None = None
) -> tuple[float, float, float]:
    """``saturate_velocity`` of one velocity given as three floats [m/s], as a tuple: the bridge's
    per-setpoint path, where numpy on one 3-vector costs more than the arithmetic."""
    if not max_speed_m_s > 0:
        raise ValueError(f"max_speed_m_s: must be > 0, got {max_speed_m_s!r}")
    vx, vy, vz = float(vx), float(vy), float(vz)
    if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(vz)):
        raise ValueError(f"vel_m_s: must be finite, got {(vx, vy, vz)!r}")
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    factor = min(1.0, max_speed_m_s / max(speed, 1e-300))
    if max_climb_m_s is not None:
        factor = min(factor, max_climb_m_s / max(abs(vz), 1e-300))
    return vx * factor, vy * factor, vz * factor


def describe_type_mask(type_mask: int) -> str:
    """Name a POSITION_TARGET_TYPEMASK, e.g. 3527 -> "velocity-only (X|Y|Z|AX|AY|AZ|YAW|YAW_RATE ignored)"."""
    names = [name.removesuffix("_IGNORE") for bit, name in TYPE_MASK_BITS.items() if type_mask & bit]
    kind = {
        TYPE_MASK_VELOCITY_ONLY: "velocity-only",
        TYPE_MASK_POSITION_ONLY: "position-only",
    }.get(type_mask & 0x0FFF, "other")
    unknown = type_mask & ~0x0FFF
    suffix = f" +unknown bits 0x{unknown:X}" if unknown else ""
    return f"{kind} ({'|'.join(names) or 'none'} ignored){suffix}"


def setpoint_kind(type_mask: int) -> str:
    """Classify a type_mask as "velocity", "position" or "unsupported" (what the simhost honours)."""
    core = type_mask & ~(1 << 9)  # FORCE_SET only matters for accelerations, which are ignored here
    if core == TYPE_MASK_VELOCITY_ONLY:
        return "velocity"
    if core == TYPE_MASK_POSITION_ONLY:
        return "position"
    return "unsupported"


def frame_name(frame: int) -> str:
    """MAV_FRAME number -> its name ("MAV_FRAME_LOCAL_NED"), or "UNKNOWN(n)"."""
    entry = mavlink.enums["MAV_FRAME"].get(frame)
    return entry.name if entry is not None else f"UNKNOWN({frame})"
