"""Parameter tables of the autopilot profiles and their MAVLink wire encoding.

Each profile carries the parameters a ground station expects to find, with the autopilots'
own names, defaults, units and types (ArduPilot Copter 4.x, PX4 1.14 multicopter). The ones the
vehicle model reads (failsafe timeouts, speed and acceleration limits, the failsafe actions) are
the values it flies by, so a PARAM_SET changes behaviour; the rest are answered and stored only.

Wire encoding of a value in PARAM_VALUE / PARAM_SET's float field: ArduPilot casts integers to
float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST), PX4 copies the bytes of an INT32 into the
float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); AUTOPILOT_VERSION says which.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT8 = mavlink.MAV_PARAM_TYPE_INT8
INT16 = mavlink.MAV_PARAM_TYPE_INT16
INT32 = mavlink.MAV_PARAM_TYPE_INT32
INTEGER_TYPES = {INT8: (-128, 127), INT16: (-32768, 32767), INT32: (-(2**31), 2**31 - 1)}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 characters), default, MAV_PARAM_TYPE, accepted range, unit."""

    name: str
    default: float
    param_type: int
    minimum: float
    maximum: float
    unit: str = ""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16:
            raise ValueError(f"name: 1..16 characters, got {self.name!r}")
        if not self.minimum <= self.default <= self.maximum:
            raise ValueError(f"{self.name}: default {self.default} outside {self.minimum}..{self.maximum}")


ARDUPILOT_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("SYSID_THISMAV", 1, INT16, 1, 255),
    ParamSpec("SYSID_MYGCS", 255, INT16, 1, 255),
    ParamSpec("FRAME_CLASS", 1, INT8, 0, 15),
    ParamSpec("FRAME_TYPE", 1, INT8, 0, 19),
    ParamSpec("GUID_TIMEOUT", 3.0, REAL32, 0.1, 5.0, "s"),
    ParamSpec("GUID_OPTIONS", 0, INT32, 0, 2047),
    ParamSpec("DISARM_DELAY", 10, INT8, 0, 127, "s"),
    ParamSpec("FS_GCS_ENABLE", 0, INT8, 0, 7),
    ParamSpec("FS_GCS_TIMEOUT", 5.0, REAL32, 2.0, 120.0, "s"),
    ParamSpec("FS_OPTIONS", 16, INT32, 0, 255),
    ParamSpec("FS_THR_ENABLE", 0, INT8, 0, 7),
    ParamSpec("FS_EKF_ACTION", 1, INT8, 1, 3),
    ParamSpec("WPNAV_SPEED", 1000.0, REAL32, 10.0, 2000.0, "cm/s"),
    ParamSpec("WPNAV_SPEED_UP", 250.0, REAL32, 10.0, 1000.0, "cm/s"),
    ParamSpec("WPNAV_SPEED_DN", 150.0, REAL32, 10.0, 500.0, "cm/s"),
    ParamSpec("WPNAV_ACCEL", 250.0, REAL32, 50.0, 500.0, "cm/s/s"),
    ParamSpec("WPNAV_ACCEL_Z", 100.0, REAL32, 50.0, 500.0, "cm/s/s"),
    ParamSpec("ANGLE_MAX", 3000, INT16, 1000, 8000, "cdeg"),
    ParamSpec("PSC_JERK_XY", 5.0, REAL32, 1.0, 100.0, "m/s/s/s"),
    ParamSpec("PSC_JERK_Z", 5.0, REAL32, 5.0, 50.0, "m/s/s/s"),
    ParamSpec("PSC_VELXY_P", 2.0, REAL32, 0.1, 6.0),
    ParamSpec("WPNAV_RADIUS", 200.0, REAL32, 5.0, 1000.0, "cm"),
    ParamSpec("LAND_SPEED", 50, INT16, 30, 200, "cm/s"),
    ParamSpec("PILOT_TKOFF_ALT", 0.0, REAL32, 0.0, 1000.0, "cm"),
    ParamSpec("WP_YAW_BEHAVIOR", 2, INT8, 0, 3),
    ParamSpec("ATC_SLEW_YAW", 6000.0, REAL32, 500.0, 18000.0, "cdeg/s"),
    ParamSpec("ARMING_CHECK", 1, INT32, 0, 2**31 - 1),
    ParamSpec("RTL_ALT", 1500, INT32, 30, 300000, "cm"),
)
"""ArduPilot Copter 4.x names and defaults (WPNAV_SPEED 1000 cm/s, WPNAV_ACCEL 250 cm/s/s,
GUID_TIMEOUT 3 s, FS_GCS_TIMEOUT 5 s; ArduPilot's own types: AP_Int8 -> INT8 and so on)."""

