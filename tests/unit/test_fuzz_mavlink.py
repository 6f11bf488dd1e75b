"""Fuzz the MAVLink receive paths: a simhost vehicle's ``receive(bytes, t)`` and the bridge's signature check.

Random bytes, mutated MAVLink 2 frames (bit flips, truncation, bad CRC, overwritten headers), frames
with absurd field values (NaN, inf, any integer), unsigned commands with signing on (arm, force
disarm, LAND, mode changes, take-off, setpoints, parameter writes), frames signed with a wrong key
and replays go in, bytes in and bytes out (no socket: the UDP host adds only the datagram loop,
fuzzed live by ``bench/bench_fuzz.py``). The contract: nothing raises, no handler fails on a value
(``handler:*`` in ``stats.dropped`` would be a bug caught only by the safety net), and with signing
on nothing unsigned or wrongly signed takes effect: the vehicle keeps its arming state, its mode
and its parameters, applies no setpoint and answers nothing.

Hypothesis runs derandomized with a few hundred examples per test, a few seconds each.
"""

from __future__ import annotations

import math
import os
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mavlink_harness import SimVehicle
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.signing import SignatureFirstParser, frame_timestamp, signature_valid
from simhost.host import signing_timestamp_now

FUZZ = settings(
    derandomize=True,
    deadline=None,
    max_examples=300,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))
SPECIALS = (math.nan, math.inf, -math.inf, -0.0, 1e38, -1e38, 3.4e38)

floats32 = st.floats(width=32) | st.sampled_from(SPECIALS)
u8, u16, u32 = st.integers(0, 255), st.integers(0, 65535), st.integers(0, 2**32 - 1)
i32 = st.integers(-(2**31), 2**31 - 1)
DANGEROUS_COMMANDS = (
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_DO_SET_MODE,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
)
commands = st.sampled_from(DANGEROUS_COMMANDS) | u16
# param2 = 21196 is the force-disarm magic number; param1 = 1 arms, 0 disarms
command_params = st.tuples(
    st.sampled_from((0.0, 1.0)) | floats32,
    st.sampled_from((0.0, 21196.0)) | floats32,
    *([floats32] * 5),
)
targets = st.sampled_from((0, 1)) | u8


def messages() -> st.SearchStrategy[Any]:
    """MAVLink messages a vehicle acts on, with any field values."""
    return st.one_of(
        st.builds(
            lambda tgt, c, p: mavlink.MAVLink_command_long_message(tgt, 1, c, 0, *p),
            targets,
            commands,
            command_params,
        ),
        st.builds(
            lambda tgt, c, p, x, y: mavlink.MAVLink_command_int_message(
                tgt, 1, 0, c, 0, 0, p[0], p[1], p[2], p[3], x, y, p[4]
            ),
            targets,
            commands,
            command_params,
            i32,
            i32,
        ),
        st.builds(
            lambda tgt, base, mode: mavlink.MAVLink_set_mode_message(tgt, base, mode),
            targets,
            u8,
            st.sampled_from((4, 9, 6 << 16)) | u32,
        ),
        st.builds(
            lambda tgt, frame, mask, v: mavlink.MAVLink_set_position_target_local_ned_message(
                0, tgt, 1, frame, mask, *v
            ),
            targets,
            u8,
            u16,
            st.tuples(*([floats32] * 11)),
        ),
        st.builds(
            lambda tgt, frame, mask, lat, lon, v: mavlink.MAVLink_set_position_target_global_int_message(
                0, tgt, 1, frame, mask, lat, lon, *v
            ),
            targets,
            u8,
            u16,
            i32,
            i32,
            st.tuples(*([floats32] * 9)),
        ),
        st.builds(
            lambda tgt, name, value, kind: mavlink.MAVLink_param_set_message(tgt, 1, name, value, kind),
            targets,
            st.sampled_from((b"SYSID_THISMAV", b"FS_GCS_ENABLE", b"GUID_TIMEOUT")) | st.binary(max_size=16),
            floats32,
            u8,
        ),
        st.builds(
            lambda tgt, name, index: mavlink.MAVLink_param_request_read_message(tgt, 1, name, index),
            targets,
            st.binary(max_size=16),
            st.integers(-32768, 32767),
        ),
        st.builds(lambda tgt: mavlink.MAVLink_param_request_list_message(tgt, 1), targets),
        st.builds(lambda tgt, kind: mavlink.MAVLink_mission_request_list_message(tgt, 1, kind), targets, u8),
        st.builds(
            lambda tgt, rate, start: mavlink.MAVLink_request_data_stream_message(tgt, 1, 0, rate, start),
            targets,
            u16,
            u8,
        ),
        st.builds(
            lambda tgt, net, payload: mavlink.MAVLink_file_transfer_protocol_message(net, tgt, 1, payload),
            targets,
            u8,
            st.binary(min_size=251, max_size=251),
        ),
        st.builds(lambda kind: mavlink.MAVLink_heartbeat_message(kind, 8, 0, 0, 0, 3), u8),
        st.builds(lambda rssi: mavlink.MAVLink_radio_status_message(rssi, rssi, 100, 0, 0, 0, 0), u8),
    )


