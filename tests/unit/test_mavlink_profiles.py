"""Each autopilot profile's answers and failsafes, bytes in / bytes out on a virtual clock."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from mavlink_harness import SimVehicle
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from simhost.host import setup_signing
from simhost.profiles import PX4_MODES

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
CUSTOM = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
R = mavlink


def ardupilot_flying(alt_m: float = 5.0) -> SimVehicle:
    v = SimVehicle("ardupilot", prearm_delay_s=0.0)
    assert v.command(SET_MODE, CUSTOM, 4) == R.MAV_RESULT_ACCEPTED
    assert v.command(ARM, 1) == R.MAV_RESULT_ACCEPTED
    assert v.command(TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt_m) == R.MAV_RESULT_ACCEPTED
    v.run(alt_m / 2.5 + 1.0)
    assert v.profile.landed_state == R.MAV_LANDED_STATE_IN_AIR
    return v


# -- ArduPilot -------------------------------------------------------------------------------


def test_ardupilot_arm_refused_until_prearm_passes() -> None:
    v = SimVehicle("ardupilot", prearm_delay_s=2.0)
    assert v.command(ARM, 1) == R.MAV_RESULT_FAILED
    assert any(t.startswith("PreArm") for t in v.texts())
    v.run(2.01)
    assert v.command(ARM, 1) == R.MAV_RESULT_ACCEPTED
    v.run(1.01)
    hb = v.last("HEARTBEAT")
    assert hb is not None and hb.base_mode & R.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.autopilot == R.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == R.MAV_TYPE_QUADROTOR


def test_ardupilot_takeoff_needs_guided_and_armed() -> None:
    v = SimVehicle("ardupilot", prearm_delay_s=0.0)
    assert v.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == R.MAV_RESULT_FAILED  # STABILIZE, disarmed
    assert v.command(SET_MODE, CUSTOM, 4) == R.MAV_RESULT_ACCEPTED
    assert v.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == R.MAV_RESULT_FAILED  # disarmed
    assert v.command(ARM, 1) == R.MAV_RESULT_ACCEPTED
    assert v.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == R.MAV_RESULT_ACCEPTED
    v.run(3.0)
    assert -v.fleet.pos_ned_m[0, 2] == pytest.approx(5.0, abs=0.3)
    assert v.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == R.MAV_RESULT_FAILED  # already flying


def test_ardupilot_does_not_move_before_takeoff() -> None:
    v = SimVehicle("ardupilot", prearm_delay_s=0.0)
    v.command(SET_MODE, CUSTOM, 4)
    v.command(ARM, 1)
    v.run(1.0, every_s=0.05, action=lambda: v.velocity((2.0, 0.0, -1.0)))
    np.testing.assert_array_equal(v.fleet.pos_ned_m[0], [0.0, 0.0, 0.0])
    assert v.profile.rejected["not_flying"] > 0
    assert any("take off first" in t for t in v.texts())


def test_ardupilot_set_mode_message_acked_with_its_message_id() -> None:
    v = SimVehicle("ardupilot")
    replies = v.send(mavlink.MAVLink_set_mode_message(1, int(CUSTOM), 4))
    ack = [m for m in replies if m.get_type() == "COMMAND_ACK"][0]
    assert ack.command == mavlink.MAVLINK_MSG_ID_SET_MODE and ack.result == R.MAV_RESULT_ACCEPTED
    assert v.profile.mode_name() == "GUIDED"
    assert v.command(SET_MODE, CUSTOM, 99) == R.MAV_RESULT_FAILED


def test_ardupilot_velocity_holds_three_seconds_then_stops() -> None:
    v = ardupilot_flying()
    v.velocity((2.0, 0.0, 0.0))
    v.run(2.5)
    assert v.fleet.vel_ned_m_s[0, 0] == pytest.approx(2.0, abs=0.05)  # still held at 2.5 s
    v.run(1.5)  # past GUID_TIMEOUT = 3 s, plus the velocity lag
    assert abs(v.fleet.vel_ned_m_s[0, 0]) < 0.2


def test_ardupilot_disarm_in_air_refused() -> None:
    v = ardupilot_flying()
    assert v.command(ARM, 0) == R.MAV_RESULT_FAILED
    assert v.command(ARM, 0, 21196) == R.MAV_RESULT_ACCEPTED  # forced


def test_ardupilot_auto_disarm_when_not_taken_off() -> None:
    v = SimVehicle("ardupilot", prearm_delay_s=0.0)
    v.command(SET_MODE, CUSTOM, 4)
    v.command(ARM, 1)
    v.run(9.5)
    assert v.profile.armed
    v.run(1.0)
    assert not v.profile.armed


@pytest.mark.parametrize(
    ("frame", "type_mask", "reason"),
    [
        (mavlink.MAV_FRAME_LOCAL_ENU, 0x0DC7, "frame"),
        (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0x0DC7, "frame"),  # a global frame in the local message
        (mavlink.MAV_FRAME_LOCAL_NED, 0x0FFF, "type_mask"),  # nothing used
        (mavlink.MAV_FRAME_LOCAL_NED, 0x0C38, "type_mask"),  # position + acceleration: ArduPilot stops
        (mavlink.MAV_FRAME_LOCAL_NED, 0x0E3F, "force"),  # a force setpoint
    ],
)
def test_unsupported_setpoints_rejected_counted_and_told(frame: int, type_mask: int, reason: str) -> None:
    v = ardupilot_flying()
    v.velocity((3.0, 0.0, 0.0), type_mask=type_mask, frame=frame)
    v.run(1.0)
    assert v.profile.rejected[reason] == 1
    assert abs(v.fleet.vel_ned_m_s[0, 0]) < 0.05  # never silently flown
    assert any("rejected" in t for t in v.texts())


@pytest.mark.parametrize("value", [math.nan, math.inf, 1e9])
def test_absurd_velocities_rejected(value: float) -> None:
    v = ardupilot_flying()
    v.velocity((value, 0.0, 0.0))
    v.run(0.5)
    assert v.profile.rejected["absurd_value"] == 1
    assert np.all(np.isfinite(v.fleet.pos_ned_m)) and abs(v.fleet.vel_ned_m_s[0, 0]) < 0.05


def test_position_setpoint_flown() -> None:
    v = ardupilot_flying()
    v.send(
        mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x0DF8, 4.0, -3.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    v.run(10.0)
    np.testing.assert_allclose(v.fleet.pos_ned_m[0], [4.0, -3.0, -5.0], atol=0.05)


# -- PX4 -------------------------------------------------------------------------------------


def test_px4_offboard_needs_setpoints_first() -> None:
    v = SimVehicle("px4", prearm_delay_s=0.0)
    assert v.command(SET_MODE, CUSTOM, 6, 0) == R.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("Offboard is currently not available" in t for t in v.texts())
    v.run(0.5, every_s=0.05, action=lambda: v.velocity((0.0, 0.0, 0.0)))
    assert v.command(SET_MODE, CUSTOM, 6, 0) == R.MAV_RESULT_ACCEPTED
    v.run(1.01, every_s=0.05, action=lambda: v.velocity((0.0, 0.0, 0.0)))
    hb = v.last("HEARTBEAT")
    assert hb.autopilot == R.MAV_AUTOPILOT_PX4 and hb.custom_mode == PX4_MODES["OFFBOARD"] == 6 << 16


def test_px4_arm_temporarily_rejected_during_preflight() -> None:
    v = SimVehicle("px4", prearm_delay_s=1.0)
    assert v.command(ARM, 1) == R.MAV_RESULT_TEMPORARILY_REJECTED
    v.run(1.01)
    assert v.command(ARM, 1) == R.MAV_RESULT_ACCEPTED


def px4_offboard_flying() -> SimVehicle:
    v = SimVehicle("px4", prearm_delay_s=0.0)
    stream = lambda: v.velocity((0.0, 0.0, -2.0))  # noqa: E731
    v.run(0.3, every_s=0.05, action=stream)
    assert v.command(SET_MODE, CUSTOM, 6, 0) == R.MAV_RESULT_ACCEPTED
    assert v.command(ARM, 1) == R.MAV_RESULT_ACCEPTED
    v.run(3.0, every_s=0.05, action=stream)
    assert v.profile.landed_state == R.MAV_LANDED_STATE_IN_AIR
    return v


def test_px4_setpoint_loss_holds_after_com_of_loss_t() -> None:
    v = px4_offboard_flying()
    v.run(1.0, every_s=0.05, action=lambda: v.velocity((2.0, 0.0, 0.0)))
    assert v.fleet.vel_ned_m_s[0, 0] == pytest.approx(2.0, abs=0.1)
    v.run(0.9)  # < COM_OF_LOSS_T = 1 s since the last setpoint: still OFFBOARD, still flying it
    assert v.profile.mode_name() == "OFFBOARD"
    v.run(0.2)
    assert v.profile.mode_name() == "AUTO.LOITER"
    assert any("offboard signal lost" in t for t in v.texts())
    x_hold = v.fleet.pos_ned_m[0, 0]
    v.run(5.0)
    assert np.linalg.norm(v.fleet.vel_ned_m_s[0]) < 0.1
    assert abs(v.fleet.pos_ned_m[0, 0] - x_hold) < 0.5  # holds near where the loss happened


def test_px4_com_of_loss_t_is_a_parameter() -> None:
    v = SimVehicle("px4")
    replies = v.send(mavlink.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 2.5, R.MAV_PARAM_TYPE_REAL32))
    assert [m.param_value for m in replies if m.get_type() == "PARAM_VALUE"] == [2.5]
    assert v.profile.params["COM_OF_LOSS_T"] == 2.5


# -- common ----------------------------------------------------------------------------------


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_every_command_is_acked(profile: str) -> None:
    v = SimVehicle(profile)
    for command in (
        ARM,
        SET_MODE,
        TAKEOFF,
        mavlink.MAV_CMD_DO_REPOSITION,
        31999,
        mavlink.MAV_CMD_REQUEST_MESSAGE,
    ):
        assert v.command(command, math.nan, 1) is not None, command


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_set_message_interval_changes_rate(profile: str) -> None:
    v = SimVehicle(profile)
    v.run(2.0)
    count = lambda: sum(1 for _, m in v.received if m.get_type() == "LOCAL_POSITION_NED")  # noqa: E731
    before = count()
    assert 38 <= before <= 42  # default 20 Hz
    assert v.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 1e6 / 50) == R.MAV_RESULT_ACCEPTED
    v.run(2.0)
    assert 98 <= count() - before <= 102
    assert v.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32, -1) == R.MAV_RESULT_ACCEPTED
    before = count()
    v.run(1.0)
    assert count() == before
    assert v.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5) == R.MAV_RESULT_UNSUPPORTED


def test_ground_station_handshake_answers() -> None:
    v = SimVehicle("ardupilot")
    params = v.send(mavlink.MAVLink_param_request_list_message(1, 1))
    names = {m.param_id for m in params if m.get_type() == "PARAM_VALUE"}
    assert "GUID_TIMEOUT" in names
    count = v.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    assert [m.count for m in count if m.get_type() == "MISSION_COUNT"] == [0]
    v.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    version = v.last("AUTOPILOT_VERSION")
    assert version is not None and version.capabilities & R.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    v.run(1.01)
    for kind in ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "GLOBAL_POSITION_INT"):
        assert v.last(kind) is not None, kind
    assert v.last("GLOBAL_POSITION_INT").lat == 473977420


def test_global_position_follows_local() -> None:
    v = ardupilot_flying(alt_m=5.0)
    v.run(0.1)
    gpi = v.last("GLOBAL_POSITION_INT")
    assert gpi.relative_alt == pytest.approx(5000, abs=200)
    assert gpi.alt == pytest.approx(493000, abs=200)


def test_signing_rejects_unsigned_and_wrong_key() -> None:
    key = os.urandom(32)
    v = SimVehicle("ardupilot", prearm_delay_s=0.0, signing_key=key)
    setup_signing(v.gcs, key, 1.8e9)  # the receiver must accept our replies too
    unsigned = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    wrong = mavlink.MAVLink(None, srcSystem=255, srcComponent=189)
    setup_signing(wrong, os.urandom(32), 1.8e9)
    arm = mavlink.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    for mav in (unsigned, wrong):
        assert not [m for m in v.send(arm, mav) if m.get_type() == "COMMAND_ACK"]
    assert v.endpoint.stats.dropped["bad_signature"] == 2
    assert not v.profile.armed
    acks = [m for m in v.send(arm) if m.get_type() == "COMMAND_ACK"]
    assert acks and acks[0].result == R.MAV_RESULT_ACCEPTED and v.profile.armed


def test_garbage_never_crashes_and_vehicle_keeps_answering() -> None:
    rng = np.random.default_rng(7)
    v = SimVehicle("ardupilot")
    good = mavlink.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(v.gcs)
    corrupt_crc = bytearray(good)
    corrupt_crc[-1] ^= 0xFF
    truncated = good[: len(good) // 2]
    blobs = [bytes(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8)) for _ in range(300)]
    blobs += [bytes(corrupt_crc), truncated, b"\xfd" * 50, b"\xfe\x09" + b"\x00" * 20]
    # Unknown message id 60000 with a valid-looking header.
    blobs.append(bytes([0xFD, 4, 0, 0, 0, 255, 191, 0x60, 0xEA, 0x00, 1, 2, 3, 4, 0, 0]))
    for blob in blobs:
        v.endpoint.receive(blob, v.t)
    assert sum(v.endpoint.stats.dropped.values()) > 0
    assert v.command(ARM, 1) is not None


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_sys_status_says_ready_to_arm_when_arming_would_pass(profile: str) -> None:
    # MAVSDK's health().is_armable and QGC's "Ready To Fly" read the pre-arm bit of SYS_STATUS
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    v = SimVehicle(profile, prearm_delay_s=2.0)
    v.run(1.5)
    early = v.last("SYS_STATUS")
    assert early.onboard_control_sensors_present & prearm and early.onboard_control_sensors_enabled & prearm
    assert not early.onboard_control_sensors_health & prearm
    assert v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) != mavlink.MAV_RESULT_ACCEPTED
    v.run(1.5)
    assert v.last("SYS_STATUS").onboard_control_sensors_health & prearm
