"""The bridge's record-only frames (ATTITUDE, GLOBAL_POSITION_INT, SYS_STATUS: tlog only, never read)
skip pymavlink's decoding, and a link counts, refuses and records exactly what the decoding path
does: real UDP on loopback, a datagram of many frames, good and bad."""

from __future__ import annotations

import os
import random
import socket
import time
from pathlib import Path

import support
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from support import pack, signer

from bridge.bridge import RECORD_ONLY_IDS, VehicleLink, VehicleLinkConfig

KEY = os.urandom(32)


def _frames(rng: random.Random) -> tuple[list[bytes], list[bytes]]:
    """Telemetry in the vehicle's order, with corrupt, foreign-signed, unsigned and replayed frames."""
    vehicle, stranger, unsigned = signer(KEY), signer(os.urandom(32)), signer(None)
    out: list[bytes] = []
    accepted: list[bytes] = []
    for k in range(40):
        good = [
            pack(vehicle, mavlink.MAVLink_attitude_message(k, 0.01 * k, -0.02, 1.0, 0.0, 0.0, 0.1)),
            pack(vehicle, mavlink.MAVLink_local_position_ned_message(k, 1.0, 2.0, -3.0, 0.5, 0, 0)),
            pack(vehicle, mavlink.MAVLink_global_position_int_message(k, 473977, 85455, 491, 30, 1, 2, 0, 0)),
            pack(vehicle, mavlink.MAVLink_sys_status_message(1, 1, 1, 100, 12600, 500, 100, *(0,) * 6)),
        ]  # fmt: skip
        out += good
        accepted += good
        how = rng.randrange(4)
        bad = bytearray(rng.choice(good[::2]))  # a record-only frame
        if how == 0:
            bad[rng.randrange(10, len(bad) - 13)] ^= 0x10  # CRC fails
        elif how == 1:
            bad = bytearray(pack(stranger, mavlink.MAVLink_attitude_message(k, 0, 0, 0, 0, 0, 0)))
        elif how == 2:
            bad = bytearray(pack(unsigned, mavlink.MAVLink_attitude_message(k, 0, 0, 0, 0, 0, 0)))
        # how == 3: the good frame again, a replay
        out.append(bytes(bad))
    return out, accepted


def _fly(tmp_path: Path, name: str, frames: list[bytes], record_only: bool) -> VehicleLink:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle:
        vehicle.bind(("127.0.0.1", 0))
        t0 = time.monotonic()
        link = VehicleLink(
            VehicleLinkConfig(
                robot_id=0,
                url=f"udpout:127.0.0.1:{vehicle.getsockname()[1]}",
                signing_key=KEY,
                tlog_path=tmp_path / f"{name}.tlog",
            ),
            lambda: time.monotonic() - t0,
        )
        if not record_only:
            link.conn.record_only_ids = frozenset()
        address = link.conn.port.getsockname()
        try:
            for start in range(0, len(frames), 9):  # datagrams of several whole frames
                vehicle.sendto(b"".join(frames[start : start + 9]), address)
            assert support.wait_for(lambda: bool(link.pump() or True) and link.stats.received >= 160, 10.0)
            link.pump()
        finally:
            link.close()
    return link


def _tlog_frames(path: Path) -> list[bytes]:
    """The raw frames of a tlog (8-byte stamp, then one MAVLink 2 frame)."""
    data, out, at = path.read_bytes(), [], 0
    while at < len(data):
        start = at + 8
        end = start + 12 + data[start + 1] + (13 if data[start + 2] & 1 else 0)
        out.append(data[start:end])
        at = end
    return out


def test_record_only_frames_are_counted_refused_and_recorded_as_when_decoded(tmp_path: Path) -> None:
    frames, accepted = _frames(random.Random(13))
    fast = _fly(tmp_path, "fast", frames, record_only=True)
    slow = _fly(tmp_path, "slow", frames, record_only=False)
    assert fast.stats.received == slow.stats.received == 160
    assert fast.stats.dropped == slow.stats.dropped
    assert sum(fast.stats.dropped.values()) == 40
    recorded = _tlog_frames(tmp_path / "fast.tlog")
    assert recorded == _tlog_frames(tmp_path / "slow.tlog")
    assert recorded == accepted
    assert {f[7] for f in recorded} >= {m & 0xFF for m in RECORD_ONLY_IDS}