def signed_peer(key: bytes, system: int = 255, component: int = 190) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = signing_timestamp_now(1.8e9)  # ahead of any wall clock here: never "old"
    mav.robust_parsing = True  # as a ground station, it hears the vehicle's (older-stamped) replies
    return mav


def pack(msg: Any, mav: mavlink.MAVLink) -> bytes:
    frame = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return frame


@st.composite
def damaged(draw: st.DrawFn, frame: bytes) -> bytes:
    buf = bytearray(frame)
    how = draw(st.sampled_from(("flip", "truncate", "extend", "bad_crc", "header", "signature", "none")))
    if how == "flip":
        for _ in range(draw(st.integers(1, 6))):
            buf[draw(st.integers(0, len(buf) - 1))] ^= 1 << draw(st.integers(0, 7))
    elif how == "truncate":
        buf = buf[: draw(st.integers(0, len(buf) - 1))]
    elif how == "extend":
        buf += draw(st.binary(min_size=1, max_size=300))
    elif how == "bad_crc":  # the two CRC bytes sit before the 13-byte signature block if signed
        crc_at = 10 + buf[1] if len(buf) > 10 else len(buf) - 2
        crc_at = min(crc_at, len(buf) - 2)
        buf[crc_at] ^= 0xFF
    elif how == "header":
        buf[draw(st.integers(0, min(9, len(buf) - 1)))] = draw(u8)
    elif how == "signature":  # a signed frame's signature block: link id, timestamp (up to 2^48-1)
        if len(buf) > 13:
            block = draw(st.binary(min_size=13, max_size=13))
            buf[-13:] = block
    return bytes(buf)


def armed_guided_vehicle() -> SimVehicle:
    """A signed ArduPilot vehicle armed in GUIDED by a correctly signing ground station."""
    vehicle = SimVehicle("ardupilot", prearm_delay_s=0.0, signing_key=KEY)
    vehicle.gcs = signed_peer(KEY)
    vehicle.run(0.05)
    assert vehicle.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == mavlink.MAV_RESULT_ACCEPTED
    assert vehicle.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    return vehicle


def snapshot(vehicle: SimVehicle) -> tuple[Any, ...]:
    profile = vehicle.profile
    return (
        profile.armed,
        profile.custom_mode,
        dict(profile.params),
        vehicle.endpoint.stats.setpoints_applied,
        profile.landed_state,
        dict(vehicle.endpoint.intervals_s),
    )


def no_handler_failed(vehicle: SimVehicle) -> None:
    dropped = vehicle.endpoint.stats.dropped
    assert not [reason for reason in dropped if reason.startswith("handler:")], dropped


