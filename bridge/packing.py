"""MAVLink 2 frames packed with ``struct``: the bridge's setpoint stream without a message object per frame.

pymavlink's ``MAVLink_<name>_message(...).pack(mav)`` builds a message object, a header object and
a growing bytearray for every frame. The bridge sends one SET_POSITION_TARGET_LOCAL_NED per vehicle
20-50 times a second, so :func:`pack_frame` does the same framing from a payload packed with a
precompiled ``struct.Struct``: MAVLink 2 header, payload with its trailing zero bytes trimmed (as
the MAVLink 2 specification and pymavlink do), CRC-16/MCRF4XX with the message's CRC extra, and,
when ``mav.signing.sign_outgoing``, the 13-byte signature (link id, 48-bit timestamp, first 6 bytes
of SHA-256 over key + frame), advancing the signing timestamp by one as pymavlink does. The result is
byte for byte pymavlink's own ``pack`` (``tests/unit/test_bridge_packing.py``, signed and unsigned);
like ``pack`` it uses ``mav.seq`` and leaves incrementing it to the caller.
"""

from __future__ import annotations

import hashlib
import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_SIGN_BLOCK = struct.Struct("<BQ")

SET_POSITION_TARGET_LOCAL_NED = struct.Struct(
    mavlink.MAVLink_set_position_target_local_ned_message.native_format.decode()
)
"""Payload of SET_POSITION_TARGET_LOCAL_NED in wire order: time_boot_ms, x, y, z, vx, vy, vz,
afx, afy, afz, yaw, yaw_rate, type_mask, target_system, target_component, coordinate_frame."""
SET_POSITION_TARGET_LOCAL_NED_ID = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
SET_POSITION_TARGET_LOCAL_NED_CRC_EXTRA = mavlink.MAVLink_set_position_target_local_ned_message.crc_extra


def pack_frame(mav: Any, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
    """One MAVLink 2 frame from a packed payload, framed and signed as pymavlink's ``pack(mav)``."""
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    signing = mav.signing
    sign = signing.sign_outgoing
    header = _HEADER.pack(
        mavlink.PROTOCOL_MARKER_V2,
        plen,
        mavlink.MAVLINK_IFLAG_SIGNED if sign else 0,
        0,
        mav.seq,
        mav.srcSystem,
        mav.srcComponent,
        msg_id & 0xFFFF,
        msg_id >> 16,
    )
    body = header + payload[:plen]
    crc = mavlink.x25crc(body[1:])
    crc.accumulate(bytes((crc_extra,)))
    frame = body + _CRC.pack(crc.crc)
    if not sign:
        return frame
    frame += _SIGN_BLOCK.pack(signing.link_id, signing.timestamp)[:7]
    digest = hashlib.sha256(signing.secret_key)
    digest.update(frame)
    signing.timestamp += 1
    return frame + digest.digest()[:6]
