"""MAVLink 2 signature checking for the bridge's links, signature before any stream state.

pymavlink's ``MAVLink.check_signature`` records the (link id, system, component) stream's
timestamp before it verifies the signature. One forged frame naming a real stream with timestamp
2^48-1 then makes each later frame of the real signer look older than the last: the vehicle's
telemetry and acknowledgements are dropped as "Invalid signature" for the rest of the run.
:class:`SignatureFirstParser` verifies the 48-bit truncated SHA-256 over key + frame first and,
only for a frame that passes, applies the timestamp rules of the MAVLink 2 signing specification
(strictly newer per stream; a new stream at most one minute behind our timestamp) and records it.

Kept apart from the simhost's check on purpose: the simhost stands in for the vehicle in the
bridge's tests, and one implementation shared by both would hide its own mistakes.
"""

from __future__ import annotations

import hashlib
import hmac

from pymavlink.dialects.v20 import ardupilotmega as mavlink

ONE_MINUTE_10US = 60 * 100_000
"""Signing timestamps count 10 us; a new stream may start this far behind our timestamp."""


def frame_timestamp(msgbuf: bytes | bytearray) -> tuple[int, int]:
    """(link id, 48-bit timestamp in 10 us) of a signed MAVLink 2 frame."""
    block = bytes(msgbuf[-13:-6])
    return block[0], int.from_bytes(block[1:7], "little")


def signature_valid(key: bytes, msgbuf: bytes | bytearray) -> bool:
    """Whether the frame's 6-byte signature is SHA-256(key + frame up to the signature)[:6]."""
    digest = hashlib.sha256()
    digest.update(key)
    digest.update(bytes(msgbuf[:-6]))
    return hmac.compare_digest(digest.digest()[:6], bytes(msgbuf[-6:]))


class SignatureFirstParser(mavlink.MAVLink):  # type: ignore[misc]
    """pymavlink's MAVLink 2 parser whose signature check leaves no trace of a forged frame."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        key = self.signing.secret_key
        if key is None or len(msgbuf) < 13 or not signature_valid(key, msgbuf):
            return False
        link_id, timestamp = frame_timestamp(msgbuf)
        streams = self.signing.stream_timestamps
        stream = (link_id, srcSystem, srcComponent)
        if stream in streams:
            if timestamp <= streams[stream]:
                return False  # replayed or reordered
        elif timestamp < self.signing.timestamp - ONE_MINUTE_10US:
            return False  # a new stream from over a minute ago: a recording played back
        streams[stream] = timestamp
        self.signing.timestamp = max(self.signing.timestamp, timestamp)
        return True
