"""MAVLink 2 signature checks, bytes in: the poisoning frame, replays, old streams, wrong keys.

Each test runs against the simhost's and the bridge's parser and, marked ``xfail(strict)``,
against pymavlink's own ``MAVLink``: the lock-out is pymavlink's behaviour, so the strict xfail
fails the suite the day pymavlink fixes it (and our wrappers can go).
"""

from __future__ import annotations

import os
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.signing import SignatureFirstParser
from simhost.signing import VerifyFirstMAVLink

SIGNING_EPOCH_UNIX_S = 1_420_070_400
MAX_TIMESTAMP = 2**48 - 1

PARSERS = [
    pytest.param(VerifyFirstMAVLink, id="simhost"),
    pytest.param(SignatureFirstParser, id="bridge"),
]
PYMAVLINK = pytest.param(
    mavlink.MAVLink,
    id="plain-pymavlink",
    marks=pytest.mark.xfail(strict=True, reason="pymavlink records the timestamp before the signature"),
)


def now_10us() -> int:
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


def signer(key: bytes, system: int = 255, component: int = 191) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = 0
    mav.signing.timestamp = now_10us()
    return mav


def receiver(cls: Any, key: bytes) -> mavlink.MAVLink:
    mav = cls(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    mav.signing.secret_key = key
    mav.signing.timestamp = now_10us()
    mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id == mavlink.MAVLINK_MSG_ID_RADIO_STATUS
    return mav


def heartbeat(mav: mavlink.MAVLink) -> bytes:
    frame = bytes(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return frame


def with_timestamp(frame: bytes, timestamp: int, signature: bytes = b"\0" * 6) -> bytes:
    """The frame with its signature block's timestamp and signature replaced (header and CRC kept)."""
    return frame[:-12] + timestamp.to_bytes(6, "little") + signature


def accepted(mav: mavlink.MAVLink, frame: bytes) -> list[str]:
    kinds = [m.get_type() for m in mav.parse_buffer(frame) or []]
    return [k for k in kinds if k != "BAD_DATA"]


@pytest.mark.parametrize("cls", [*PARSERS, PYMAVLINK])
def test_a_forged_frame_with_the_largest_timestamp_does_not_lock_out_the_signer(cls: Any) -> None:
    key = os.urandom(32)
    vehicle, bridge = receiver(cls, key), signer(key)
    assert accepted(vehicle, heartbeat(bridge)) == ["HEARTBEAT"]
    # Same link id, system and component as the real signer: only the signature is wrong.
    poison = with_timestamp(heartbeat(bridge), MAX_TIMESTAMP)
    assert accepted(vehicle, poison) == []
    assert accepted(vehicle, heartbeat(bridge)) == ["HEARTBEAT"]


@pytest.mark.parametrize("cls", [*PARSERS, PYMAVLINK])
def test_a_forged_frame_opening_a_new_stream_leaves_no_trace(cls: Any) -> None:
    key = os.urandom(32)
    vehicle = receiver(cls, key)
    poison = with_timestamp(heartbeat(signer(key)), MAX_TIMESTAMP)
    assert accepted(vehicle, poison) == []
    assert vehicle.signing.stream_timestamps == {}
    assert vehicle.signing.timestamp < MAX_TIMESTAMP


@pytest.mark.parametrize("cls", PARSERS)
def test_replays_and_old_new_streams_are_still_rejected(cls: Any) -> None:
    key = os.urandom(32)
    vehicle, bridge = receiver(cls, key), signer(key)
    first = heartbeat(bridge)
    assert accepted(vehicle, first) == ["HEARTBEAT"]
    assert accepted(vehicle, first) == []  # the same timestamp again: a replay
    stale = signer(key, system=250)
    stale.signing.timestamp = now_10us() - 2 * 6_000_000  # two minutes ago, a stream never seen
    assert accepted(vehicle, heartbeat(stale)) == []
    recent = signer(key, system=251)
    recent.signing.timestamp = now_10us() - 3_000_000  # thirty seconds ago is within the minute
    assert accepted(vehicle, heartbeat(recent)) == ["HEARTBEAT"]


@pytest.mark.parametrize("cls", PARSERS)
def test_a_wrong_key_or_a_flipped_bit_is_rejected_and_unsigned_only_for_radio_status(cls: Any) -> None:
    key = os.urandom(32)
    vehicle = receiver(cls, key)
    assert accepted(vehicle, heartbeat(signer(os.urandom(32)))) == []
    good = bytearray(heartbeat(signer(key)))
    good[-1] ^= 1
    assert accepted(vehicle, bytes(good)) == []
    plain = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    assert accepted(vehicle, heartbeat(plain)) == []
    radio = bytes(mavlink.MAVLink_radio_status_message(200, 200, 100, 50, 50, 0, 0).pack(plain))
    messages = [m for m in vehicle.parse_buffer(radio) or [] if m.get_type() != "BAD_DATA"]
    assert [m.get_type() for m in messages] == ["RADIO_STATUS"]
    assert not messages[0].get_signed()  # what the simhost and the bridge then refuse to act on
