"""bridge.packing builds the bridge's setpoint frames with struct: byte for byte pymavlink's pack()."""

from __future__ import annotations

import os

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.packing import (
    SET_POSITION_TARGET_LOCAL_NED,
    SET_POSITION_TARGET_LOCAL_NED_CRC_EXTRA,
    SET_POSITION_TARGET_LOCAL_NED_ID,
    pack_frame,
)

VELOCITIES_NED_M_S = [(1.5, -2.25, 0.5), (0.0, 0.0, 0.0), (-7.9, 3.3e-5, -1e9), (1e-40, -0.0, 2.0)]


def _pair(key: bytes | None) -> tuple[mavlink.MAVLink, mavlink.MAVLink]:
    """Two encoders in the same state: one for pymavlink's pack, one for ours."""
    mavs = []
    for _ in range(2):
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
        if key is not None:
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = 3
            mav.signing.timestamp = 0xFFFFFFFF00  # beyond 32 bits: the 48-bit field is all used
        mav.seq = 250  # wraps within the test
        mavs.append(mav)
    return mavs[0], mavs[1]


@pytest.mark.parametrize("key", [None, os.urandom(32)], ids=["unsigned", "signed"])
@pytest.mark.parametrize("coordinate_frame", [mavlink.MAV_FRAME_LOCAL_NED, 0])  # 0: trailing zeros trimmed
def test_setpoint_frames_are_pymavlinks_bytes(key: bytes | None, coordinate_frame: int) -> None:
    theirs, ours = _pair(key)
    for k, (vx, vy, vz) in enumerate(VELOCITIES_NED_M_S * 3):
        fields = (123_456 + k, 0.0, 0.0, 0.0, vx, vy, vz, *(0.0,) * 5, 0x0DC7, 7, 1, coordinate_frame)
        expected = mavlink.MAVLink_set_position_target_local_ned_message(
            fields[0], fields[13], fields[14], fields[15], fields[12], *fields[1:12]
        ).pack(theirs)
        got = pack_frame(
            ours,
            SET_POSITION_TARGET_LOCAL_NED_ID,
            SET_POSITION_TARGET_LOCAL_NED_CRC_EXTRA,
            SET_POSITION_TARGET_LOCAL_NED.pack(*fields),
        )
        assert got == expected, k
        assert ours.signing.timestamp == theirs.signing.timestamp
        for mav in (theirs, ours):
            mav.seq = (mav.seq + 1) % 256
    # and pymavlink reads them back
    reader = mavlink.MAVLink(None)
    if key is not None:
        reader.signing.secret_key = key
    msg = reader.parse_buffer(got)[0]
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and msg.get_signed() == (key is not None)


def test_a_payload_of_zeros_keeps_one_byte() -> None:
    theirs, ours = _pair(None)
    fields = (0,) + (0.0,) * 11 + (0, 0, 0, 0)
    expected = mavlink.MAVLink_set_position_target_local_ned_message(0, 0, 0, 0, 0, *(0.0,) * 11).pack(theirs)
    got = pack_frame(
        ours, SET_POSITION_TARGET_LOCAL_NED_ID, SET_POSITION_TARGET_LOCAL_NED_CRC_EXTRA,
        SET_POSITION_TARGET_LOCAL_NED.pack(*fields),
    )  # fmt: skip
    assert got == expected and got[1] == 1
