"""MAVLink 2 signing for the simulated vehicles: a parser that checks the signature first.

pymavlink's ``MAVLink.check_signature`` stores a stream's timestamp before it compares the
signature, so one frame with a wrong signature, a real stream's (link id, system, component) and
timestamp 2^48-1 makes every later, correctly signed frame of that stream "old": the real signer
is locked out until restart. :class:`VerifyFirstMAVLink` compares the signature first and touches
no signing state for a frame that fails it; only then does it judge the timestamp as the MAVLink 2
signing specification says (newer than the stream's last, or a new stream at most one minute
behind our own clock).

This is the vehicle side. The bridge has its own implementation (``bridge/signing.py``): the
simhost is what the bridge is tested against, and a mistake shared by both would be invisible.
"""

from __future__ import annotations

import hashlib
import hmac
import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink

NEW_STREAM_MAX_AGE = 6_000_000
"""A stream not seen before is accepted at most one minute (in 10 us units) behind our timestamp."""
SIGNATURE_BLOCK_LEN = 13  # link id (1), timestamp (6), signature (6)


class VerifyFirstMAVLink(mavlink.MAVLink):  # type: ignore[misc]
    """pymavlink's generated parser with a signature check that changes no state on failure."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        signing = self.signing
        key = signing.secret_key
        if key is None or len(msgbuf) < SIGNATURE_BLOCK_LEN:
            return False
        expected = hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            return False
        link_id = msgbuf[-13]
        low, high = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        timestamp = low + (high << 32)
        stream = (link_id, srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream)
        if last is not None:
            if timestamp <= last:
                return False  # a replay, or older than what this stream already sent
        elif timestamp + NEW_STREAM_MAX_AGE < signing.timestamp:
            return False
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True