@FUZZ
@given(data=st.binary(max_size=600), prefix=st.sampled_from((b"", b"\xfd", b"\xfe", b"\xfd\x09\x00\x00")))
def test_random_bytes_never_raise(data: bytes, prefix: bytes) -> None:
    for key in (None, KEY):
        vehicle = SimVehicle("px4", signing_key=key)
        before = snapshot(vehicle)
        assert vehicle.endpoint.receive(prefix + data, 0.0) >= 0
        no_handler_failed(vehicle)
        if key is not None:
            assert snapshot(vehicle) == before


@FUZZ
@given(msg=messages(), data=st.data())
def test_any_message_with_any_values_is_handled_without_error(msg: Any, data: st.DataObject) -> None:
    """Correctly signed, so it reaches the handlers: absurd values must be refused, not crash them."""
    vehicle = SimVehicle(
        data.draw(st.sampled_from(("ardupilot", "px4"))), prearm_delay_s=0.0, signing_key=KEY
    )
    vehicle.gcs = signed_peer(KEY)
    frame = data.draw(damaged(pack(msg, vehicle.gcs)))
    vehicle.endpoint.receive(frame, 0.0)
    vehicle.run(0.02)
    no_handler_failed(vehicle)


@FUZZ
@given(msgs=st.lists(messages(), min_size=1, max_size=8), data=st.data())
def test_nothing_unsigned_or_wrongly_signed_takes_effect(msgs: list[Any], data: st.DataObject) -> None:
    vehicle = armed_guided_vehicle()
    before = snapshot(vehicle)
    unsigned = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    wrong_key = signed_peer(WRONG_KEY)
    for msg in msgs:
        sender = data.draw(st.sampled_from((unsigned, wrong_key)))
        frame = data.draw(damaged(pack(msg, sender)))
        vehicle.endpoint.receive(frame, vehicle.t)
        replies = vehicle._drain()
        assert not [
            r
            for r in replies
            if r.get_type() in ("COMMAND_ACK", "PARAM_VALUE", "MISSION_COUNT", "FILE_TRANSFER_PROTOCOL")
        ]
    assert vehicle.endpoint.stats.received == 2  # the two signed set-up commands, nothing since
    assert snapshot(vehicle) == before
    no_handler_failed(vehicle)


@FUZZ
@given(msgs=st.lists(messages(), min_size=1, max_size=6), data=st.data())
def test_a_replayed_signed_frame_takes_no_effect(msgs: list[Any], data: st.DataObject) -> None:
    vehicle = armed_guided_vehicle()
    frames = [pack(msg, vehicle.gcs) for msg in msgs]
    for frame in frames:
        vehicle.endpoint.receive(frame, vehicle.t)
    received = vehicle.endpoint.stats.received
    for frame in data.draw(st.permutations(frames)):
        vehicle.endpoint.receive(frame, vehicle.t)
    assert vehicle.endpoint.stats.received == received
    no_handler_failed(vehicle)


@FUZZ
@given(poison=st.binary(min_size=12, max_size=12), msg=messages())
def test_a_forged_signature_block_never_locks_out_the_signer(poison: bytes, msg: Any) -> None:
    """The ground station's own stream (link id 0, its system and component), any timestamp and signature."""
    vehicle = armed_guided_vehicle()
    frame = pack(msg, vehicle.gcs)
    forged = frame[:-13] + bytes((vehicle.gcs.signing.link_id,)) + poison
    if not signature_valid(KEY, forged):
        vehicle.endpoint.receive(forged, vehicle.t)
    vehicle.run(0.01)
    assert vehicle.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION) is not None


# --------------------------------------------------------------------------- the bridge's check


def bridge_parser(key: bytes | None) -> SignatureFirstParser:
    parser = SignatureFirstParser(None, srcSystem=255, srcComponent=190)
    parser.robust_parsing = True
    if key is not None:
        parser.signing.secret_key = key
        parser.signing.timestamp = signing_timestamp_now(1.7e9)
        parser.signing.allow_unsigned_callback = lambda _mav, msg_id: (
            msg_id == mavlink.MAVLINK_MSG_ID_RADIO_STATUS
        )
    return parser


