"""The bridge's fast-decoded frames (LOCAL_POSITION_NED, read from every telemetry datagram) give
the message objects pymavlink's parser gives, and the parser's counters move as they do: real UDP
on loopback, datagrams of many frames, good and bad, signed and unsigned links, payloads that
MAVLink 2 truncates, NaN poses, corrupt, foreign, unsigned and replayed frames."""

from __future__ import annotations

import math
import os
import random
import socket
import time
from typing import Any

import pytest
import support
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from support import pack, signer

from bridge import udp
from bridge.bridge import FAST_DECODE_IDS, RECORD_ONLY_IDS, VehicleLink, VehicleLinkConfig
from bridge.udp import fast_decodable

KEY = os.urandom(32)
NAN = math.nan


def _poses(k: int) -> list[Any]:
    """LOCAL_POSITION_NED with full payloads, trailing zeros (MAVLink 2 trims them) and NaN."""
    return [
        mavlink.MAVLink_local_position_ned_message(k, 1.5 + k, -2.25, -3.0, 0.5, -0.125, 0.75),
        mavlink.MAVLink_local_position_ned_message(k, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0),
        mavlink.MAVLink_local_position_ned_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        mavlink.MAVLink_local_position_ned_message(k, NAN, 2.0, -3.0, 0.0, 1.0, 0.0),
    ]


def _datagrams(key: bytes | None, rng: random.Random) -> list[bytes]:
    vehicle, stranger, unsigned = signer(key), signer(os.urandom(32)), signer(None)
    frames: list[bytes] = []
    for k in range(30):
        messages = _poses(k)
        messages.append(mavlink.MAVLink_attitude_message(k, 0.01 * k, -0.02, 1.0, 0.0, 0.0, 0.1))
        messages.append(mavlink.MAVLink_heartbeat_message(2, 3, 81, 4, 4, 3))
        rng.shuffle(messages)  # before packing: signed frames stay in their timestamps' order
        good = [pack(vehicle, msg) for msg in messages]
        frames += good
        how = rng.randrange(5)
        pose = mavlink.MAVLink_local_position_ned_message(k, 9.0, 9.0, 9.0, 1.0, 1.0, 1.0)
        if how == 0:
            bad = bytearray(rng.choice(good))
            bad[rng.randrange(10, len(bad) - 2)] ^= 0x10  # CRC (or signature) fails
        elif how == 1:
            bad = bytearray(pack(stranger, pose))
        elif how == 2:
            bad = bytearray(pack(unsigned, pose))
        elif how == 3:
            bad = bytearray(rng.choice(good))  # a replay
        else:
            bad = bytearray(pack(vehicle, pose)[:-3])  # a frame cut short
        frames.insert(len(frames) - rng.randrange(3), bytes(bad))
    return [b"".join(frames[at : at + 7]) for at in range(0, len(frames), 7)]


def _read(key: bytes | None, datagrams: list[bytes], fast: bool) -> tuple[list[Any], VehicleLink]:
    """What the link's ``recv_frames`` returns for the datagrams, and the link."""
    out: list[Any] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle:
        vehicle.bind(("127.0.0.1", 0))
        t0 = time.monotonic()
        link = VehicleLink(
            VehicleLinkConfig(
                robot_id=0, url=f"udpout:127.0.0.1:{vehicle.getsockname()[1]}", signing_key=key
            ),
            lambda: time.monotonic() - t0,
        )
        conn = link.conn
        assert conn.fast_decode_ids == FAST_DECODE_IDS and conn.record_only_ids == RECORD_ONLY_IDS
        if not fast:
            conn.fast_decode_ids = conn.record_only_ids = frozenset()
        try:
            for datagram in datagrams:
                vehicle.sendto(datagram, conn.port.getsockname())
                items: list[Any] = []
                assert support.wait_for(lambda: bool(items.extend(conn.recv_frames() or []) or items), 5.0)
                out += items
        finally:
            link.close()
    return out, link


def _view(item: Any) -> tuple[Any, ...]:
    """Everything a message object holds (its class, fields, private attributes, header); a
    record-only frame as its bytes, whether it came out raw or (behind a frame that failed the
    checks, the rest of its datagram goes through the parser) decoded."""
    if isinstance(item, bytes):
        return ("raw", item)
    if item.get_msgId() in RECORD_ONLY_IDS:
        return ("raw", bytes(item.get_msgbuf()))
    attrs = {k: v for k, v in vars(item).items() if k != "_header"}
    header = vars(item._header) if hasattr(item, "_header") else None
    nan_safe = {k: ("nan" if isinstance(v, float) and math.isnan(v) else v) for k, v in attrs.items()}
    return type(item).__name__, sorted(nan_safe.items(), key=lambda kv: kv[0]), header


def _counters(link: VehicleLink) -> dict[str, Any]:
    mav, signing = link.conn.mav, link.conn.mav.signing
    return {
        "packets": mav.total_packets_received,
        "bytes": mav.total_bytes_received,
        "errors": mav.total_receive_errors,
        "sig": (signing.sig_count, signing.goodsig_count, signing.badsig_count),
        "unsigned": (signing.unsigned_count, signing.reject_count),
        "streams": dict(signing.stream_timestamps),  # (signing.timestamp is also the link's own clock)
        "dropped": dict(link.conn.dropped),
    }


@pytest.mark.parametrize("key", [KEY, None], ids=["signed", "unsigned"])
def test_fast_decoded_frames_are_the_parser_s_messages(
    key: bytes | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    decoded: list[int] = []
    inner = udp._decode_checked

    def counted(frame: bytes, msg_id: int) -> Any:
        decoded.append(msg_id)
        return inner(frame, msg_id)

    monkeypatch.setattr(udp, "_decode_checked", counted)
    datagrams = _datagrams(key, random.Random(5))
    slow, slow_link = _read(key, datagrams, fast=False)
    assert decoded == []
    fast, fast_link = _read(key, datagrams, fast=True)
    assert [_view(item) for item in fast] == [_view(msg) for msg in slow]
    poses = [m for m in fast if not isinstance(m, bytes) and m.get_type() == "LOCAL_POSITION_NED"]
    # 120 good poses (trimmed and NaN ones among them); a frame cut short in the middle of a
    # datagram takes the start of the next with it, in both paths
    assert len(poses) >= 110
    # fast: the poses ahead of a datagram's first frame of another kind or that fails a check
    # (the parser takes the rest of the datagram); these datagrams mix many such frames in
    assert len(decoded) >= 40 and set(decoded) == set(FAST_DECODE_IDS)
    assert _counters(fast_link) == _counters(slow_link)
    assert sum(m.get_type() == "BAD_DATA" for m in slow if not isinstance(m, bytes)) >= 5


def test_only_messages_of_scalars_are_fast_decodable() -> None:
    assert all(fast_decodable(msg_id) for msg_id in FAST_DECODE_IDS)
    assert not fast_decodable(mavlink.MAVLINK_MSG_ID_STATUSTEXT)  # a string
    assert not fast_decodable(mavlink.MAVLINK_MSG_ID_SETUP_SIGNING)  # an array
    assert not fast_decodable(99_999)  # not in the dialect