PX4_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("MAV_SYS_ID", 1, INT32, 1, 250),
    ParamSpec("MAV_TYPE", 2, INT32, 0, 22),
    ParamSpec("SYS_AUTOSTART", 4001, INT32, 0, 9_999_999),
    ParamSpec("COM_OF_LOSS_T", 1.0, REAL32, 0.0, 60.0, "s"),
    ParamSpec("COM_OBL_RC_ACT", 0, INT32, 0, 7),
    ParamSpec("COM_DISARM_PRFLT", 10.0, REAL32, -1.0, 20.0, "s"),
    ParamSpec("COM_DISARM_LAND", 2.0, REAL32, -1.0, 20.0, "s"),
    ParamSpec("COM_DL_LOSS_T", 10, INT32, 5, 300, "s"),
    ParamSpec("NAV_DLL_ACT", 0, INT32, 0, 6),
    ParamSpec("COM_RC_IN_MODE", 1, INT32, 0, 4),
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, REAL32, 0.0, 1000.0, "m"),
    ParamSpec("MPC_XY_VEL_MAX", 12.0, REAL32, 0.0, 20.0, "m/s"),
    ParamSpec("MPC_XY_CRUISE", 5.0, REAL32, 3.0, 20.0, "m/s"),
    ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, REAL32, 0.5, 8.0, "m/s"),
    ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, REAL32, 0.5, 4.0, "m/s"),
    ParamSpec("MPC_ACC_HOR", 3.0, REAL32, 2.0, 15.0, "m/s^2"),
    ParamSpec("MPC_ACC_HOR_MAX", 5.0, REAL32, 2.0, 15.0, "m/s^2"),
    ParamSpec("MPC_ACC_UP_MAX", 4.0, REAL32, 1.0, 15.0, "m/s^2"),
    ParamSpec("MPC_JERK_AUTO", 4.0, REAL32, 1.0, 80.0, "m/s^3"),
    ParamSpec("MPC_XY_VEL_P_ACC", 1.8, REAL32, 1.2, 5.0, "1/s"),
    ParamSpec("MPC_TILTMAX_AIR", 45.0, REAL32, 20.0, 89.0, "deg"),
    ParamSpec("MPC_LAND_SPEED", 0.7, REAL32, 0.6, 4.0, "m/s"),
    ParamSpec("MPC_YAWRAUTO_MAX", 45.0, REAL32, 5.0, 360.0, "deg/s"),
    ParamSpec("MPC_TKO_SPEED", 1.5, REAL32, 1.0, 5.0, "m/s"),
)
"""PX4 1.14 multicopter names and defaults (COM_OF_LOSS_T 1 s, COM_OBL_RC_ACT 0, MPC_XY_VEL_MAX
12 m/s, MPC_ACC_HOR 3 m/s^2; integer parameters are INT32, as all of PX4's are)."""


def defaults(table: tuple[ParamSpec, ...]) -> dict[str, float]:
    """name -> default, in table order (the order is the param_index)."""
    return {spec.name: float(spec.default) for spec in table}


def encode_value(value: float, param_type: int, bytewise: bool) -> float:
    """The float that carries ``value`` in PARAM_VALUE (C cast, or an INT32's bytes when ``bytewise``)."""
    if bytewise and param_type in INTEGER_TYPES:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_value(wire: float, param_type: int, bytewise: bool) -> float:
    """Inverse of :func:`encode_value` for a PARAM_SET's float; NaN if it cannot be decoded."""
    if bytewise and param_type in INTEGER_TYPES:
        try:
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        except (OverflowError, struct.error):
            return math.nan
    return float(wire)


def check_value(spec: ParamSpec, value: float) -> str | None:
    """None if ``value`` may be stored in ``spec``, else a reason (<= 50 characters with the name)."""
    if not math.isfinite(value):
        return "not a finite number"
    if spec.param_type in INTEGER_TYPES and value != int(value):
        return "not an integer"
    if not spec.minimum <= value <= spec.maximum:
        return f"outside {spec.minimum:g}..{spec.maximum:g}"
    return None