def telemetry() -> st.SearchStrategy[Any]:
    return st.one_of(
        st.builds(lambda v: mavlink.MAVLink_local_position_ned_message(0, *v), st.tuples(*([floats32] * 6))),
        st.builds(lambda c, r: mavlink.MAVLink_command_ack_message(c, r, 0, 0, 255, 190), u16, u8),
        st.builds(lambda text: mavlink.MAVLink_statustext_message(3, text), st.binary(max_size=50)),
        st.builds(lambda mode: mavlink.MAVLink_heartbeat_message(2, 3, 0x81, mode, 4, 3), u32),
    )


@FUZZ
@given(data=st.binary(max_size=600))
def test_the_bridge_parser_takes_random_bytes_without_error(data: bytes) -> None:
    for key in (None, KEY):
        parser = bridge_parser(key)
        messages_out = parser.parse_buffer(data) or []
        if key is not None:
            assert all(
                m.get_type() == "BAD_DATA" or m.get_signed() or m.get_type() == "RADIO_STATUS"
                for m in messages_out
            )


@FUZZ
@given(msgs=st.lists(telemetry(), min_size=1, max_size=6), data=st.data())
def test_the_bridge_accepts_only_correctly_signed_new_frames(msgs: list[Any], data: st.DataObject) -> None:
    parser = bridge_parser(KEY)
    vehicle = signed_peer(KEY, system=1, component=1)
    attacker = data.draw(st.sampled_from((signed_peer(WRONG_KEY, 1, 1), mavlink.MAVLink(None, 1, 1))))
    good = [pack(msg, vehicle) for msg in msgs]
    for frame in good:
        bad = data.draw(damaged(pack(data.draw(telemetry()), attacker)))
        # the vehicle's own stream (link id 0, system 1, component 1), any timestamp and signature
        forged = bad if len(bad) < 13 else bad[:-13] + b"\0" + data.draw(st.binary(min_size=12, max_size=12))
        for junk in (bad, forged):
            for m in datagram(parser, junk):
                assert (
                    m.get_type() == "BAD_DATA" or not m.get_signed() or signature_valid(KEY, m.get_msgbuf())
                )
        parsed = [m for m in datagram(parser, frame) if m.get_type() != "BAD_DATA"]
        assert len(parsed) == 1 and parsed[0].get_signed(), "the real vehicle is never locked out"
    for frame in good:  # replays
        assert [m for m in datagram(parser, frame) if m.get_type() != "BAD_DATA"] == []


def datagram(parser: SignatureFirstParser, buf: bytes) -> list[Any]:
    """Parse one UDP datagram and drop a partial frame left over, as the simhost's ``receive`` does.

    The bridge's link does not drop it (pymavlink's stream parser keeps it for the next datagram):
    ``tests/integration/test_fuzz_bridge_udp.py`` shows what that costs; here the signature check
    alone is under test.
    """
    messages_out = parser.parse_buffer(buf) or []
    parser.buf, parser.buf_index = bytearray(), 0
    parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False
    return list(messages_out)


@FUZZ
@given(buf=st.binary(max_size=300), key=st.binary(min_size=32, max_size=32))
def test_signature_helpers_take_any_bytes(buf: bytes, key: bytes) -> None:
    if len(buf) >= 13:
        link_id, timestamp = frame_timestamp(buf)
        assert 0 <= link_id <= 255 and 0 <= timestamp < 2**48
    assert signature_valid(key, buf) in (True, False)


def test_a_real_signed_frame_passes_the_helpers() -> None:
    """Keeps the fuzz honest: the helpers say yes to a genuine frame, so their 'no' above means something."""
    frame = pack(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3), signed_peer(KEY))
    assert signature_valid(KEY, frame) and not signature_valid(os.urandom(32), frame)
