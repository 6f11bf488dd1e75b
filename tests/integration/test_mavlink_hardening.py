"""MAVLink hardening over real UDP on loopback: the signature-poisoning frame, the unsigned
RADIO_STATUS, the bounded peer table, and datagrams from a foreign address (127.0.0.2).

The poisoning tests also run, as strict xfails, with pymavlink's own parser patched back in:
they show the attack works against it over real sockets, and that our parsers are what stop it.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
import support
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from support import pack, signer

from bridge.bridge import VehicleLink, VehicleLinkConfig
from simhost.cli import SimhostConfig, build_host
from simhost.host import MAX_PEERS, SimHost

DEADLINE_S = 20.0  # generous: the test machine's 2 cores are shared
QUIET_S = 1.0  # telemetry streams at 20 Hz: this long without a datagram means none is coming
MAX_TIMESTAMP = 2**48 - 1
PLAIN_PYMAVLINK = pytest.mark.xfail(
    strict=True, reason="pymavlink records the timestamp before the signature"
)
# Each of these waits out DEADLINE_S for a frame that plain pymavlink never lets through again:
# the outcome is not a matter of timing, so make test runs them beside other tests (untimed).
PLAIN_PYMAVLINK_WAITS = pytest.mark.untimed




def poisoned(frame: bytes) -> bytes:
    """The signed frame with timestamp 2^48-1 and a wrong signature (same link, system, component)."""
    return frame[:-12] + MAX_TIMESTAMP.to_bytes(6, "little") + b"\0" * 6


def heartbeat() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    )


def udp(host: str = "127.0.0.1") -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, 0))
    sock.settimeout(0.05)
    return sock


def received(sock: socket.socket, duration_s: float) -> list[mavlink.MAVLink_message]:
    """Everything that arrives on ``sock`` within ``duration_s``, parsed (signatures not checked)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    messages: list[mavlink.MAVLink_message] = []
    deadline = time.monotonic() + duration_s
    while time.monotonic() < deadline:
        try:
            data = sock.recv(65535)
        except TimeoutError:
            continue
        messages += [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
    return messages


@contextmanager
def simhost(key: bytes | None) -> Iterator[SimHost]:
    cfg = SimhostConfig(
        dynamics="ideal-lag",  # protocol, not flight: the fast model
        ids=(0,), profiles=("ardupilot",), start_ned_m=((0.0, 0.0, 0.0),), base_port=0, signing_key=key
    )
    with support.serving(build_host(cfg)) as host:
        yield host


def acked(sock: socket.socket, gcs: mavlink.MAVLink, port: int) -> bool:
    """Ask vehicle 1 for its AUTOPILOT_VERSION (a signed COMMAND_LONG); whether a COMMAND_ACK comes back."""
    command = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
    )
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline:
        sock.sendto(pack(gcs, command), ("127.0.0.1", port))
        if any(m.get_type() == "COMMAND_ACK" for m in received(sock, 0.3)):
            return True
    return False


def simhost_survives_poisoning() -> None:
    key = os.urandom(32)
    with simhost(key) as host:
        gcs = signer(key, 255, 191)
        with udp() as sock:
            assert acked(sock, gcs, host.ports[0])
            sock.sendto(poisoned(pack(gcs, heartbeat())), ("127.0.0.1", host.ports[0]))
            assert support.wait_for(lambda: host.endpoints[0].stats.dropped["bad_signature"] >= 1, DEADLINE_S)
            assert acked(sock, gcs, host.ports[0]), host.endpoints[0].stats.dropped


def test_simhost_signature_poisoning_frame_does_not_lock_out_the_bridge() -> None:
    simhost_survives_poisoning()


@pytest.mark.slow  # > 10 s of wall time: the fast ring stays under its 5 minutes
@PLAIN_PYMAVLINK
@PLAIN_PYMAVLINK_WAITS
def test_simhost_signature_poisoning_with_plain_pymavlink(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("simhost.host.VerifyFirstMAVLink", mavlink.MAVLink)
    simhost_survives_poisoning()


def test_unsigned_radio_status_registers_no_peer_and_gets_no_reply() -> None:
    key = os.urandom(32)
    with simhost(key) as host:
        radio = signer(None, 51, 68)  # a SiK radio's ids
        status = mavlink.MAVLink_radio_status_message(200, 190, 100, 50, 40, 0, 0)
        with udp() as sock:
            for _ in range(5):
                sock.sendto(pack(radio, status), ("127.0.0.1", host.ports[0]))
            assert support.wait_for(
                lambda: host.endpoints[0].stats.dropped["unsigned:RADIO_STATUS"] == 5, DEADLINE_S
            ), host.endpoints[0].stats.dropped
            assert received(sock, QUIET_S) == []
        assert host.peers[0] == {}


def test_the_peer_table_is_bounded_and_refuses_newcomers_not_the_first_peer() -> None:
    key = os.urandom(32)
    with simhost(key) as host:
        socks = [udp() for _ in range(MAX_PEERS + 2)]
        try:
            for i, sock in enumerate(socks):
                sock.sendto(pack(signer(key, 200 + i, 191), heartbeat()), ("127.0.0.1", host.ports[0]))
            assert support.wait_for(lambda: host.stats.peers_refused == 2, DEADLINE_S), host.stats
            assert len(host.peers[0]) == MAX_PEERS
            assert any(m.get_type() == "HEARTBEAT" for m in received(socks[0], 1.5))
            assert received(socks[-1], QUIET_S) == []
        finally:
            for sock in socks:
                sock.close()


# -- the bridge's side: a fake vehicle socket on loopback ---------------------------------------
@contextmanager
def bridge_link(key: bytes | None) -> Iterator[tuple[VehicleLink, socket.socket, tuple[str, int]]]:
    """A VehicleLink talking udpout to a plain socket; yields (link, vehicle socket, link's address)."""
    vehicle = udp()
    t0 = time.monotonic()
    link = VehicleLink(
        VehicleLinkConfig(robot_id=0, url=f"udpout:127.0.0.1:{vehicle.getsockname()[1]}", signing_key=key),
        lambda: time.monotonic() - t0,
    )
    try:
        link.tick(0.0)  # its first heartbeat tells the vehicle where the bridge is
        data, address = vehicle.recvfrom(65535)
        assert data
        yield link, vehicle, address
    finally:
        link.close()
        vehicle.close()


def autopilot_heartbeat() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mavlink.MAV_STATE_STANDBY, 3
    )


