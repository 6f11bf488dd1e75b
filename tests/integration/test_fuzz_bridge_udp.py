"""Fuzz the bridge's vehicle link over real UDP on loopback: junk from the vehicle's address and from
strangers, then the vehicle's signed frames (issue 8, fuzz).

The bridge's :class:`~bridge.bridge.VehicleLink` must never raise out of ``pump()`` and must take every
correctly signed frame of its vehicle. A last test, a strict xfail, records what the fuzz found: the
link keeps a partial frame from one datagram for the next (pymavlink's stream parser; the simhost drops
it), so a stranger who sends one byte before each vehicle datagram keeps a ``udpin`` bridge from ever
accepting its vehicle.
"""

from __future__ import annotations

import os
import random
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager

import support
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from support import pack, signer

from bridge.bridge import VehicleLink, VehicleLinkConfig

DEADLINE_S = 20.0  # generous: the machine's 2 cores are shared
JUNK_DATAGRAMS = 3000




def heartbeat() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mavlink.MAV_STATE_STANDBY, 3
    )


def udp(host: str = "127.0.0.1") -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, 0))
    return sock


def junk(rng: random.Random, frames: list[bytes]) -> bytes:
    """One bad datagram: random bytes, or a real frame bit-flipped, cut, extended or re-signed badly."""
    how = rng.randrange(5)
    if how == 0:
        return rng.randbytes(rng.randrange(1, 300))
    buf = bytearray(rng.choice(frames))
    if how == 1:
        for _ in range(rng.randrange(1, 5)):
            buf[rng.randrange(len(buf))] ^= 1 << rng.randrange(8)
    elif how == 2:
        buf = buf[: rng.randrange(len(buf))]
    elif how == 3:
        buf += rng.randbytes(rng.randrange(1, 64))
    else:
        buf[-13:] = b"\0" + rng.randbytes(12)  # the vehicle's stream, any timestamp and signature
    return bytes(buf)


@contextmanager
def udpout_link(key: bytes) -> Iterator[tuple[VehicleLink, socket.socket, tuple[str, int]]]:
    vehicle = udp()
    t0 = time.monotonic()
    link = VehicleLink(
        VehicleLinkConfig(robot_id=0, url=f"udpout:127.0.0.1:{vehicle.getsockname()[1]}", signing_key=key),
        lambda: time.monotonic() - t0,
    )
    try:
        link.tick(0.0)  # its first heartbeat tells the vehicle where the bridge is
        _, address = vehicle.recvfrom(65535)
        yield link, vehicle, address
    finally:
        link.close()
        vehicle.close()


def pumped_until(link: VehicleLink, predicate) -> bool:  # noqa: ANN001
    def check() -> bool:
        link.pump()
        return bool(predicate())

    return support.wait_for(check, DEADLINE_S)


def test_junk_from_strangers_and_from_the_vehicle_address_never_breaks_the_link() -> None:
    key = os.urandom(32)
    rng = random.Random(8)
    templates = [pack(s, heartbeat()) for s in (signer(key), signer(None), signer(os.urandom(32)))]
    with udpout_link(key) as (link, vehicle, address), udp("127.0.0.2") as stranger:
        autopilot = signer(key)
        for i in range(JUNK_DATAGRAMS):
            (vehicle if i % 2 else stranger).sendto(junk(rng, templates), address)
            if i % 100 == 0:
                link.pump()  # must not raise
        # Whatever partial frame the junk left, whole signed frames get through again.
        sent = 0

        def one_more() -> bool:
            nonlocal sent
            vehicle.sendto(pack(autopilot, heartbeat()), address)
            sent += 1
            link.pump()
            return link.stats.received >= 1

        assert support.wait_for(one_more, DEADLINE_S), link.stats.dropped
        assert link.stats.dropped["foreign_source"] >= 1
        # (An extended copy of the genuinely signed template is a signed frame too: count from here.)
        assert pumped_until(link, lambda: link.stats.received >= sent)
        before = link.stats.received
        for _ in range(20):
            vehicle.sendto(pack(autopilot, heartbeat()), address)
        # >=: the last heartbeat of one_more may still have been on its way
        assert pumped_until(link, lambda: link.stats.received >= before + 20), link.stats.dropped


def test_a_one_byte_datagram_before_each_frame_does_not_keep_a_udpin_vehicle_out() -> None:
    key = os.urandom(32)
    t0 = time.monotonic()
    link = VehicleLink(
        VehicleLinkConfig(robot_id=0, url="udpin:127.0.0.1:0", signing_key=key), lambda: time.monotonic() - t0
    )
    address = link.conn.port.getsockname()
    autopilot = signer(key)
    try:
        with udp("127.0.0.2") as stranger, udp() as vehicle:
            for _ in range(50):
                stranger.sendto(b"\xfd", address)  # a MAVLink 2 start byte and nothing after it
                link.pump()
                vehicle.sendto(pack(autopilot, heartbeat()), address)
                link.pump()
                if link.stats.received:
                    break
            assert pumped_until(link, lambda: link.stats.received >= 1), link.stats.dropped
    finally:
        link.close()