def pumped_until(link: VehicleLink, predicate: Any) -> bool:
    def check() -> bool:
        link.pump()
        return bool(predicate())

    return support.wait_for(check, DEADLINE_S)


def bridge_survives_poisoning() -> None:
    key = os.urandom(32)
    with bridge_link(key) as (link, vehicle, address):
        autopilot = signer(key, 1, 1)
        vehicle.sendto(pack(autopilot, autopilot_heartbeat()), address)
        assert pumped_until(link, lambda: link.stats.received == 1)
        vehicle.sendto(poisoned(pack(autopilot, autopilot_heartbeat())), address)
        assert pumped_until(link, lambda: link.stats.dropped["bad_signature"] == 1)
        vehicle.sendto(pack(autopilot, autopilot_heartbeat()), address)
        assert pumped_until(link, lambda: link.stats.received == 2), link.stats.dropped


def test_bridge_signature_poisoning_frame_does_not_lock_out_the_vehicle() -> None:
    bridge_survives_poisoning()


@pytest.mark.slow  # > 10 s of wall time: the fast ring stays under its 5 minutes
@PLAIN_PYMAVLINK
@PLAIN_PYMAVLINK_WAITS
def test_bridge_signature_poisoning_with_plain_pymavlink(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("bridge.bridge.SignatureFirstParser", mavlink.MAVLink)
    bridge_survives_poisoning()


def test_bridge_ignores_unsigned_radio_status_even_from_the_vehicle_address() -> None:
    key = os.urandom(32)
    with bridge_link(key) as (link, vehicle, address):
        status = mavlink.MAVLink_radio_status_message(200, 190, 100, 50, 40, 0, 0)
        vehicle.sendto(pack(signer(None, 51, 68), status), address)
        assert pumped_until(link, lambda: link.stats.dropped["unsigned:RADIO_STATUS"] == 1), link.stats
        assert link.stats.received == 0


def test_bridge_binds_to_loopback_and_drops_datagrams_from_a_foreign_address() -> None:
    key = os.urandom(32)
    with bridge_link(key) as (link, vehicle, address):
        assert address[0] == "127.0.0.1"  # bound to the vehicle's interface, not 0.0.0.0
        assert link.conn.port.getsockname()[0] == "127.0.0.1"
        autopilot = signer(key, 1, 1)
        # Correctly signed, even: a foreign source is refused before any parsing.
        with udp("127.0.0.2") as stranger, udp("127.0.0.1") as neighbour:
            stranger.sendto(pack(autopilot, autopilot_heartbeat()), address)
            neighbour.sendto(pack(autopilot, autopilot_heartbeat()), address)  # right host, wrong port
            assert pumped_until(link, lambda: link.stats.dropped["foreign_source"] == 2), link.stats.dropped
        assert link.stats.received == 0
        vehicle.sendto(pack(autopilot, autopilot_heartbeat()), address)
        assert pumped_until(link, lambda: link.stats.received == 1), link.stats.dropped


def test_bridge_udpin_answers_only_the_first_signed_source() -> None:
    key = os.urandom(32)
    t0 = time.monotonic()
    link = VehicleLink(
        VehicleLinkConfig(robot_id=0, url="udpin:127.0.0.1:0", signing_key=key), lambda: time.monotonic() - t0
    )
    address = link.conn.port.getsockname()
    try:
        with udp("127.0.0.2") as stranger, udp() as vehicle:
            # Unsigned, and signed with another key: neither makes the stranger the vehicle.
            stranger.sendto(pack(signer(None, 1, 1), autopilot_heartbeat()), address)
            stranger.sendto(pack(signer(os.urandom(32), 1, 1), autopilot_heartbeat()), address)
            assert pumped_until(link, lambda: sum(link.stats.dropped.values()) == 2), link.stats.dropped
            link.tick(link.clock())
            assert received(stranger, QUIET_S) == []
            vehicle.sendto(pack(signer(key, 1, 1), autopilot_heartbeat()), address)
            assert pumped_until(link, lambda: link.stats.received == 1), link.stats.dropped
            stranger.sendto(pack(signer(key, 1, 1), autopilot_heartbeat()), address)  # even signed, now
            assert pumped_until(link, lambda: link.stats.dropped["foreign_source"] == 1), link.stats.dropped
            link.tick(link.clock() + 2.0)  # a heartbeat is due
            assert any(m.get_type() == "HEARTBEAT" for m in received(vehicle, QUIET_S))
            assert received(stranger, QUIET_S) == []
    finally:
        link.close()
